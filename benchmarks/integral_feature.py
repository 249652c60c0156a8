"""Which integral feature does not depend on the controller that logged the data.

Runs facilities of the default fleet (``make_fleet(30, "full", seed=0)``) for two days from
day 100 under four loggers (the commissioning default, the SIMC oracle, the oracle with
Kp x1.5 / Ki x0.5, the oracle with Ki x3), samples every zone every 60 s, and compares four
candidates for feature 6 between the loggers of one facility:

* ``I``    the PID integrator (the paper's feature 6, kPa s);
* ``KiI``  the integral action Ki I (the integrator's share of the actuator command);
* ``win``  a fixed-window sum of e_VPD over the last 15 min (kPa s);
* ``leak`` a leaky integral of e_VPD with a fixed 900-s time constant (kPa s).

For each candidate: the ratio of its median magnitude under each other logger to that under
the oracle (1 = invariant), and the Kolmogorov-Smirnov distance (``scipy.stats.ks_2samp``)
between the distributions, scaled by the oracle's standard deviation.  The last line is JSON.

    python benchmarks/integral_feature.py [--facilities 0,3,5,7,12,16,22,25]
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.stats import ks_2samp

from hierfedcea.sim import (
    Facility,
    Policy,
    ScaledPolicy,
    default_policy,
    make_fleet,
    oracle_policy,
    simulate,
)
from hierfedcea.sim import layout as L  # noqa: N812


def _scaled(factors: tuple[float, float, float]) -> Callable[[Facility], Policy]:
    return lambda f: ScaledPolicy(oracle_policy(f), factors)


LOGGERS: dict[str, Callable[[Facility], Policy]] = {
    "default": default_policy,
    "oracle": oracle_policy,
    "kp1.5ki0.5": _scaled((1.5, 0.5, 1.0)),
    "ki3": _scaled((1.0, 3.0, 1.0)),
}


def candidates(d: Any, every_s: float) -> dict[str, Any]:
    """The four candidates from traces ``d`` (lanes, samples, channels), every ``every_s`` s."""
    e = d[:, :, L.T_X5]
    c = np.cumsum(e, axis=1)
    w = round(900.0 / every_s)
    win = (c - np.concatenate([np.zeros((c.shape[0], w)), c[:, :-w]], axis=1)) * every_s
    leak = np.zeros_like(e)
    a = every_s / 900.0
    for k in range(1, e.shape[1]):
        leak[:, k] = (1 - a) * leak[:, k - 1] + every_s * e[:, k]
    return {
        "I": d[:, :, L.T_X6],
        "KiI": d[:, :, L.T_KI] * d[:, :, L.T_X6],
        "win": win,
        "leak": leak,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facilities", default="0,3,5,7,12,16,22,25")
    parser.add_argument("--day", type=int, default=100)
    args = parser.parse_args()
    fleet = make_fleet(30, "full", seed=0)
    facs = [fleet[int(i)] for i in args.facilities.split(",")]
    feats = {}
    for name, make in LOGGERS.items():
        res = simulate(facs, [make(f) for f in facs], days=2.0, seed=5, start_day=args.day,
                       trace_every_s=60.0)  # fmt: skip
        assert res.traces is not None
        c = candidates(res.traces.data, 60.0)
        feats[name] = {k: v[:, 60:] for k, v in c.items()}  # after the first hour
        feats[name]["facility"] = res.traces.facility
    out: dict[str, Any] = {}
    for cand in ("I", "KiI", "win", "leak"):
        ratios, kss = [], []
        for j in range(len(facs)):
            ref = feats["oracle"][cand][feats["oracle"]["facility"] == j].ravel()
            scale = np.std(ref) + 1e-12
            for other in ("default", "kp1.5ki0.5", "ki3"):
                x = feats[other][cand][feats[other]["facility"] == j].ravel()
                ratios.append(np.median(np.abs(x)) / max(np.median(np.abs(ref)), 1e-12))
                kss.append(ks_2samp(x / scale, ref / scale).statistic)
        r = np.array(ratios)
        out[cand] = {"ratio_median": float(np.median(r)), "ratio_min": float(r.min()),
                     "ratio_max": float(r.max()), "ks_median": float(np.median(kss)),
                     "ks_max": float(np.max(kss))}  # fmt: skip
        print(f"{cand:5s} median |x| vs the oracle's: median {np.median(r):.3g}, range "
              f"[{r.min():.3g}, {r.max():.3g}]; KS median {np.median(kss):.3f}, max "
              f"{np.max(kss):.3f}")  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    main()
