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
* one facility for 6 simulated hours (the per-round evaluation of a Flower client);
* the compiled kernel alone (``tiles.run_numba`` on the prepared oracle fleet, one call
  over ``--kernel-days``) and its flops per zone-step, counted from the code by
  :func:`hierfedcea.sim.flops.flops_per_zone_step` (convention there: + - * / count 1, a
  fused multiply-add 2, exp its 35 as written, min/max/compare/select and integer work 0);
* the peak float64 flop rate of one core (:func:`peak_flops`: numba loops of independent
  multiply-add chains on data in L1, best of two loop shapes and several repeats).

``fraction_of_peak`` = kernel flops per zone-step x kernel zone-steps per second / peak,
both in float64, the kernel's precision, per second of wall time (the issue's figure);
``fraction_of_peak_cpu`` is the same ratio per second of the thread's CPU time
(``time.thread_time``).  On an idle core the two agree; on a shared one the kernel's
0.5-1 s runs are preempted far more often than the peak's 20-ms runs, so the wall-time
ratio measures the machine's load as much as the kernel.  Prints a table; the last
line is a JSON object with ``facility_days_per_s`` (the median oracle-fleet figure, end
to end), ``fraction_of_peak`` and ``fraction_of_peak_cpu``.  The simulator never sets
thread counts: run it alone on the core.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from typing import Any

import numba
import numpy as np

from hierfedcea.sim import default_policy, evaluate, layout, make_fleet, oracle_policy
from hierfedcea.sim.closed_loop import GRID_DT_S, OVERSHOOT_WINDOW_S, _policy_rows, _prepare
from hierfedcea.sim.flops import flops_per_zone_step
from hierfedcea.sim.plant import DT_S
from hierfedcea.sim.tiles import get_tile_kernel, run_numba

_CHAINS = 16  # dependent multiply-adds per element and pass (latency 4 x 2 FMA pipes = 8)


@numba.njit(fastmath={"contract"}, error_model="numpy", nogil=True)
def _fma_rows(x, a, b, reps):  # type: ignore[no-untyped-def]
    """Elements independent (vectorised), 16 dependent multiply-adds each per pass."""
    for _ in range(reps):
        for i in range(x.size):
            y = x[i]
            for _r in range(_CHAINS):
                y = y * a + b
            x[i] = y
    return x


@numba.njit(fastmath={"contract"}, error_model="numpy", nogil=True)
def _fma_blocks(x, a, b, reps):  # type: ignore[no-untyped-def]
    """Eight independent accumulators per element (eight vector chains in flight)."""
    for _ in range(reps):
        for i in range(x.shape[1]):
            y0, y1, y2, y3 = x[0, i], x[1, i], x[2, i], x[3, i]
            y4, y5, y6, y7 = x[4, i], x[5, i], x[6, i], x[7, i]
            for _r in range(_CHAINS // 2):
                y0, y1, y2, y3 = y0 * a + b, y1 * a + b, y2 * a + b, y3 * a + b
                y4, y5, y6, y7 = y4 * a + b, y5 * a + b, y6 * a + b, y7 * a + b
            x[0, i], x[1, i], x[2, i], x[3, i] = y0, y1, y2, y3
            x[4, i], x[5, i], x[6, i], x[7, i] = y4, y5, y6, y7
    return x


def peak_flops(repeats: int = 7, flop_target: float = 4e8) -> tuple[float, float]:
    """Best measured float64 flop rate of one core (flop/s): multiply-add chains in L1.

    Each pass does 2 flops (a multiply and an add, fused) per chain step on every
    element; the arrays (512 B to 16 KiB) stay in L1.  Best over two loop shapes, several
    sizes and ``repeats`` runs: contention from other processes only lowers a run.
    Returns (per second of wall time, per second of this thread's CPU time).
    """
    best, best_cpu = 0.0, 0.0
    for shape, fn, steps in (  # multiply-adds per element and pass
        ((64,), _fma_rows, _CHAINS),
        ((256,), _fma_rows, _CHAINS),
        ((8, 16), _fma_blocks, _CHAINS // 2),
        ((8, 64), _fma_blocks, _CHAINS // 2),
    ):
        x = np.ones(shape)
        flops_per_pass = 2.0 * steps * x.size
        reps = max(1, int(flop_target / flops_per_pass))
        fn(x, 0.999999, 1e-7, 1)
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.thread_time()
            fn(x, 0.999999, 1e-7, reps)
            best = max(best, flops_per_pass * reps / (time.perf_counter() - t0))
            best_cpu = max(best_cpu, flops_per_pass * reps / (time.thread_time() - c0))
    return best, best_cpu


def kernel_rate(days: float, repeats: int) -> tuple[float, float, float]:
    """Zone-steps per second of the compiled kernel alone (wall, CPU), flops per zone-step.

    The 30-facility oracle fleet is prepared once (weather, disturbances, lanes); each
    repeat runs ``tiles.run_numba`` (pack into tiles, kernel, unpack) over ``days`` from
    the same initial state.  The flops are counted on the same arrays over one minute.
    """
    fleet = tuple(make_fleet(30, "full", seed=0))
    pols = [oracle_policy(f) for f in fleet]
    n_steps = round(days * 86400.0 / DT_S)
    prep = _prepare(fleet, 1, 0, days, True, n_steps)
    lanes = prep.lanes
    rows = [_policy_rows(pol, f) for pol, f in zip(pols, fleet, strict=True)]
    kind = np.array([rows[i][0] for i in lanes.facility], dtype=np.int64)
    pol_arr = np.array([rows[i][1] for i in lanes.facility])
    pnom = np.array([rows[i][2] for i in lanes.facility])
    _, n, wx, ev = prep.events[0]
    consts = (DT_S, GRID_DT_S, 6, 0, 0, OVERSHOOT_WINDOW_S / DT_S, False)

    def args() -> tuple[Any, ...]:
        return (
            lanes.params, pnom, prep.state.copy(), np.zeros((lanes.n, layout.N_METRIC)),
            np.zeros((lanes.n, layout.N_LEDGER)), prep.buffer.copy(), prep.rng.copy(),
            lanes.delays, wx, lanes.facility, ev, kind, pol_arr, np.zeros((lanes.n, 3)),
            np.zeros((lanes.n, 0, layout.N_TRACE)),
        )  # fmt: skip

    times, cpu = [], []
    runner: Any = run_numba
    for _ in range(repeats):
        a = args()
        t0, c0 = time.perf_counter(), time.thread_time()
        runner(*a, 0, n, 0, *consts)
        times.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    flops = flops_per_zone_step(args(), 0, 6, consts)
    return lanes.n * n / min(times), lanes.n * n / min(cpu), flops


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
    parser.add_argument("--kernel-days", type=float, default=2.0, help="days of the kernel run")
    args = parser.parse_args()

    fleet = make_fleet(30, "full", seed=0)
    oracle = [oracle_policy(f) for f in fleet]
    fixed = [default_policy(f) for f in fleet]

    t0 = time.perf_counter()
    evaluate(fleet[:1], oracle[:1], days=0.01, seed=0)
    first_call_s = time.perf_counter() - t0
    stats = get_tile_kernel().stats  # the numba dispatcher counts cache hits and misses
    cache = "hit" if stats.cache_hits else "miss (compiled)"

    fac_days = len(fleet) * args.days
    t_oracle = _timed(lambda: evaluate(fleet, oracle, days=args.days, seed=1), args.repeats)
    t_fixed = _timed(lambda: evaluate(fleet, fixed, days=args.days, seed=1), args.repeats)
    t_numpy = _timed(lambda: evaluate(fleet, oracle, days=0.25, seed=1, backend="numpy"), 1)
    t_numba_short = _timed(lambda: evaluate(fleet, oracle, days=0.25, seed=1), args.repeats)
    t_single = _timed(lambda: evaluate(fleet[:1], oracle[:1], days=0.25, seed=2), 20)
    # kernel and peak alternately, best of each: on a shared machine other processes only
    # slow a measurement down, and alternating exposes both to the same conditions
    zone_steps_per_s, peak, flops = 0.0, 0.0, 0.0
    cpu_zone_steps_per_s, cpu_peak = 0.0, 0.0
    for _ in range(args.repeats):
        rate, cpu_rate, flops = kernel_rate(args.kernel_days, 1)
        zone_steps_per_s = max(zone_steps_per_s, rate)
        cpu_zone_steps_per_s = max(cpu_zone_steps_per_s, cpu_rate)
        wall_peak, thread_peak = peak_flops(repeats=3)
        peak = max(peak, wall_peak)
        cpu_peak = max(cpu_peak, thread_peak)
    achieved = zone_steps_per_s * flops
    cpu_achieved = cpu_zone_steps_per_s * flops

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
        (
            f"kernel alone, 300 lanes x {args.kernel_days:g} d (best)",
            f"{zone_steps_per_s / 1e6:.2f} M zone-steps/s"
            f" = {zone_steps_per_s / 86400.0:.0f} facility-days/s",
        ),
        ("    flops per zone-step (counted from the code)", f"{flops:.1f}"),
        ("    achieved", f"{achieved / 1e9:.2f} GFLOP/s float64"),
        ("peak of one core (FMA chains in L1, float64)", f"{peak / 1e9:.2f} GFLOP/s"),
        ("fraction of peak (wall time)", f"{achieved / peak:.3f}"),
        (
            "    per CPU second of the thread: kernel, peak",
            f"{cpu_achieved / 1e9:.2f}, {cpu_peak / 1e9:.2f} GFLOP/s",
        ),
        ("fraction of peak (CPU time)", f"{cpu_achieved / cpu_peak:.3f}"),
    ]
    width = max(len(r[0]) for r in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")
    print(
        json.dumps(
            {
                "facility_days_per_s": round(med_oracle, 1),
                "fraction_of_peak": round(achieved / peak, 3),
                "fraction_of_peak_cpu": round(cpu_achieved / cpu_peak, 3),
                "kernel_zone_steps_per_s": round(zone_steps_per_s),
                "flops_per_zone_step": round(flops, 1),
                "achieved_gflops": round(achieved / 1e9, 3),
                "peak_gflops": round(peak / 1e9, 3),
                "precision": "float64",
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
