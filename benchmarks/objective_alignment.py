"""Does the training objective track control?  Validation loss vs closed-loop RMSE of VPD.

For each protocol (``paper``, ``credible``; ``docs/protocol.md``) this trains Local-Only and
FedAvg on facilities of the default fleet (``make_fleet(30, "full", seed=0)``) with the
project's own local trainer (:class:`hierfedcea.training.LocalTrainer`, MSE on scaled gains,
Poisson batches, no DP: the question is the objective, not the noise) and FedAvg's
``n_k``-weighted mean as the server step, keeps checkpoints at log-spaced rounds, and for
every (method, facility, checkpoint) measures

* the *validation loss* the protocol offers: under ``paper`` the MSE on the facility's
  held-out split (the last 20 % of its logged window, SIMC labels); under ``credible`` the
  MSE on the states the checkpoint itself visits on a closed-loop validation day (day
  ``--val-day``), labelled by the tuned oracle (on-policy validation);
* the *RMSE of VPD* of the checkpoint in closed loop on held-out test days (``--test-days``
  days from ``--test-day``, the final-evaluation noise stream), disjoint from every data and
  validation day.

Both protocols run the same optimisation schedule (``--rounds``, ``--steps`` per round,
``--lr``), long enough to go from the round-0 model past convergence, so that the
comparison is about the objective.  Under ``credible`` each round is one on-policy day per
facility (its data are the last ``testbed.window-days`` days of states its own deployed
models visited, relabelled).

Prints per-facility Spearman rank correlations (``scipy.stats.spearmanr``) between
validation loss and RMSE over the checkpoints, their mean per method and protocol; the last
line is JSON whose ``spearman`` is the mean over (method, facility) under ``credible`` and
``spearman_paper`` the same under ``paper``.

    python benchmarks/objective_alignment.py [--facilities 0,3,7,...] [--rounds 40]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.stats import spearmanr

from hierfedcea.clients import onpolicy
from hierfedcea.clients.facility import derived_seed, evaluate_model, facility_data, facility_of
from hierfedcea.clients.store import FacilityStore
from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.core.aggregation import weighted_mean
from hierfedcea.methods import tier_map_named
from hierfedcea.model import PIDMLP, load_arrays, paper_view, state_arrays
from hierfedcea.sim import MLPPolicy, make_dataset
from hierfedcea.sim.features import scale_features, scale_gains
from hierfedcea.strategies.registry import initial_model
from hierfedcea.training import LocalTrainer

Arrays = dict[str, Any]
_VALIDATION = 77  # seed purpose of the closed-loop validation day (not a facility stream)
ALL_GLOBAL = tier_map_named("flat")  # every parameter trained (no DP: tiers do not matter)


def _flat(arrays: Arrays) -> np.ndarray:
    return np.concatenate([np.asarray(arrays[k], dtype=np.float64).ravel() for k in sorted(arrays)])


def _unflat(vec: np.ndarray, like: Arrays) -> Arrays:
    out, i = {}, 0
    for k in sorted(like):
        n = like[k].size
        out[k] = vec[i : i + n].reshape(like[k].shape).astype(np.float32)
        i += n
    return out


def train_checkpoints(
    cfg: RunConfig, method: str, indices: list[int], rounds: int, keep: set[int], store: Path
) -> dict[int, dict[int, Arrays]]:
    """``{round: {facility: deployed arrays}}`` of Local-Only or FedAvg at the kept rounds."""
    init = state_arrays(initial_model(cfg))
    models = {i: dict(init) for i in indices}
    model = PIDMLP()
    trainer = LocalTrainer(model, ALL_GLOBAL, batch_size=cfg.training.batch_size,
                           lr=cfg.training.lr, prox_mu=0.0)  # fmt: skip
    out: dict[int, dict[int, Arrays]] = {0: {i: dict(init) for i in indices}} if 0 in keep else {}
    for t in range(1, rounds + 1):
        trained, sizes = {}, {}
        for i in indices:
            if cfg.testbed.data == "on-policy":
                fs = FacilityStore(store, facility_of(cfg, i).facility_id, method)
                window = onpolicy.collect(fs, cfg, i, t, models[i], fresh=t == 1)
                data = onpolicy.window_data(window, cfg.testbed.features)
            else:
                data = facility_data(cfg, i)
            load_arrays(model, models[i])
            gen = torch.Generator().manual_seed(derived_seed(cfg.seed, i, 3, t))
            trainer.train(data.X_train, data.Y_train, steps=cfg.training.local_steps,
                          generator=gen, account_spend=False)  # fmt: skip
            trained[i], sizes[i] = state_arrays(model), data.num_train
        if method == "fedavg":
            mean = weighted_mean(np.stack([_flat(trained[i]) for i in indices]),
                                 np.array([sizes[i] for i in indices], dtype=float))  # fmt: skip
            models = {i: _unflat(mean, init) for i in indices}
        else:
            models = trained
        if t in keep:
            out[t] = {i: dict(models[i]) for i in indices}
    return out


def validation_loss(cfg: RunConfig, index: int, arrays: Arrays, val_day: int) -> float:
    """The protocol's validation loss of ``arrays`` at facility ``index`` (module docstring)."""
    model = PIDMLP()
    load_arrays(model, arrays)
    if cfg.testbed.data == "on-policy":
        policy = MLPPolicy.from_paper_view(paper_view(arrays), cfg.testbed.features)
        day = make_dataset(facility_of(cfg, index), days=1.0, start_day=val_day,
                           seed=derived_seed(cfg.seed, index, _VALIDATION), policy=policy,
                           labels=cfg.testbed.labels, features=cfg.testbed.features)  # fmt: skip
        x = scale_features(day.X, cfg.testbed.features)
        y = scale_gains(day.Y)
    else:
        data = facility_data(cfg, index)
        x, y = data.X_val.numpy(), data.Y_val.numpy()
    with torch.no_grad():
        pred = model(torch.as_tensor(x, dtype=torch.float32)).numpy()
    return float(np.mean((pred - y) ** 2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facilities", default="0,3,5,7,12,16,22,25")
    parser.add_argument("--rounds", type=int, default=40)
    parser.add_argument("--steps", type=int, default=50, help="local SGD steps per round")
    parser.add_argument("--lr", type=float, default=0.05)
    parser.add_argument("--checkpoints", default="0,1,2,4,8,16,24,32,40")
    parser.add_argument("--val-day", type=int, default=300)
    parser.add_argument("--test-day", type=int, default=150)
    parser.add_argument("--test-days", type=float, default=2.0)
    parser.add_argument("--protocols", default="paper,credible")
    args = parser.parse_args()
    torch.set_num_threads(1)  # a 36-parameter model: more threads only wait on each other
    indices = [int(i) for i in args.facilities.split(",")]
    keep = {int(c) for c in args.checkpoints.split(",") if int(c) <= args.rounds}
    summary: dict[str, Any] = {"facilities": indices, "checkpoints": sorted(keep)}
    t0 = time.perf_counter()
    for protocol in args.protocols.split(","):
        cfg = with_overrides(RunConfig(), {
            "protocol": protocol, "privacy.mode": "none", "training.lr": args.lr,
            "training.local-steps": args.steps, "eval.final-start-day": args.test_day,
        })  # fmt: skip
        rhos: dict[str, list[float]] = {}
        for method in ("local", "fedavg"):
            with tempfile.TemporaryDirectory() as tmp:
                ckpts = train_checkpoints(cfg, method, indices, args.rounds, keep, Path(tmp))
            for i in indices:
                rounds = sorted(ckpts)
                loss = [validation_loss(cfg, i, ckpts[r][i], args.val_day) for r in rounds]
                rmse = [evaluate_model(cfg, i, ckpts[r][i], days=args.test_days,
                                       start_day=args.test_day, final=True)["rmse_vpd_kpa"]
                        for r in rounds]  # fmt: skip
                rho = float(spearmanr(loss, rmse).statistic)
                rhos.setdefault(method, []).append(rho)
                fid = facility_of(cfg, i).facility_id
                print(f"{protocol:8s} {method:6s} {fid}: spearman {rho:+.2f}  loss "
                      + " ".join(f"{v:.3f}" for v in loss) + "  rmse "
                      + " ".join(f"{v:.4f}" for v in rmse), flush=True)  # fmt: skip
        every = [r for v in rhos.values() for r in v]
        summary[protocol] = {
            "mean": float(np.mean(every)),
            "per_method": {m: float(np.mean(v)) for m, v in rhos.items()},
            "min": float(np.min(every)),
            "max": float(np.max(every)),
        }
        per = " ".join(f"{m} {np.mean(v):+.3f}" for m, v in rhos.items())
        print(f"{protocol}: mean spearman {np.mean(every):+.3f} {per}", flush=True)
    summary["seconds"] = time.perf_counter() - t0
    summary["spearman"] = summary.get("credible", {}).get("mean")
    summary["spearman_paper"] = summary.get("paper", {}).get("mean")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
