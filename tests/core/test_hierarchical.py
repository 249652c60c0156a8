import json

import numpy as np
import pytest
import torch
from numpy.testing import assert_allclose, assert_array_equal

from hierfedcea.core import (
    AttackConfig,
    HierFedCEAParams,
    InfluenceBounds,
    Reply,
    StrategyState,
    aggregate_round,
    arrays_for,
)
from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.tiers import TierMap

from ._fakes import GENERIC_MAP, GENERIC_SHAPES, FakeFleet, assert_tree_equal, generic_arrays

NO_TRUST = HierFedCEAParams(trust=False)


def _perturbed(sent, rng, scale=0.1):
    return {k: (v + scale * rng.normal(size=v.shape)).astype(v.dtype) for k, v in sent.items()}


def _fedavg(returned, weights, key):
    return np.average(np.stack([r[key] for r in returned]), axis=0, weights=weights)


# --------------------------------------------------------------------- reduction to FedAvg
def test_all_cluster_tier_one_cluster_is_exactly_fedavg():
    state = StrategyState.initial(TierMap.uniform(GENERIC_SHAPES, "cluster"), generic_arrays(1))
    rng = np.random.default_rng(5)
    n = rng.integers(10, 1000, size=6).astype(float)
    rets, replies = [], []
    for k in range(6):
        ret = _perturbed(arrays_for(state, f"f{k}", "leafy", params=HierFedCEAParams()), rng)
        rets.append(ret)
        replies.append(Reply.make(f"f{k}", "leafy", n[k], 5, ret))
    new, report = aggregate_round(state, replies, None, HierFedCEAParams())  # trust on: no-op
    assert report.global_update == "no-global-tier"
    assert list(new.cluster_tiers) == ["leafy"]
    for name in GENERIC_SHAPES:
        assert_allclose(
            new.cluster_tiers["leafy"][name], _fedavg(rets, n, f"cluster/{name}"), rtol=1e-12
        )


def test_all_global_tier_without_trust_is_exactly_fedavg():
    state = StrategyState.initial(TierMap.uniform(GENERIC_SHAPES, "global"), generic_arrays(2))
    rng = np.random.default_rng(6)
    n = rng.integers(10, 1000, size=5).astype(float)
    fams = ["a", "b", "a", "c", "b"]  # clusters do not matter when nothing is clustered
    rets = [_perturbed(arrays_for(state, params=NO_TRUST), rng) for _ in range(5)]
    replies = [Reply.make(f"f{k}", fams[k], n[k], 1, rets[k]) for k in range(5)]
    new, report = aggregate_round(state, replies, None, NO_TRUST)
    assert report.global_update == "aggregated"
    for name in GENERIC_SHAPES:
        assert_allclose(new.global_tier[name], _fedavg(rets, n, f"global/{name}"), rtol=1e-12)
    assert_allclose([o.global_weight for o in report.outcomes], n / n.sum(), rtol=1e-15)


def test_float32_models_stay_float32():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(3, np.float32))
    rng = np.random.default_rng(7)
    rets = [_perturbed(arrays_for(state, params=NO_TRUST), rng) for _ in range(3)]
    replies = [Reply.make(f"f{k}", "x", 10.0 * (k + 1), 1, rets[k]) for k in range(3)]
    new, _ = aggregate_round(state, replies, None, NO_TRUST)
    assert new.global_tier["encoder/w"].dtype == np.float32
    assert new.cluster_tiers["x"]["head.w"].dtype == np.float32
    assert_allclose(
        new.global_tier["encoder/w"], _fedavg(rets, [10, 20, 30], "global/encoder/w"), rtol=1e-6
    )


# --------------------------------------------------------------------- trust
def _paper_state():
    return StrategyState.initial(
        PAPER_TIER_MAP, state_arrays(PIDMLP(torch.Generator().manual_seed(0)))
    )


def test_paper_model_trust_weighting_and_a_sign_flipping_attacker():
    state = _paper_state()
    layout = state.layout
    g_ref = np.random.default_rng(0).normal(size=18)
    rng = np.random.default_rng(1)
    n = np.array([100.0, 200.0, 300.0, 400.0, 500.0])
    replies, deltas = [], []
    g_old = layout.flatten("global", state.global_tier)
    for k in range(5):
        sent = arrays_for(state, f"f{k}", "cannabis", params=HierFedCEAParams())
        d = 0.01 * (g_ref + 0.5 * rng.normal(size=18))
        if k == 4:  # Byzantine: sends the reversed update
            d = AttackConfig("sign-flip").apply(d, rng)
        glob = layout.unflatten("global", g_old + d, dtype=np.float32)
        ret = {**sent, **{f"global/{m}": a for m, a in glob.items()}}
        deltas.append(layout.flatten("global", glob) - g_old)  # exactly what the server sees
        replies.append(Reply.make(f"f{k}", "cannabis", n[k], 5, ret))
    new, report = aggregate_round(state, replies, g_ref, HierFedCEAParams())

    cos = [np.dot(d, g_ref) / np.linalg.norm(d) / np.linalg.norm(g_ref) for d in deltas]
    ts = np.maximum(cos, 0.0)
    assert ts[:4].min() > 0
    assert ts[4] == 0.0
    expected = g_old + sum(ts[k] * n[k] * deltas[k] for k in range(5)) / np.dot(ts, n)
    assert_allclose([o.trust_score for o in report.outcomes], ts, atol=1e-12)
    assert report.outcome("f4").global_weight == 0.0
    assert_allclose(
        layout.flatten("global", new.global_tier), expected.astype(np.float32), rtol=1e-6
    )


def test_all_zero_trust_keeps_the_previous_global_tier():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(4))
    g_ref = np.ones(8)
    replies = []
    for k in range(3):
        sent = arrays_for(state, params=HierFedCEAParams())
        ret = dict(sent)
        ret["global/encoder/w"] = sent["global/encoder/w"] - 0.1 * (k + 1)  # anti-aligned
        ret["cluster/head.w"] = sent["cluster/head.w"] + 1.0
        replies.append(Reply.make(f"f{k}", "x", 10.0, 1, ret))
    new, report = aggregate_round(state, replies, g_ref, HierFedCEAParams())
    assert report.global_update == "no-trusted-update"
    assert report.global_kept
    assert_array_equal(new.global_tier["encoder/w"], state.global_tier["encoder/w"])
    assert [o.trust_score for o in report.outcomes] == [0.0, 0.0, 0.0]
    assert_allclose(new.cluster_tiers["x"]["head.w"], state.initial_cluster_tier["head.w"] + 1.0)
    assert new.history[-1].global_update == "no-trusted-update"


def test_trust_needs_a_g_ref_and_an_unusable_one_keeps_tier_one():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays())
    for bad, text in [(None, "None"), (np.ones(3), r"\(3,\)")]:  # caller bugs
        with pytest.raises(ConfigError, match=text):
            aggregate_round(state, [], bad, HierFedCEAParams())
    aggregate_round(state, [], None, NO_TRUST)  # no g_ref needed without trust
    # a reference computed from a poisoned model (0 or NaN): the round goes on, tier 1 kept,
    # tier 2 still aggregated
    fleet = FakeFleet(state, {"f0": "x", "f1": "x", "f2": "x"})
    replies = fleet.replies(state, HierFedCEAParams())
    for unusable in (np.zeros(8), np.full(8, np.nan)):
        new, report = aggregate_round(state, replies, unusable, HierFedCEAParams())
        assert report.global_update == "no-reference"
        assert report.global_kept
        assert_array_equal(new.global_tier["encoder/w"], state.global_tier["encoder/w"])
        assert not np.array_equal(
            new.cluster_tiers["x"]["head.w"], state.initial_cluster_tier["head.w"]
        )


# --------------------------------------------------------------------- tier 2
def test_tier_two_is_n_weighted_within_each_cluster():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(8))
    rng = np.random.default_rng(9)
    fams = ["a", "b", "a", "b", "a", "b"]
    n = rng.integers(1, 100, size=6).astype(float)
    rets = [_perturbed(arrays_for(state, f"f{k}", fams[k], params=NO_TRUST), rng) for k in range(6)]
    replies = [Reply.make(f"f{k}", fams[k], n[k], 1, rets[k]) for k in range(6)]
    new, report = aggregate_round(state, replies, None, NO_TRUST)
    for fam in "ab":
        idx = [k for k in range(6) if fams[k] == fam]
        ref = _fedavg([rets[k] for k in idx], n[idx], "cluster/head.w")
        assert_allclose(new.cluster_tiers[fam]["head.w"], ref, rtol=1e-12)
        w = [report.outcome(f"f{k}").cluster_weight for k in idx]
        assert_allclose(w, n[idx] / n[idx].sum(), rtol=1e-15)
    assert_allclose(new.global_tier["encoder/w"], _fedavg(rets, n, "global/encoder/w"), rtol=1e-12)
    assert report.cluster_sizes == {"a": 3, "b": 3}
    assert set(report.clusters_created) == {"a", "b"}
    assert set(report.clusters_updated) == {"a", "b"}
    json.dumps(report.to_dict())  # per-round metrics are JSON


# --------------------------------------------------------------------- bad replies
def _bad(reply, kind):
    arrays, metrics = dict(reply.arrays), dict(reply.metrics)
    key = "cluster/head.w"
    if kind == "nan":
        arrays[key] = np.full_like(arrays[key], np.nan)
    elif kind == "inf":
        arrays["global/encoder/w"] = np.full_like(arrays["global/encoder/w"], -np.inf)
    elif kind == "wrong-shape":
        arrays[key] = np.zeros((3, 2))
    elif kind == "missing-key":
        del arrays[key]
    elif kind == "extra-key":
        arrays["global/bonus"] = np.zeros(1)
    elif kind == "local-tier-key":
        arrays["local/head.b"] = np.zeros(3)
    elif kind == "num-examples-zero":
        metrics["num-examples"] = 0
    elif kind == "num-examples-text":
        metrics["num-examples"] = "many"
    elif kind == "no-facility-id":
        del metrics["facility-id"]
    return Reply(arrays, metrics, source="node 9")


BAD = {
    "nan": "non-finite",
    "inf": "non-finite",
    "wrong-shape": "wrong-shape",
    "missing-key": "missing-key",
    "extra-key": "unexpected-key",
    "local-tier-key": "local-tier-key",
    "num-examples-zero": "num-examples",
    "num-examples-text": "num-examples",
    "no-facility-id": "facility-id",
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_a_bad_reply_is_rejected_and_the_round_goes_on(kind):
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(10))
    fleet = FakeFleet(state, {"f0": "a", "f1": "a", "f2": "b", "bad": "a"})
    good, template = (
        fleet.replies(state, NO_TRUST, ["f0", "f1", "f2"]),
        fleet.replies(state, NO_TRUST, ["bad"])[0],
    )
    with_bad, report = aggregate_round(
        state, [*good[:2], _bad(template, kind), good[2]], None, NO_TRUST
    )
    only_good, _ = aggregate_round(state, good, None, NO_TRUST)
    assert_tree_equal(with_bad.to_dict(), only_good.to_dict())
    rejected = report.outcomes[2]
    assert not rejected.accepted
    assert rejected.code == BAD[kind]
    assert rejected.facility_id == ("node 9" if kind == "no-facility-id" else "bad")
    assert rejected.facility_id in rejected.reason
    assert report.accepted == ("f0", "f1", "f2")


def test_duplicate_facility_ids_are_all_rejected():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(11))
    fleet = FakeFleet(state, {"f0": "a", "f1": "a"})
    r0, r1 = fleet.replies(state, NO_TRUST)
    twin = Reply.make("f1", "a", 5.0, 1, dict(r0.arrays))
    new, report = aggregate_round(state, [r0, r1, twin], None, NO_TRUST)
    assert report.accepted == ("f0",)
    assert [o.code for o in report.outcomes] == ["", "duplicate", "duplicate"]
    assert "f1" not in new.registry


# --------------------------------------------------------------------- cold start
def test_cold_start_newcomer_gets_global_and_its_cluster_and_waits_for_warm_up():
    params = HierFedCEAParams(trust=False, t_warm_steps=10)
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(12))
    fleet = FakeFleet(state, {"f0": "a", "f1": "a", "f2": "a", "new": "a"}, steps_per_round=4)
    founders = ["f0", "f1", "f2"]
    # founders count from round 1 even with few local steps
    state, rep = aggregate_round(state, fleet.replies(state, params, founders), None, params)
    assert all(o.contributing and not o.newcomer for o in rep.outcomes)

    sent = arrays_for(state, "new", "a", params=params)
    assert_array_equal(sent["global/encoder/w"], state.global_tier["encoder/w"])
    assert_array_equal(sent["cluster/head.w"], state.cluster_tiers["a"]["head.w"])
    assert set(sent) == {"global/encoder/w", "cluster/head.w"}  # no local tier

    # round 2: newcomer reports 4 steps (< 10): registered, not counted
    with_new, rep = aggregate_round(state, fleet.replies(state, params), None, params)
    without, _ = aggregate_round(state, fleet.replies(state, params, founders), None, params)
    o = rep.outcome("new")
    assert o.accepted
    assert o.newcomer
    assert not o.contributing
    assert o.global_weight == 0.0
    assert_array_equal(with_new.global_tier["encoder/w"], without.global_tier["encoder/w"])
    assert_array_equal(with_new.cluster_tiers["a"]["head.w"], without.cluster_tiers["a"]["head.w"])
    assert with_new.registry["new"].first_round == 2

    # rounds 3, 4: 8 then 12 cumulative steps -> counted from round 4 on
    state = with_new
    counted = []
    for _ in range(2):
        state, rep = aggregate_round(state, fleet.replies(state, params), None, params)
        counted.append(rep.outcome("new").contributing)
    assert counted == [False, True]
    assert rep.outcome("new").global_weight > 0


def test_newcomer_of_an_unknown_family_gets_a_new_cluster_from_the_fleet_mean():
    params = HierFedCEAParams(trust=False, t_warm_steps=0)
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(13))
    fleet = FakeFleet(state, {"a0": "a", "a1": "a", "b0": "b", "n": "c"})
    state, _ = aggregate_round(
        state, fleet.replies(state, params, ["a0", "a1", "b0"]), None, params
    )
    sent = arrays_for(state, "n", "c", params=params)
    fleet_mean = (2 * state.cluster_tiers["a"]["head.w"] + state.cluster_tiers["b"]["head.w"]) / 3
    assert_allclose(sent["cluster/head.w"], fleet_mean, rtol=1e-14)
    init = arrays_for(state, "n", "c", params=HierFedCEAParams(new_cluster_init="initial"))
    assert_array_equal(init["cluster/head.w"], state.initial_cluster_tier["head.w"])

    new, rep = aggregate_round(state, fleet.replies(state, params, ["n"]), None, params)
    assert rep.clusters_created == ("c",)
    assert new.registry["n"].cluster == "c"
    # its only member's update is applied to the model it was sent: the result is what it sent back
    ret = fleet.replies(state, params, ["n"])[0].arrays["cluster/head.w"]
    assert_allclose(new.cluster_tiers["c"]["head.w"], ret, rtol=1e-13)
    assert_array_equal(new.cluster_tiers["a"]["head.w"], state.cluster_tiers["a"]["head.w"])


# --------------------------------------------------------------------- refinement
def _steered_replies(state, params, who):
    """Tier-2 updates: a* along e0, b* along e1, x mostly along e1 (it belongs with b)."""
    dirs = {"a": np.eye(6)[0], "b": np.eye(6)[1], "x": np.array([0.2, 1.0, 0, 0, 0, 0])}
    fam = {"a0": "a", "a1": "a", "a2": "a", "x": "a", "b0": "b", "b1": "b", "b2": "b"}
    out = []
    for f in who:
        sent = arrays_for(state, f, fam[f], params=params)
        d = dirs["x" if f == "x" else fam[f]]
        ret = dict(sent)
        ret["cluster/head.w"] = sent["cluster/head.w"] + 0.01 * d.reshape(2, 3)
        out.append(Reply.make(f, fam[f], 10.0, 5, ret))
    return out


def test_refinement_runs_on_cadence_and_moves_a_misclustered_facility():
    params = HierFedCEAParams(trust=False, t_warm=2, refine_every=2, tau=0.15, min_cluster_size=3)
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(14))
    who = ["a0", "a1", "a2", "x", "b0", "b1", "b2"]
    refined, moved = [], []
    for _ in range(6):
        state, rep = aggregate_round(state, _steered_replies(state, params, who), None, params)
        refined.append(rep.refined)
        moved.append([(m.facility, m.source, m.target) for m in rep.moves])
    assert refined == [False, False, False, True, False, True]
    assert moved[3] == [("x", "a", "b")]
    assert moved[5] == []
    assert state.registry["x"].cluster == "b"
    assert_array_equal(
        arrays_for(state, "x", "a", params=params)["cluster/head.w"],
        state.cluster_tiers["b"]["head.w"],
    )
    assert [h.round for h in state.history if h.moves] == [4]


def test_refinement_needs_the_target_to_be_big_enough():
    params = HierFedCEAParams(trust=False, t_warm=0, refine_every=1, min_cluster_size=4)
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(15))
    who = ["a0", "a1", "a2", "x", "b0", "b1", "b2"]
    state, rep = aggregate_round(state, _steered_replies(state, params, who), None, params)
    assert rep.refined
    assert rep.moves == ()
    assert rep.similarity is not None
    assert rep.similarity.get("x", "b") > rep.similarity.get("x", "a")


def test_an_emptied_cluster_keeps_its_model_for_newcomers():
    params = HierFedCEAParams(trust=False, t_warm=0, refine_every=1, min_cluster_size=3)
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(16))
    e = np.eye(6)
    plan = {  # facility: (family, tier-2 update direction)
        **{f"u{i}": ("u", e[0]) for i in range(3)},
        **{f"w{i}": ("w", e[2]) for i in range(3)},
        "s0": ("s", e[0]),  # s0 belongs with u, s1 with w: both leave s
        "s1": ("s", e[2]),
    }
    replies = []
    for f, (family, d) in plan.items():
        sent = arrays_for(state, f, family, params=params)
        ret = {**sent, "cluster/head.w": sent["cluster/head.w"] + 0.1 * d.reshape(2, 3)}
        replies.append(Reply.make(f, family, 10.0, 5, ret))
    new, rep = aggregate_round(state, replies, None, params)
    assert {m.facility: m.target for m in rep.moves} == {"s0": "u", "s1": "w"}
    assert "s" not in new.registry.cluster_sizes()
    assert "s" not in rep.cluster_sizes
    assert "s" in rep.clusters_updated  # aggregated before the refinement emptied it
    sent = arrays_for(new, "late", "s", params=params)
    assert_array_equal(sent["cluster/head.w"], new.cluster_tiers["s"]["head.w"])


# --------------------------------------------------------------------- purity and genericity
def test_aggregate_round_is_pure():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(17))
    fleet = FakeFleet(state, {"f0": "a", "f1": "b"})
    before = state.to_dict()
    replies = fleet.replies(state, NO_TRUST)
    a, ra = aggregate_round(state, replies, None, NO_TRUST)
    b, rb = aggregate_round(state, replies, None, NO_TRUST)
    assert_tree_equal(state.to_dict(), before)
    assert_tree_equal(a.to_dict(), b.to_dict())
    assert ra.to_dict() == rb.to_dict()
    with pytest.raises(ValueError, match="read-only"):
        a.global_tier["encoder/w"][0, 0] = 1.0


def test_paper_arrays_for_sends_35_of_36_parameters():
    sent = arrays_for(_paper_state(), "f", "cannabis", params=HierFedCEAParams())
    assert sorted(sent) == sorted(
        [
            "global/phys.weight",
            "global/phys.bias",
            "cluster/err.weight",
            "cluster/out_pi.weight",
            "cluster/out_pi.bias",
            "cluster/out_d.weight",
        ]
    )
    sizes = {
        t: sum(v.size for k, v in sent.items() if k.startswith(t)) for t in ("global", "cluster")
    }
    assert sizes == {"global": 18, "cluster": 17}


def test_a_round_without_replies_keeps_everything():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(18), founders={"f": "a"})
    new, rep = aggregate_round(state, [], np.ones(8), HierFedCEAParams())
    assert new.round == 1
    assert rep.global_update == "no-contributors"
    assert rep.global_kept
    assert_array_equal(new.global_tier["encoder/w"], state.global_tier["encoder/w"])
    assert_array_equal(new.cluster_tiers["a"]["head.w"], state.cluster_tiers["a"]["head.w"])


def test_trust_normalize_caps_a_boosting_attacker():
    state = StrategyState.initial(GENERIC_MAP, generic_arrays(19))
    g_ref = np.random.default_rng(1).normal(size=8)
    replies = []
    for k in range(4):
        sent = arrays_for(state, params=HierFedCEAParams())
        d = 0.01 * g_ref.reshape(4, 2)
        if k == 3:  # well aligned but boosted 1000 x
            d = AttackConfig("scale", factor=1000.0).apply(d, np.random.default_rng(0))
        replies.append(
            Reply.make(
                f"f{k}", "x", 10.0, 1, {**sent, "global/encoder/w": sent["global/encoder/w"] + d}
            )
        )
    moved = {}
    for normalize in (False, True):  # the norm bounds (core.bounds) off: normalisation alone
        p = HierFedCEAParams(trust_normalize=normalize, bounds=InfluenceBounds(mode="off"))
        new, _ = aggregate_round(state, replies, g_ref, p)
        moved[normalize] = np.linalg.norm(
            new.global_tier["encoder/w"] - state.global_tier["encoder/w"]
        )
    assert moved[False] > 100 * np.linalg.norm(g_ref) * 0.01
    assert moved[True] == pytest.approx(np.linalg.norm(g_ref), rel=1e-9)
