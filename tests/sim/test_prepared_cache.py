"""Short runs are prepared once and cached: the cache must never change a result."""

from __future__ import annotations

import numpy as np

from hierfedcea.sim import closed_loop, default_policy, evaluate, make_fleet, oracle_policy


def test_cached_preparation_gives_the_fresh_result_and_is_not_mutated_by_runs():
    fleet = make_fleet(3, "full", seed=4)
    oracle = [oracle_policy(f) for f in fleet]
    default = [default_policy(f) for f in fleet]
    closed_loop._prepared.cache_clear()
    fresh = evaluate(fleet, oracle, days=0.25, seed=7, start_day=40)
    evaluate(fleet, default, days=0.25, seed=7, start_day=40)  # another policy, same window
    again = evaluate(fleet, oracle, days=0.25, seed=7, start_day=40)
    assert closed_loop._prepared.cache_info().hits >= 2
    np.testing.assert_equal([r.as_dict() for r in again], [r.as_dict() for r in fresh])
    # and the uncached path (longer than the cache's limit) agrees on the same window
    closed_loop._prepared.cache_clear()
    uncached = closed_loop.simulate(
        fleet, oracle, 0.25, 7, 40, lanes=closed_loop.build_lanes(fleet)
    ).records
    np.testing.assert_equal([r.as_dict() for r in uncached], [r.as_dict() for r in fresh])
