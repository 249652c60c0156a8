"""The flop counter: its convention on known code, and a stable per-zone-step count."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import GRID_DT_S, OVERSHOOT_WINDOW_S, _policy_rows, _prepare
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.flops import CountingArray, flops_per_zone_step
from hierfedcea.sim.kernel import actuate
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.plant import DT_S
from hierfedcea.sim.vecmath import exp


def _count(fn: Callable[..., Any], *arrays: Any) -> int:
    CountingArray.counter[0] = 0
    fn(*(np.array(a, dtype=float).view(CountingArray) for a in arrays))
    return CountingArray.counter[0]


def test_convention_on_known_code() -> None:
    n = 7
    x = np.linspace(0.1, 1.0, n)
    assert _count(lambda a, b: a * b + a / b - 1.0, x, x) == 4 * n  # 4 arithmetic ops
    assert _count(lambda a: np.maximum(np.abs(a), 0.5) * (a > 0.2), x) == 0  # free / masked
    # reduction 6, Estrin: r**2, r**4, r**8 and 12 multiply-adds (27), offset and scaling 2
    assert _count(exp, x) == 35 * n
    # actuate: four first-order lags y + a (u - y), 3 flops each; the flush is a mask
    p, s = np.ones((L.N_PARAM, n)), np.ones((L.N_STATE, n))
    assert _count(lambda p_, s_: actuate(p_, s_, 0.5, 0.5, 0.5, 0.5), p, s) == 12 * n


def test_unknown_transcendental_is_refused() -> None:
    with pytest.raises(TypeError, match="no flop count"):
        _count(np.log, np.ones(3))


def test_per_zone_step_count_is_stable_over_update_periods() -> None:
    facs = tuple(make_fleet(4, "full", seed=0))
    prep = _prepare(facs, 1, 0, 0.1, True, 8640)
    lanes = prep.lanes
    rows = [_policy_rows(oracle_policy(f), f) for f in facs]
    kind = np.array([rows[i][0] for i in lanes.facility], dtype=np.int64)
    pol = np.array([rows[i][1] for i in lanes.facility])
    pnom = np.array([rows[i][2] for i in lanes.facility])
    _, _, wx, ev = prep.events[0]
    args = (
        lanes.params, pnom, prep.state, np.zeros((lanes.n, L.N_METRIC)),
        np.zeros((lanes.n, L.N_LEDGER)), prep.buffer, prep.rng, lanes.delays, wx,
        lanes.facility, ev, kind, pol, np.zeros((lanes.n, 3)), np.zeros((lanes.n, 0, L.N_TRACE)),
    )  # fmt: skip
    consts = (DT_S, GRID_DT_S, 6, 0, 0, OVERSHOOT_WINDOW_S / DT_S, False)
    one = flops_per_zone_step(args, 0, 6, consts)
    two = flops_per_zone_step(args, 0, 12, consts)
    assert two == pytest.approx(one, rel=0.01)
    assert 150.0 < one < 600.0  # a few hundred: plant, control, sensors, 1/6 of the oracle
    state0 = prep.state.copy()
    flops_per_zone_step(args, 0, 6, consts)
    np.testing.assert_array_equal(prep.state, state0)  # the count runs on copies
