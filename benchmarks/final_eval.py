"""Final evaluation of learned models: facility-days per second, jobs alone vs shared.

A job's final evaluation runs at each facility: its deployed MLP (an ``MLPPolicy``, computed
inside the compiled kernel) over ``eval.final-days`` (180 in Table II) on the facility's 10
zones.  A bundled final EVALUATE message carries every job's model; measured here, in one
process and side by side:

* ``alone``: each job's evaluation in its own call (one :func:`hierfedcea.sim.evaluate` of
  one facility, 10 lanes: the kernel's 16-lane tiles 10/16 full), as the bundled message
  was handled before :func:`hierfedcea.clients.facility.evaluate_models`;
* ``shared``: all ``--jobs`` models in one call (lanes = jobs x zones, each job with its
  own seed), what the bundled message does now; the metrics are checked bit for bit
  equal to the ``alone`` ones;
* the per-round evaluation (6 h, every round, its preparation cached): 20 rounds of the
  same jobs, alone and shared;
* for reference, the 30-facility fleet under one MLP and under the oracle over
  ``--fleet-days`` (300 lanes, end to end).

Half of the jobs use one seed and half another (two fleets in one run).  Facility-days
count every job's evaluation; they are given per second of wall time (median of
``--repeats``) and per CPU second of the process (``time.process_time``: less sensitive
to the other processes of a shared machine).  The simulator never sets thread counts:
run it alone on the core.  Prints a table; the last line is a JSON object (``speedup`` =
shared / alone, wall time).

Measured 2026-12-17 at commit b295208 (2 cores, load average 9-11): 8 jobs x 180 d at one
facility alone 80, shared 129 facility-days/s (1.61x; per CPU second 226 and 363, 1.60x);
814e08f's ``hierfedcea`` with ``--no-shared`` right before: alone 205 per CPU second.  At
1c8b72d (load 10-12): shared / alone 1.65x per CPU second; per-round evaluations 1.55x.
See docs/performance.md, "The evaluation path".
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import numpy as np

from hierfedcea.sim import MLPPolicy, evaluate, make_fleet, oracle_policy


def _models(n: int) -> list[MLPPolicy]:
    """``n`` small-weight models (a stable loop, gains varying with the operating point)."""
    out = []
    for j in range(n):
        rng = np.random.default_rng(j)
        w1, b1, w2, b2 = (rng.normal(0, 0.1, s) for s in ((3, 7), (3,), (3, 3), (3,)))
        out.append(MLPPolicy(w1, b1, w2, b2))
    return out


#: CPU seconds of this process per run, by case (the machine is shared: wall time is noisy).
CPU: dict[str, float] = {}


def _timed(name: str, fn: Callable[[], object], repeats: int) -> tuple[float, object]:
    """Median wall seconds of ``repeats`` runs of ``fn`` and its last result (CPU in CPU)."""
    times, cpu, out = [], [], None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    CPU[name] = statistics.median(cpu)
    return statistics.median(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--days", type=float, default=180.0, help="final-evaluation days")
    parser.add_argument("--jobs", type=int, default=8, help="jobs' models at the facility")
    parser.add_argument("--facility", type=int, default=3, help="index in the 30-fleet")
    parser.add_argument("--fleet-days", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument(
        "--no-shared",
        action="store_true",
        help="skip the shared call (to time an older checkout's hierfedcea via PYTHONPATH)",
    )
    args = parser.parse_args()

    fleet = make_fleet(30, "full", seed=0)
    fac = fleet[args.facility]
    models = _models(args.jobs)
    seeds = [101 + (j % 2) for j in range(args.jobs)]
    evaluate([fac], models[:1], days=0.01, seed=0)  # compile or load the kernel

    def alone() -> list[dict[str, object]]:
        return [
            evaluate([fac], [m], days=args.days, seed=s, start_day=10)[0].as_dict()
            for m, s in zip(models, seeds, strict=True)
        ]

    def shared() -> list[dict[str, object]]:
        recs = evaluate([fac] * args.jobs, models, days=args.days, seed=seeds, start_day=10)
        return [r.as_dict() for r in recs]

    t_one, _ = _timed("one", lambda: evaluate([fac], models[:1], days=args.days, seed=101), 1)
    t_alone, rec_alone = _timed("alone", alone, args.repeats)
    t_shared, rec_shared = (
        (float("nan"), rec_alone) if args.no_shared else _timed("shared", shared, args.repeats)
    )
    CPU.setdefault("shared", float("nan"))
    # the per-round evaluation (6 h, prepared once and cached): 20 rounds of every job
    round_days = 0.25

    def rounds_alone() -> None:
        for _ in range(20):
            for m, s in zip(models, seeds, strict=True):
                evaluate([fac], [m], days=round_days, seed=s, start_day=10)

    def rounds_shared() -> None:
        for _ in range(20):
            evaluate([fac] * args.jobs, models, days=round_days, seed=seeds, start_day=10)

    t_ralone, _ = _timed("rounds_alone", rounds_alone, 1)
    t_rshared = float("nan") if args.no_shared else _timed("rounds_shared", rounds_shared, 1)[0]
    np.testing.assert_equal(rec_shared, rec_alone)  # the same metrics, bit for bit
    mlp = [models[0]] * len(fleet)
    oracle = [oracle_policy(f) for f in fleet]
    t_mlp, _ = _timed(
        "fleet_mlp", lambda: evaluate(fleet, mlp, days=args.fleet_days, seed=1), args.repeats
    )
    t_orc, _ = _timed(
        "fleet_oracle", lambda: evaluate(fleet, oracle, days=args.fleet_days, seed=1), 1
    )

    fd = args.jobs * args.days
    fleet_fd = len(fleet) * args.fleet_days
    rows = [
        (f"1 facility x {args.days:g} d, one MLP", f"{args.days / t_one:.0f} facility-days/s"),
        (
            f"{args.jobs} jobs x {args.days:g} d at one facility, alone",
            f"{fd / t_alone:.0f} facility-days/s ({t_alone:.1f} s)",
        ),
        (
            f"{args.jobs} jobs x {args.days:g} d at one facility, shared",
            f"{fd / t_shared:.0f} facility-days/s ({t_shared:.1f} s)",
        ),
        ("    shared / alone (same run, metrics bit-equal)", f"{t_alone / t_shared:.2f}x"),
        (
            f"per-round 6 h x {args.jobs} jobs x 20 rounds: alone, shared",
            f"{t_ralone:.2f} s, {t_rshared:.2f} s ({t_ralone / t_rshared:.2f}x)",
        ),
        (f"fleet 30 x {args.fleet_days:g} d, MLP", f"{fleet_fd / t_mlp:.0f} facility-days/s"),
        (f"fleet 30 x {args.fleet_days:g} d, oracle", f"{fleet_fd / t_orc:.0f} facility-days/s"),
    ]
    per_cpu = {  # facility-days per CPU second of this process
        "one": args.days / CPU["one"],
        "alone": fd / CPU["alone"],
        "shared": fd / CPU["shared"],
        "fleet_mlp": fleet_fd / CPU["fleet_mlp"],
        "fleet_oracle": fleet_fd / CPU["fleet_oracle"],
    }
    rows.append(
        (
            "per CPU second: one, alone, shared, fleet MLP, oracle",
            ", ".join(f"{v:.0f}" for v in per_cpu.values()),
        )
    )
    rows.append(
        ("    shared / alone per CPU second", f"{per_cpu['shared'] / per_cpu['alone']:.2f}x")
    )
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    print(
        json.dumps(
            {
                "single_facility_days_per_s": round(args.days / t_one, 1),
                "alone_facility_days_per_s": round(fd / t_alone, 1),
                "shared_facility_days_per_s": round(fd / t_shared, 1),
                "speedup": round(t_alone / t_shared, 2),
                "round_eval_speedup": round(t_ralone / t_rshared, 2),
                "fleet_mlp_facility_days_per_s": round(fleet_fd / t_mlp, 1),
                "fleet_oracle_facility_days_per_s": round(fleet_fd / t_orc, 1),
                "per_cpu_s": {k: round(v, 1) for k, v in per_cpu.items()},
                "jobs": args.jobs,
                "days": args.days,
                "fleet_days": args.fleet_days,
                "repeats": args.repeats,
            }
        )
    )


if __name__ == "__main__":
    main()
