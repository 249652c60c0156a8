"""On-policy labelling: the compiled per-row root finder against the array reference.

A credible-protocol facility labels the day its deployed model ran every round
(``hierfedcea.clients.onpolicy``: ``collect -> _day_data -> make_dataset``): a 1-day
closed loop of its 10 zones traced every 860 s (~1,000 states), then ``oracle_labels`` with
the tuned oracle at the integrator that oracle would hold (``hierfedcea.sim.labels``).
This builds that day the way ``_day_data`` does, for facilities ``--facilities`` of the
default fleet under ``protocol=credible`` with a freshly initialised model (seed 0) as the
deployed one, and times, best of ``--repeats`` interleaved runs, side by side:

* ``oracle_labels`` on the day's states, ``backend="numpy"`` (the solver as it was: the
  SIMC rule on arrays of the unsettled rows) and ``backend="numba"`` (default);
* the whole ``make_dataset`` of that day with either backend (``dataset.oracle_labels``
  swapped for the run), and its closed loop alone (``simulate`` + tracing).

It also counts the reference's calls of the SIMC rule and the rows each pass evaluates (the
numba path takes the same steps per row, so the same row evaluations, minus the final pass
for rows the fixed point settles), and checks that both backends give the same labels.

The tuned oracle comes from the oracle cache if it holds the facility's entry for these
sources; otherwise SIMC x (1, 1.5, 1) stands in (same cost; the table says which).

Measured (commit 5e11284, branch ``oracle``; the 2-core machine shared with three other
helpers' test runs and a benchmark, load average 7; facilities 0-2, best of 7):
``oracle_labels`` 17.6 / 22.6 / 15.3 -> 0.87 / 0.92 / 0.85 ms per day (x20 / x25 / x18),
``make_dataset`` of the day 36.3 / 34.4 / 26.5 -> 8.6 / 9.5 / 9.5 ms (x4.2 / x3.6 / x2.8),
of which the closed loop is 8.3-10.5 ms; labels identical to the last bit of float64.  Over
three runs at load 5-7 the median ratios were x20-24 (labels) and x2.8-3.6 (dataset).
The reference evaluates the rule 27 times per day on F00 (5 passes over 1,000 rows, 1 bracket
and 20 bisection passes over the 345 unsettled rows, 1 final pass: 13,245 row evaluations).
The first call in a fresh numba cache compiles the solver (14.5 s of CPU, 36 s wall at load
7); later processes load it from the disk cache (< 1 s).

Usage: ``python benchmarks/oracle_labels.py [--facilities 0,1,2] [--repeats 7]``; the last
line is JSON.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from collections.abc import Callable
from typing import Any
from unittest import mock

import numpy as np
import torch

import hierfedcea.sim.dataset as dataset_module
from hierfedcea.clients.facility import _ONPOLICY, derived_seed, facility_of
from hierfedcea.clients.onpolicy import collection_day
from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.model import PIDMLP, paper_view, state_arrays
from hierfedcea.sim import MLPPolicy, make_dataset
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import simulate
from hierfedcea.sim.dataset import SAMPLE_EVERY_S
from hierfedcea.sim.labels import oracle_labels
from hierfedcea.sim.oracle import OraclePolicy, oracle_policy
from hierfedcea.sim.policies import ScaledPolicy
from hierfedcea.sim.tuning import DEFAULT_TUNING, OracleCache, tuned_oracle


def _best(fn: Callable[[], Any], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _count_calls(oracle: Any, truth: np.ndarray, ia: np.ndarray) -> list[int]:
    """Rows of each call of the SIMC rule in the reference solver."""
    rows: list[int] = []
    original = OraclePolicy.__call__

    def counting(self: OraclePolicy, x: Any) -> Any:
        rows.append(int(np.asarray(x).shape[0]))
        return original(self, x)

    OraclePolicy.__call__ = counting  # type: ignore[method-assign]
    try:
        oracle_labels(oracle, truth, ia, backend="numpy")
    finally:
        OraclePolicy.__call__ = original  # type: ignore[method-assign]
    return rows


def one_facility(cfg: RunConfig, index: int, repeats: int) -> dict[str, Any]:
    """Times and call counts of facility ``index``'s first on-policy day."""
    fac = facility_of(cfg, index)
    tuned = OracleCache().load(fac, DEFAULT_TUNING) is not None
    oracle = tuned_oracle(fac) if tuned else ScaledPolicy(oracle_policy(fac), (1.0, 1.5, 1.0))
    arrays = state_arrays(PIDMLP(generator=torch.Generator().manual_seed(0)))
    policy = MLPPolicy.from_paper_view(paper_view(arrays), cfg.testbed.features)
    day = collection_day(cfg, 1)
    seed = derived_seed(cfg.seed, index, _ONPOLICY, day)
    kw: dict[str, Any] = {"days": 1.0, "seed": seed, "start_day": day, "policy": policy,
                          "sample_every_s": SAMPLE_EVERY_S, "labels": cfg.testbed.labels,
                          "features": cfg.testbed.features}  # fmt: skip

    def loop() -> Any:
        return simulate([fac], [policy], days=1.0, seed=seed, start_day=day,
                        trace_every_s=SAMPLE_EVERY_S)  # fmt: skip

    res = loop()
    d = res.traces.data.transpose(1, 0, 2).reshape(-1, L.N_TRACE)
    truth, ia = d[:, L.T_XT0 : L.T_XT6 + 1], d[:, L.T_KI] * d[:, L.T_XT6]
    y_ref = oracle_labels(oracle, truth, ia, backend="numpy")
    y_new = oracle_labels(oracle, truth, ia)  # compiles or loads the solver
    rows = _count_calls(oracle, truth, ia)
    n = truth.shape[0]
    middle = rows[5:-1]  # after 4 fixed-point passes and the residual check, before the final
    reference = functools.partial(oracle_labels, backend="numpy")

    def labels_ref() -> Any:
        return oracle_labels(oracle, truth, ia, backend="numpy")

    def labels_new() -> Any:
        return oracle_labels(oracle, truth, ia)

    def dataset_ref() -> Any:
        with mock.patch.object(dataset_module, "oracle_labels", reference):
            return make_dataset(fac, **kw)

    def dataset_new() -> Any:
        return make_dataset(fac, **kw)

    runs = {"ref": labels_ref, "new": labels_new, "ds_ref": dataset_ref, "ds_new": dataset_new,
            "loop": loop}  # fmt: skip
    t = dict.fromkeys(runs, float("inf"))
    for _ in range(repeats):  # interleaved, so that load changes hit every side alike
        for name, fn in runs.items():
            t[name] = min(t[name], _best(fn, 1))
    return {
        "facility": fac.facility_id, "tuned_oracle_cached": tuned, "states": n,
        "calls": len(rows), "row_evaluations": sum(rows), "unsettled": middle[0] if middle else 0,
        "bracket_passes": max(len(middle) - 20, 0), "bisection_passes": min(len(middle), 20),
        "labels_equal": bool(np.array_equal(y_ref, y_new)),
        "labels_max_rel_diff": float(np.max(np.abs(y_new / y_ref - 1.0))),
        **{f"{k}_ms": 1e3 * v for k, v in t.items()},
    }  # fmt: skip


def main() -> None:
    """Run the comparison and print the table and a JSON line."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--facilities", default="0,1,2")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = with_overrides(RunConfig(), {"protocol": "credible"})
    out = [one_facility(cfg, int(i), args.repeats) for i in args.facilities.split(",")]
    print(f"{'fac':>4} {'tuned':>5} {'states':>6} {'calls':>5} {'row-ev':>7} {'unset':>5} "
          f"{'labels ref':>10} {'numba':>7} {'x':>5} {'dataset ref':>11} {'numba':>7} "
          f"{'x':>5} {'loop':>6}  equal")  # fmt: skip
    for r in out:
        print(f"{r['facility']:>4} {r['tuned_oracle_cached']!s:>5} {r['states']:>6} "
              f"{r['calls']:>5} {r['row_evaluations']:>7} {r['unsettled']:>5} "
              f"{r['ref_ms']:>8.2f}ms {r['new_ms']:>5.2f}ms {r['ref_ms'] / r['new_ms']:>5.1f} "
              f"{r['ds_ref_ms']:>9.2f}ms {r['ds_new_ms']:>5.2f}ms "
              f"{r['ds_ref_ms'] / r['ds_new_ms']:>5.2f} {r['loop_ms']:>4.1f}ms  "
              f"{r['labels_equal']}")  # fmt: skip
    ratio = {
        "labels": float(np.median([r["ref_ms"] / r["new_ms"] for r in out])),
        "make_dataset": float(np.median([r["ds_ref_ms"] / r["ds_new_ms"] for r in out])),
    }
    print(json.dumps({"facilities": out, "median_speedup": ratio}))


if __name__ == "__main__":
    main()
