"""Is the oracle closed-loop optimal?  The tuned oracle against its simple rivals.

For every facility of the default fleet (``make_fleet(30, "full", seed=0)``) the oracle is
tuned (or read from the cache, :mod:`hierfedcea.sim.tuning`) on its training days, then
evaluated with its rivals on held-out windows in two seasons (different days and another
weather/noise seed):

* uniform x0.7 and x1.4 of its gains, Ki x0.5 and Ki x2, the commissioning default;
* the plain SIMC rule (the paper protocol's oracle), for reference;
* with ``--constant``: each facility's best *constant* gains (Nelder-Mead on log Kp, Ki,
  Kd from the tuned oracle's median gains, same training days), to see whether the
  operating-point schedule beats them.

Prints a per-facility table, the share of facilities on which the oracle beats every rival
in each season separately and on the two seasons pooled, and the tuning cost (from the
cache entries: evaluations and seconds of each fit, measured when it was fitted); the last
line is JSON (``each_season``, ``pooled``, ``simc_each_season``, ...).

    python benchmarks/oracle_tuning.py [--facilities 30] [--days 2] [--constant]
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
from scipy.optimize import minimize

from hierfedcea.sim import (
    FixedGainPolicy,
    ScaledPolicy,
    default_policy,
    evaluate,
    make_fleet,
    oracle_policy,
    simulate,
)
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.tuning import DEFAULT_TUNING, tuned_gains

RIVALS = ("x0.7", "x1.4", "ki0.5", "ki2", "default")  # the last is not a rescaling
SEASONS = {"winter": 20, "summer": 200}
TEST_SEED = 202


_SCALES = {"": (1.0, 1.0, 1.0), "x0.7": (0.7,) * 3, "x1.4": (1.4,) * 3,
           "ki0.5": (1.0, 0.5, 1.0), "ki2": (1.0, 2.0, 1.0)}  # fmt: skip


def _policies(fac: Any, m: tuple[float, float, float]) -> dict[str, Any]:
    """The tuned oracle, SIMC, the rivals of each and the commissioning default."""
    base = oracle_policy(fac)
    out: dict[str, Any] = {}
    for prefix, mult in (("oracle", np.asarray(m)), ("simc", np.ones(3))):
        for label, a in _SCALES.items():
            gains = tuple(float(v) for v in mult * np.asarray(a))
            out[f"{prefix}{'_' + label if label else ''}"] = ScaledPolicy(base, gains)  # type: ignore[arg-type]
    out["default"] = default_policy(fac)
    return out


def best_constant(fac: Any, oracle: ScaledPolicy) -> FixedGainPolicy:
    """Nelder-Mead on log (Kp, Ki, Kd) of constant gains over the oracle's training days."""
    spec = DEFAULT_TUNING
    res = simulate([fac], [oracle], days=1.0, seed=spec.seed, start_day=spec.train_days[0],
                   trace_every_s=600.0)  # fmt: skip
    assert res.traces is not None
    g0 = np.median(res.traces.data[:, :, [L.T_KP, L.T_KI, L.T_KD]].reshape(-1, 3), axis=0)
    g0 = np.maximum(g0, 1e-6)

    def f(z: Any) -> float:
        pol = FixedGainPolicy(*(float(v) for v in g0 * np.exp(z)))
        r = [evaluate([fac], [pol], days=spec.window_days, seed=spec.seed, start_day=d)[0]
             .rmse_vpd_kpa for d in spec.train_days]  # fmt: skip
        return float(np.sqrt(np.mean(np.square(r))))

    simplex = np.vstack([np.zeros(3), np.diag(spec.initial_step)])
    out = minimize(f, np.zeros(3), method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": spec.xatol,
                            "fatol": spec.fatol, "maxfev": spec.maxfev})  # fmt: skip
    return FixedGainPolicy(*(float(v) for v in g0 * np.exp(out.x)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facilities", type=int, default=30)
    parser.add_argument("--days", type=float, default=2.0, help="days per held-out window")
    parser.add_argument("--constant", action="store_true", help="also fit best constant gains")
    parser.add_argument("--winter", type=int, default=SEASONS["winter"], help="held-out day")
    parser.add_argument("--summer", type=int, default=SEASONS["summer"], help="held-out day")
    parser.add_argument("--test-seed", type=int, default=TEST_SEED)
    args = parser.parse_args()
    seasons = {"winter": args.winter, "summer": args.summer}
    fleet = make_fleet(30, "full", seed=0)[: args.facilities]
    t0 = time.perf_counter()
    tuned = [tuned_gains(f) for f in fleet]
    t_tune = time.perf_counter() - t0
    names = [*_policies(fleet[0], (1.0, 1.0, 1.0))]
    extra: dict[str, FixedGainPolicy] = {}
    if args.constant:
        extra = {
            f.facility_id: best_constant(f, g.policy(f)) for f, g in zip(fleet, tuned, strict=True)
        }
        names.append("constant")
    rmse = {}
    for season, day in seasons.items():
        facs, pols = [], []
        for f, g in zip(fleet, tuned, strict=True):
            p = _policies(f, g.multipliers)
            if extra:
                p["constant"] = extra[f.facility_id]
            facs += [f] * len(names)
            pols += [p[n] for n in names]
        recs = evaluate(facs, pols, days=args.days, seed=args.test_seed, start_day=day)
        rmse[season] = np.array([r.rmse_vpd_kpa for r in recs]).reshape(len(fleet), len(names))
    pooled = np.sqrt(np.mean([rmse[s] ** 2 for s in SEASONS], axis=0))
    col = {n: i for i, n in enumerate(names)}

    def wins(table: Any, who: str) -> Any:
        rivals = [col[f"{who}_{r}"] for r in RIVALS[:-1]] + [col["default"]]
        return np.all(table[:, [col[who]]] < table[:, rivals], axis=1)

    each = np.all([wins(rmse[s], "oracle") for s in SEASONS], axis=0)
    pooled_win = wins(pooled, "oracle")
    simc_each = np.all([wins(rmse[s], "simc") for s in SEASONS], axis=0)
    simc_pooled = wins(pooled, "simc")
    shown = [n for n in names if not n.startswith("simc_")]
    print(f"{'facility':8s} {'type':10s} {'zone':4s} " + " ".join(f"{n:>8s}" for n in shown)
          + "  lost to (winter | summer)")  # fmt: skip
    for i, f in enumerate(fleet):
        lost = [
            ",".join(
                r
                for r in RIVALS
                if not rmse[s][i, col["oracle"]] < rmse[s][i, col[_name("oracle", r)]]
            )
            or "-"
            for s in SEASONS
        ]
        print(f"{f.facility_id:8s} {f.equipment[:10]:10s} {f.climate_zone:4s} "
              + " ".join(f"{pooled[i, col[n]]:8.4f}" for n in shown)
              + f"  {lost[0]} | {lost[1]}")  # fmt: skip
    n = len(fleet)
    indoor = np.array([f.facility_type != "greenhouse" for f in fleet])
    summary: dict[str, Any] = {
        "facilities": n,
        "each_season": float(each.mean()),
        "pooled": float(pooled_win.mean()),
        "simc_each_season": float(simc_each.mean()),
        "simc_pooled": float(simc_pooled.mean()),
        "each_season_indoor": float(each[indoor].mean()) if indoor.any() else None,
        "fleet_rmse": {k: float(pooled[:, col[k]].mean()) for k in names},
        "tune_seconds_mean": float(np.mean([g.seconds for g in tuned])),
        "tune_evaluations_mean": float(np.mean([g.evaluations for g in tuned])),
        "facility_days_per_fit": float(
            np.mean([g.evaluations for g in tuned]) * len(DEFAULT_TUNING.train_days)
        ),
        "cache_load_seconds": t_tune,
        "test_days": args.days,
    }
    if extra:
        const = pooled[:, col["constant"]]
        orc = pooled[:, col["oracle"]]
        summary["schedule_vs_constant"] = {
            "oracle_better": int((orc < const).sum()),
            "median_relative_gain_pct": float(np.median((const - orc) / const) * 100),
            "fleet_oracle": float(orc.mean()),
            "fleet_constant": float(const.mean()),
        }
    print(f"oracle beats every rival in each season on {each.sum()}/{n} facilities "
          f"({100 * each.mean():.0f} %), pooled over both on {pooled_win.sum()}/{n}; "
          f"SIMC on {simc_each.sum()}/{n} ({simc_pooled.sum()} pooled)")  # fmt: skip
    print(json.dumps(summary))


def _name(who: str, rival: str) -> str:
    return "default" if rival == "default" else f"{who}_{rival}"


if __name__ == "__main__":
    main()
