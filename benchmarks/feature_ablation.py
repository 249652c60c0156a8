"""What can shared tiers carry?  Gains R^2 and RMSE with and without facility descriptors.

Facility descriptors as extra inputs are an ablation, not a protocol default.

On the default fleet (``make_fleet(30, "full", seed=0)``), under each protocol's labels and
features (``paper``: SIMC labels, feature 6 the integrator; ``credible``: tuned labels,
feature 6 the integral action) on each facility's logged window (the last 20 % held out in
time), this fits, by Adam to convergence (a capacity measurement, not a federated budget):

* ``pooled``: one 7-3-3 model on every facility's data;
* ``local``: one 7-3-3 model per facility;
* ``pooled+desc``: one 7-3-3 model whose hidden layer also sees the facility's descriptors
  (dehumidifier lag, dead time and capacity, humidifier capacity, greenhouse or not, the
  site's annual mean outdoor temperature and dew point; standardised over the fleet).
  Constant per facility, the descriptors' weights fold into a per-facility b1, so the
  compiled kernel's 7-input MLP runs the model unchanged;
* ``wide+desc``: a 32x32 MLP with the descriptors (a reference for what more capacity buys;
  scored on R^2 only, it does not fit the kernel's 7-3-3).

Prints the validation R^2 of Kp, Ki and Kd (pooled over facilities) and, for the 7-3-3
models, the fleet-mean closed-loop RMSE of VPD on ``--test-days`` days from ``--test-day``;
the last line is JSON.

    python benchmarks/feature_ablation.py [--facilities 30] [--steps 4000]
"""

from __future__ import annotations

import argparse
import json
from typing import Any

import numpy as np
import torch
from torch import nn

from hierfedcea.clients.facility import evaluate_policy, facility_data, facility_of
from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.sim import MLPPolicy
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.plant import facility_params

DESCRIPTORS = (L.P_TAU_D, L.P_DEAD_D, L.P_DCAP, L.P_HCAP, L.P_GH, L.P_TOUT_NOM, L.P_WOUT_NOM)


class Net(nn.Module):
    """sigmoid(W x + D d + b) -> linear (hidden 3: the paper's) or a wider 2-layer MLP."""

    def __init__(self, n_desc: int, hidden: int = 3, wide: bool = False, seed: int = 0) -> None:
        super().__init__()
        torch.manual_seed(seed)  # a benchmark's own process: no library code relies on it
        self.wide = wide
        if wide:
            self.body = nn.Sequential(
                nn.Linear(7 + n_desc, 32), nn.Tanh(), nn.Linear(32, 32), nn.Tanh(),
                nn.Linear(32, 3),
            )  # fmt: skip
            return
        self.phys = nn.Linear(7, hidden)
        self.desc = nn.Linear(n_desc, hidden, bias=False) if n_desc else None
        self.out = nn.Linear(hidden, 3)

    def forward(self, x: torch.Tensor, d: torch.Tensor) -> torch.Tensor:
        """Scaled gains from scaled features ``x`` and standardised descriptors ``d``."""
        if self.wide:
            out: torch.Tensor = self.body(torch.cat([x, d], dim=1))
            return out
        z = self.phys(x)
        if self.desc is not None:
            z = z + self.desc(d)
        result: torch.Tensor = self.out(torch.sigmoid(z))
        return result

    def policy(self, d: np.ndarray, features: str) -> MLPPolicy:
        """The 7-3-3 model at one facility (descriptors folded into b1) as a kernel policy."""
        b1 = self.phys.bias.detach().numpy().astype(np.float64)
        if self.desc is not None:
            b1 = b1 + self.desc.weight.detach().numpy() @ d
        w = {k: v.detach().numpy().astype(np.float64) for k, v in self.state_dict().items()}
        return MLPPolicy(w["phys.weight"], b1, w["out.weight"], w["out.bias"], features)


def _fit(net: Net, x: torch.Tensor, d: torch.Tensor, y: torch.Tensor, steps: int) -> Net:
    opt = torch.optim.Adam(net.parameters(), lr=0.01)
    gen = torch.Generator().manual_seed(1)
    for _ in range(steps):
        idx = torch.randint(0, x.shape[0], (256,), generator=gen)
        loss = ((net(x[idx], d[idx]) - y[idx]) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net


def _stack(
    data: list[Any], desc: np.ndarray, part: str, with_desc: bool, rows: list[int]
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Features, descriptors (or none) and gains of ``rows``' ``part`` split, stacked."""
    xs = torch.cat([getattr(data[i], f"X_{part}") for i in rows])
    ys = torch.cat([getattr(data[i], f"Y_{part}") for i in rows])
    if not with_desc:
        return xs, torch.zeros(xs.shape[0], 0), ys
    ds = [
        torch.as_tensor(desc[i], dtype=torch.float32).repeat(
            getattr(data[i], f"X_{part}").shape[0], 1
        )
        for i in rows
    ]
    return xs, torch.cat(ds), ys


def _r2(pred: torch.Tensor, y: torch.Tensor) -> list[float]:
    sse = ((pred - y) ** 2).sum(0)
    sst = ((y - y.mean(0)) ** 2).sum(0)
    return [float(v) for v in 1.0 - sse / sst]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facilities", type=int, default=30)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--test-day", type=int, default=150)
    parser.add_argument("--test-days", type=float, default=1.0)
    parser.add_argument("--protocols", default="paper,credible")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    for protocol in args.protocols.split(","):
        cfg = with_overrides(RunConfig(), {"protocol": protocol, "eval.final-start-day": 0})
        idx = list(range(args.facilities))
        desc = np.array([facility_params(facility_of(cfg, i))[list(DESCRIPTORS)] for i in idx])
        desc = (desc - desc.mean(0)) / np.maximum(desc.std(0), 1e-12)
        data = [facility_data(cfg, i) for i in idx]

        res: dict[str, Any] = {}
        for name, n_desc, wide in (("pooled", 0, False), ("pooled+desc", len(DESCRIPTORS), False),
                                   ("wide+desc", len(DESCRIPTORS), True)):  # fmt: skip
            xt, dt, yt = _stack(data, desc, "train", n_desc > 0, idx)
            net = _fit(Net(n_desc, wide=wide), xt, dt, yt, args.steps)
            xv, dv, yv = _stack(data, desc, "val", n_desc > 0, idx)
            with torch.no_grad():
                res[name] = {"r2": _r2(net(xv, dv), yv)}
            if not wide:
                rmse = [
                    evaluate_policy(cfg, i, net.policy(desc[i] if n_desc else np.zeros(0),
                                                       cfg.testbed.features),
                                    days=args.test_days, start_day=args.test_day,
                                    final=True)["rmse_vpd_kpa"]
                    for i in idx
                ]  # fmt: skip
                res[name]["rmse"] = float(np.mean(rmse))
        preds, ys, rmse = [], [], []
        for i in idx:
            xt, dt, yt = _stack(data, desc, "train", False, [i])
            net = _fit(Net(0), xt, dt, yt, args.steps // 4)
            xv, dv, yv = _stack(data, desc, "val", False, [i])
            with torch.no_grad():
                preds.append(net(xv, dv))
            ys.append(yv)
            rmse.append(evaluate_policy(cfg, i, net.policy(np.zeros(0), cfg.testbed.features),
                                        days=args.test_days, start_day=args.test_day,
                                        final=True)["rmse_vpd_kpa"])  # fmt: skip
        res["local"] = {"r2": _r2(torch.cat(preds), torch.cat(ys)), "rmse": float(np.mean(rmse))}
        for name, r in res.items():
            tail = f"  fleet RMSE {r['rmse']:.4f} kPa" if "rmse" in r else ""
            r2 = "/".join(f"{v:.2f}" for v in r["r2"])
            print(f"{protocol:8s} {name:12s} R^2 Kp/Ki/Kd {r2}{tail}", flush=True)
        out[protocol] = res
    print(json.dumps(out))


if __name__ == "__main__":
    main()
