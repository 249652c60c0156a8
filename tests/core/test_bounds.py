"""Bounded influence: one reply cannot move a tier by more than the round's bound, or weigh
without limit (core.bounds, applied by core.hierarchical.aggregate_round)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from hierfedcea.core import (
    HierFedCEAParams,
    InfluenceBounds,
    Reply,
    StrategyState,
    aggregate_round,
    arrays_for,
    skip_round,
)
from hierfedcea.core.bounds import bound_num_examples, bound_updates, norm_bound
from hierfedcea.errors import ConfigError

from ._fakes import GENERIC_MAP, FakeFleet, generic_arrays

NO_TRUST = HierFedCEAParams(trust=False)


def test_norm_bound_is_the_median_times_the_factor_capped_by_the_absolute_bound():
    norms = [1.0, 2.0, 3.0, 100.0]
    assert norm_bound(norms, 3.0, 0.0) == (pytest.approx(3.0 * 2.5), 2.5)
    assert norm_bound(norms, 3.0, 4.0)[0] == 4.0
    assert norm_bound(norms, 0.0, 0.0)[0] == np.inf


def test_clip_rescales_only_the_long_updates_and_keeps_their_direction():
    rng = np.random.default_rng(0)
    rows = rng.normal(size=(5, 7))
    rows[3] *= 1e6
    out, nb = bound_updates(rows, InfluenceBounds(median_factor=2.0), 0.0)
    median = float(np.median(np.linalg.norm(rows, axis=1)))
    assert nb.bound == pytest.approx(2.0 * median)
    assert nb.exceeded == (False, False, False, True, False)
    assert np.linalg.norm(out[3]) == pytest.approx(nb.bound)
    cos = out[3] @ rows[3] / np.linalg.norm(out[3]) / np.linalg.norm(rows[3])
    assert cos == pytest.approx(1.0)
    assert_allclose(np.delete(out, 3, axis=0), np.delete(rows, 3, axis=0))
    unchanged, off = bound_updates(rows, InfluenceBounds(mode="off"), 0.0)
    assert_allclose(unchanged, rows)
    assert off.bound == np.inf


def test_num_examples_are_capped_absolutely_by_growth_and_by_the_round_median():
    b = InfluenceBounds(max_num_examples=1e4, num_examples_growth=2.0, num_examples_factor=10.0)
    reported = {"a": 100.0, "b": 120.0, "c": 1e12, "d": 500.0, "e": 90.0}
    out, over = bound_num_examples(reported, {"d": 200.0}, b)
    assert out["a"] == 100.0
    assert out["b"] == 120.0
    assert out["e"] == 90.0
    assert out["c"] == 10.0 * 120.0  # ten times the round median (120) is the tightest cap
    assert out["d"] == 400.0  # at most twice its previous report
    assert set(over) == {"c", "d"}
    assert "growth" in over["d"]


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mode", "soft"),
        ("median_factor", -1.0),
        ("median_factor", float("inf")),
        ("max_norm_global", float("nan")),
        ("num_examples_growth", 0.5),
        ("num_examples_factor", 0.9),
    ],
)
def test_bounds_are_validated(field, value):
    with pytest.raises(ConfigError, match=field):
        InfluenceBounds(**{field: value})


def _poisoned(state: StrategyState, fleet: FakeFleet, params, factor: float, who: str, tiers):
    replies = fleet.replies(state, params)
    out = []
    for r in replies:
        if r.metrics["facility-id"] != who:
            out.append(r)
            continue
        sent = arrays_for(state, who, "a", params=params)
        arrays = {
            k: (sent[k] + factor * (v - sent[k])) if k.split("/")[0] in tiers else v
            for k, v in r.arrays.items()
        }
        out.append(Reply(arrays=arrays, metrics=r.metrics))
    return out


@pytest.mark.parametrize("tiers", [("cluster",), ("global", "cluster")])
def test_a_boosted_reply_moves_no_tier_by_more_than_the_bound(tiers):
    """x1e6 on one facility's cluster tier (or every tier) is clipped onto the round's bound."""
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(3))
    fleet = FakeFleet(state, {f"f{i}": "a" for i in range(5)})
    for params in (NO_TRUST, HierFedCEAParams(trust=False, bounds=InfluenceBounds("reject"))):
        clean, _ = aggregate_round(state, fleet.replies(state, params), None, params)
        attacked = _poisoned(state, fleet, params, 1e6, "f2", tiers)
        new, report = aggregate_round(state, attacked, None, params)
        for tier, name in (("global", "encoder/w"), ("cluster", "head.w")):
            old = (state.global_tier if tier == "global" else state.initial_cluster_tier)[name]
            moved = (new.global_tier if tier == "global" else new.cluster_tiers["a"])[name] - old
            ref = (clean.global_tier if tier == "global" else clean.cluster_tiers["a"])[name] - old
            assert np.linalg.norm(moved) < 3.0 * np.linalg.norm(ref)
        outcome = report.outcome("f2")
        if params.bounds.mode == "clip":
            assert outcome.accepted
            assert set(outcome.clipped) == set(tiers)
            assert report.norm_bounds["cluster"] > 0
        else:
            assert not outcome.accepted
            assert outcome.code == "norm-bound"


def test_without_bounds_the_boosted_reply_is_taken_as_the_paper_has_it():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(3))
    fleet = FakeFleet(state, {f"f{i}": "a" for i in range(5)})
    off = HierFedCEAParams(trust=False, bounds=InfluenceBounds(mode="off"))
    new, _ = aggregate_round(
        state, _poisoned(state, fleet, off, 1e6, "f2", ("cluster",)), None, off
    )
    moved = new.cluster_tiers["a"]["head.w"] - state.initial_cluster_tier["head.w"]
    assert np.linalg.norm(moved) > 1e3


def test_an_inflated_num_examples_cannot_outweigh_the_others():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(4))
    fleet = FakeFleet(state, {f"f{i}": "a" for i in range(5)})
    replies = fleet.replies(state, NO_TRUST)
    lying = [
        Reply(arrays=r.arrays, metrics={**r.metrics, "num-examples": 1e12})
        if r.metrics["facility-id"] == "f0"
        else r
        for r in replies
    ]
    _, report = aggregate_round(state, lying, None, NO_TRUST)
    median = float(np.median([r.metrics["num-examples"] for r in lying]))  # the lie included
    o = report.outcome("f0")
    assert o.reported_examples == 1e12
    assert "num-examples" in o.clipped
    assert o.num_examples <= 10.0 * median
    assert o.cluster_weight < 0.8


def test_replies_are_aggregated_in_facility_order_whatever_their_arrival_order():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(5))
    fleet = FakeFleet(state, {f"f{i}": "ab"[i % 2] for i in range(7)})
    replies = fleet.replies(state, NO_TRUST)
    a, _ = aggregate_round(state, replies, None, NO_TRUST)
    b, _ = aggregate_round(state, replies[::-1], None, NO_TRUST)
    for name, value in a.global_tier.items():
        assert np.array_equal(value, b.global_tier[name])  # bit for bit


def test_skip_round_keeps_everything_but_the_round_counter():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(6))
    fleet = FakeFleet(state, {"f0": "a", "f1": "a"})
    state, _ = aggregate_round(state, fleet.replies(state, NO_TRUST), None, NO_TRUST)
    skipped, report = skip_round(state, "RuntimeError: boom")
    assert skipped.round == state.round + 1
    assert report.global_update == "aggregation-failed"
    assert report.error == "RuntimeError: boom"
    assert skipped.registry == state.registry
    for name, value in state.global_tier.items():
        assert np.array_equal(skipped.global_tier[name], value)


def test_in_reject_mode_an_inflated_num_examples_rejects_the_reply():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(4))
    fleet = FakeFleet(state, {f"f{i}": "a" for i in range(5)})
    params = HierFedCEAParams(trust=False, bounds=InfluenceBounds(mode="reject"))
    replies = fleet.replies(state, params)
    lying = [
        Reply(arrays=r.arrays, metrics={**r.metrics, "num-examples": 1e12})
        if r.metrics["facility-id"] == "f0"
        else r
        for r in replies
    ]
    _, report = aggregate_round(state, lying, None, params)
    o = report.outcome("f0")
    assert not o.accepted
    assert o.code == "num-examples-bound"
    assert "1e+12" in o.reason
    assert len(report.accepted) == 4
