"""Several runs in one call (per-facility seeds, repeated facilities) equal the runs alone.

The final evaluations of a bundled message simulate every job's model at one facility in
one call (lanes = jobs x zones): each run's metrics must be exactly those of its own call,
on both drivers, and the shared call must agree with the numpy reference.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim import disturbances
from hierfedcea.sim.closed_loop import evaluate, simulate
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.plant import build_lanes
from hierfedcea.sim.policies import MLPPolicy, ScaledPolicy, default_policy


def _mlp(seed: int, feature_mode: str = "paper") -> MLPPolicy:
    rng = np.random.default_rng(seed)  # small weights: a stable loop
    w = [rng.normal(0, 0.1, s) for s in ((3, 7), (3,), (3, 3), (3,))]
    return MLPPolicy(*w, feature_mode=feature_mode)


def _runs():  # type: ignore[no-untyped-def]
    fleet = make_fleet(30, "full", seed=0)
    f, g = fleet[3], fleet[14]  # an indoor farm and a greenhouse
    return [
        (f, _mlp(0), 11),
        (f, _mlp(1), 11),  # same facility and seed, another model
        (f, _mlp(0), 12),  # same model, another seed
        (g, _mlp(2, "integral-action"), 11),
        (g, oracle_policy(g), 5),
        (f, default_policy(f), 11),
        (g, ScaledPolicy((lambda x: oracle_policy(g)(x)), (0.8, 1.0, 1.0)), 5),  # Python-side
    ]


@pytest.mark.parametrize("days", [0.25, 2.5])  # cached preparation; chunked, uncached
def test_shared_call_equals_each_run_alone_exactly(days: float) -> None:
    runs = _runs()
    facs, pols, seeds = (list(c) for c in zip(*runs, strict=True))
    kw: dict[str, Any] = {"days": days, "start_day": 30, "chunk_days": 1}
    shared = evaluate(facs, pols, seed=seeds, **kw)
    for (fac, pol, seed), rec in zip(runs, shared, strict=True):
        (alone,) = evaluate([fac], [pol], seed=seed, **kw)
        np.testing.assert_equal(rec.as_dict(), alone.as_dict())  # bit for bit (nan == nan)
    # the seed matters: same facility and model, two seeds
    assert shared[0].rmse_vpd_kpa != shared[2].rmse_vpd_kpa


def test_shared_call_agrees_with_the_numpy_reference() -> None:
    runs = _runs()
    facs, pols, seeds = (list(c) for c in zip(*runs, strict=True))
    kw: dict[str, Any] = {"days": 0.1, "seed": seeds, "ledger": True}
    fast = simulate(facs, pols, backend="numba", **kw)
    ref = simulate(facs, pols, backend="numpy", **kw)
    for a, b in zip(fast.records, ref.records, strict=True):
        for key, value in a.as_dict().items():
            if isinstance(value, float):
                assert value == pytest.approx(b.as_dict()[key], rel=1e-9, abs=1e-12, nan_ok=True)
    np.testing.assert_allclose(fast.state, ref.state, rtol=1e-9, atol=1e-12)
    # one int seed is the same as that seed for every facility
    one = simulate(facs, pols, days=0.1, seed=11)
    many = simulate(facs, pols, days=0.1, seed=[11] * len(facs))
    np.testing.assert_equal([r.as_dict() for r in one.records], [r.as_dict() for r in many.records])


def test_repeated_facility_draws_its_events_once_and_the_same() -> None:
    fleet = make_fleet(4, "full", seed=2)
    facs = (fleet[1], fleet[1], fleet[2], fleet[1])
    lanes = build_lanes(facs)
    got = disturbances.events(lanes, [3, 3, 3, 4], 20, 0, 300, 300.0)
    for fi, seed in enumerate([3, 3, 3, 4]):
        alone = disturbances.events(build_lanes((facs[fi],)), seed, 20, 0, 300, 300.0)
        np.testing.assert_array_equal(got[lanes.facility == fi], alone)
    assert not np.array_equal(got[lanes.facility == 0], got[lanes.facility == 3])


@pytest.mark.parametrize(
    ("seed", "match"),
    [([0], "one seed per facility"), ([0, -1], "seed"), ([0, 1.5], "seed"), ([True, 0], "seed")],
)
def test_bad_per_facility_seeds_name_the_value(seed: object, match: str) -> None:
    facs = make_fleet(2)
    with pytest.raises(ConfigError, match=match):
        simulate(facs, [default_policy(f) for f in facs], days=0.1, seed=seed)  # type: ignore[arg-type]
