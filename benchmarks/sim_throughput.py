"""Closed-loop simulator throughput: facility-days per second on one core.

Measures, in one process and side by side:

* the first call's cost (numba compile, or load from the on-disk cache) and whether the
  cache was hit;
* the 30-facility full-heterogeneity fleet (10 zones each, 10-s steps, oracle gains
  recomputed every 60 s) over ``--days`` simulated days with the numba kernel, end to end
  (weather, disturbances, lanes, initial state, kernel, records), best and median of
  ``--repeats`` runs;
* the same fleet with the commissioning-default (fixed-gain) controllers;
* the pure-numpy reference path on the same fleet for 0.25 day, and the speed-up ratio;
* one facility for 6 simulated hours (the per-round evaluation of a Flower client).

Prints a table; the last line is a JSON object with ``facility_days_per_s`` (the median
oracle-fleet figure).  The simulator never sets thread counts: run it alone on the core.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

from hierfedcea.sim import default_policy, evaluate, make_fleet, oracle_policy
from hierfedcea.sim.drivers import get_numba_runner


def _timed(fn: Any, repeats: int) -> list[float]:
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=float, default=10.0, help="simulated days per fleet run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    fleet = make_fleet(30, "full", seed=0)
    oracle = [oracle_policy(f) for f in fleet]
    fixed = [default_policy(f) for f in fleet]

    t0 = time.perf_counter()
    evaluate(fleet[:1], oracle[:1], days=0.01, seed=0)
    first_call_s = time.perf_counter() - t0
    stats = get_numba_runner().stats  # the numba dispatcher counts cache hits and misses
    cache = "hit" if stats.cache_hits else "miss (compiled)"

    fac_days = len(fleet) * args.days
    t_oracle = _timed(lambda: evaluate(fleet, oracle, days=args.days, seed=1), args.repeats)
    t_fixed = _timed(lambda: evaluate(fleet, fixed, days=args.days, seed=1), args.repeats)
    t_numpy = _timed(lambda: evaluate(fleet, oracle, days=0.25, seed=1, backend="numpy"), 1)
    t_numba_short = _timed(lambda: evaluate(fleet, oracle, days=0.25, seed=1), args.repeats)
    t_single = _timed(lambda: evaluate(fleet[:1], oracle[:1], days=0.25, seed=2), 20)

    med_oracle = fac_days / statistics.median(t_oracle)
    best_oracle = fac_days / min(t_oracle)
    med_fixed = fac_days / statistics.median(t_fixed)
    numpy_rate = len(fleet) * 0.25 / t_numpy[0]
    numba_short = len(fleet) * 0.25 / statistics.median(t_numba_short)
    rows = [
        ("first call (compile or cache load)", f"{first_call_s:.2f} s, cache {cache}"),
        (
            f"fleet 30 x {args.days:g} d, oracle, numba (median)",
            f"{med_oracle:.0f} facility-days/s",
        ),
        ("    best of repeats", f"{best_oracle:.0f} facility-days/s"),
        ("    one 180-day fleet evaluation", f"{30 * 180 / med_oracle:.0f} s"),
        (f"fleet 30 x {args.days:g} d, fixed gains, numba", f"{med_fixed:.0f} facility-days/s"),
        ("fleet 30 x 0.25 d, oracle, numba", f"{numba_short:.0f} facility-days/s"),
        ("fleet 30 x 0.25 d, oracle, numpy reference", f"{numpy_rate:.1f} facility-days/s"),
        ("    numba / numpy speed-up (same run)", f"{numba_short / numpy_rate:.0f}x"),
        ("1 facility x 6 h (median of 20)", f"{1000 * statistics.median(t_single):.1f} ms"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    print(
        json.dumps(
            {
                "facility_days_per_s": round(med_oracle, 1),
                "facility_days_per_s_best": round(best_oracle, 1),
                "facility_days_per_s_fixed_gains": round(med_fixed, 1),
                "numpy_facility_days_per_s": round(numpy_rate, 2),
                "numba_over_numpy": round(numba_short / numpy_rate, 1),
                "single_facility_6h_ms": round(1000 * statistics.median(t_single), 2),
                "first_call_s": round(first_call_s, 2),
                "cache": cache,
                "days": args.days,
                "repeats": args.repeats,
            }
        )
    )


if __name__ == "__main__":
    main()
