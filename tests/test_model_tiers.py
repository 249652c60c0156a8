"""The 7-3-3 PID MLP and its tier map: counts, the paper's W1/b1/W2/b2 view, refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hierfedcea.errors import TierMapError
from hierfedcea.model import (
    PAPER_TIER_MAP,
    PIDMLP,
    load_arrays,
    load_paper_view,
    paper_view,
    state_arrays,
)
from hierfedcea.tiers import Tier, TierLayout, TierMap, parse_record_key, record_key


def test_36_parameters_split_18_17_1():
    model = PIDMLP(torch.Generator().manual_seed(0))
    assert sum(p.numel() for p in model.parameters()) == 36
    layout = TierLayout.from_arrays(PAPER_TIER_MAP, state_arrays(model))
    assert [layout.size(t) for t in Tier] == [18, 17, 1]
    assert PAPER_TIER_MAP.names(Tier.LOCAL) == ("out_d.bias",)


def test_forward_is_eq_1_of_the_paper():
    model = PIDMLP(torch.Generator().manual_seed(3))
    with torch.no_grad():
        model.out_d.bias.fill_(0.37)
    view = paper_view(model)
    x = np.random.default_rng(0).normal(size=(5, 7))
    h = 1.0 / (1.0 + np.exp(-(x @ view["W1"].T + view["b1"])))
    expected = h @ view["W2"].T + view["b2"]
    got = model(torch.tensor(x, dtype=torch.float32)).detach().numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)


def test_paper_view_round_trips_and_places_the_tier_boundaries():
    rng = np.random.default_rng(1)
    W1, b1, W2, b2 = (
        rng.normal(size=(3, 7)),
        rng.normal(size=3),
        rng.normal(size=(3, 3)),
        rng.normal(size=3),
    )
    model = PIDMLP()
    load_paper_view(model, W1, b1, W2, b2)
    a = state_arrays(model)
    np.testing.assert_allclose(a["phys.weight"], W1[:, :5], rtol=1e-6)  # W1[:, 0:5]: global
    np.testing.assert_allclose(a["err.weight"], W1[:, 5:], rtol=1e-6)  # W1[:, 5:7]: cluster
    np.testing.assert_allclose(a["out_d.bias"], b2[2:], rtol=1e-6)  # b2[2]: local
    back = paper_view(model)
    for key, value in {"W1": W1, "b1": b1, "W2": W2, "b2": b2}.items():
        np.testing.assert_allclose(back[key], value, rtol=1e-6)
    np.testing.assert_allclose(paper_view(a)["W2"], W2, rtol=1e-6)  # also from plain arrays
    with pytest.raises(TierMapError, match="W1"):
        load_paper_view(model, W1[:, :6], b1, W2, b2)


def test_initialisation_is_seeded_and_leaves_the_global_rng_alone():
    torch.manual_seed(123)
    before = torch.rand(3)
    torch.manual_seed(123)
    a = state_arrays(PIDMLP(torch.Generator().manual_seed(9)))
    after = torch.rand(3)
    torch.testing.assert_close(before, after)
    b = state_arrays(PIDMLP(torch.Generator().manual_seed(9)))
    c = state_arrays(PIDMLP(torch.Generator().manual_seed(10)))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert any(not np.array_equal(a[k], c[k]) for k in a if k != "out_d.bias")
    assert float(a["out_d.bias"][0]) == 0.0  # cold start: local tier 0


def test_tier_map_refuses_gaps_duplicates_and_unknown_names():
    names = [n for n, _ in PIDMLP().named_parameters()]
    PAPER_TIER_MAP.check_covers(names)
    with pytest.raises(TierMapError, match="without a tier"):
        TierMap.from_groups({"global": names[:-1]}).check_covers(names)
    with pytest.raises(TierMapError, match="does not have"):
        TierMap.from_groups({"global": [*names, "extra.weight"]}).check_covers(names)
    with pytest.raises(TierMapError, match="named twice"):
        TierMap.from_groups({"global": names, "local": [names[0]]})
    with pytest.raises(TierMapError, match="unknown tier 'regional'"):
        TierMap.from_pairs([("a", "regional")])
    with pytest.raises(TierMapError, match="at least one"):
        TierMap(())


def test_layout_flattens_and_restores_and_checks_shapes():
    model = PIDMLP(torch.Generator().manual_seed(2))
    arrays = state_arrays(model)
    layout = TierLayout.from_arrays(PAPER_TIER_MAP, arrays)
    for tier in Tier:
        vec = layout.flatten(tier, arrays)
        back = layout.unflatten(tier, vec)
        for name, value in back.items():
            np.testing.assert_array_equal(value, arrays[name])
    with pytest.raises(TierMapError, match="shape"):
        layout.flatten(Tier.GLOBAL, {**arrays, "phys.bias": np.zeros(4)})
    with pytest.raises(TierMapError, match="vector has shape"):
        layout.unflatten(Tier.CLUSTER, np.zeros(16))


def test_record_keys_round_trip():
    assert record_key(Tier.CLUSTER, "err.weight") == "cluster/err.weight"
    assert parse_record_key("global/a/b") == (Tier.GLOBAL, "a/b")
    with pytest.raises(TierMapError):
        parse_record_key("phys.weight")


def test_load_arrays_refuses_unknown_names_and_wrong_shapes():
    model = PIDMLP()
    with pytest.raises(TierMapError, match="not a parameter"):
        load_arrays(model, {"nope": np.zeros(1)})
    with pytest.raises(TierMapError, match="shape"):
        load_arrays(model, {"phys.bias": np.zeros(5)})
