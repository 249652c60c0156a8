import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from hierfedcea.core import FacilityRecord, Registry, new_cluster_tier
from hierfedcea.errors import ConfigError


def test_observe_registers_founders_and_newcomers():
    reg = Registry().observe("f1", "cannabis", 1, 5, 100.0).observe("f2", "fruiting", 3, 5, 50.0)
    assert reg["f1"] == FacilityRecord("f1", "cannabis", "cannabis", 1, 1, 5, 100.0)
    assert not reg["f1"].newcomer
    assert reg["f2"].newcomer
    assert reg["f2"].cluster == "fruiting"
    assert reg.cluster_sizes() == {"cannabis": 1, "fruiting": 1}
    assert Registry.of_founders({"f0": "x"})["f0"].first_round == 0
    assert not Registry.of_founders({"f0": "x"})["f0"].newcomer


@pytest.mark.parametrize(
    ("first", "steps", "counts"),
    [
        (1, 0, True),  # founder: always counts
        (2, 9, False),  # newcomer before its warm-up
        (2, 10, True),  # newcomer at t_warm_steps
        (7, 11, True),
    ],
)
def test_contribution_rule(first, steps, counts):
    rec = FacilityRecord("f", "c", "c", first, first, steps, 1.0)
    assert rec.contributes(t_warm_steps=10) is counts


def test_later_replies_update_but_keep_cluster_and_first_round():
    reg = Registry().observe("f", "cannabis", 1, 5, 10.0).reassign({"f": "leafy"})
    reg2 = reg.observe("f", "fruiting", 4, 20, 30.0)
    assert reg2["f"] == FacilityRecord("f", "fruiting", "leafy", 1, 4, 20, 30.0)
    assert reg["f"].last_round == 1  # immutable: the old registry is unchanged


def test_reassign_and_lookup_errors():
    reg = Registry().observe("f", "a", 1, 0, 1.0)
    with pytest.raises(ConfigError, match="'ghost'"):
        reg.reassign({"ghost": "a"})
    with pytest.raises(ConfigError, match="'ghost'"):
        reg["ghost"]


def test_to_list_round_trip():
    reg = Registry().observe("f", "a", 1, 3, 12.5).observe("g", "b", 2, 0, 7.0)
    back = Registry.from_list(reg.to_list())
    assert back == reg
    assert list(back) == ["f", "g"]


def test_fleet_mean_init_is_member_weighted_mean_of_cluster_models():
    rng = np.random.default_rng(0)
    tiers = {c: {"w": rng.normal(size=(2, 3)).astype(np.float32)} for c in "abc"}
    sizes = {"a": 3, "b": 1}  # c has no members (emptied): weight 0
    init = {"w": np.zeros((2, 3), dtype=np.float32)}
    out = new_cluster_tier(tiers, sizes, init, "fleet-mean")
    ref = np.average(np.stack([tiers["a"]["w"], tiers["b"]["w"]]), axis=0, weights=[3, 1])
    assert out["w"].dtype == np.float32
    assert out["w"].shape == (2, 3)
    assert_allclose(out["w"], ref, rtol=1e-6)


def test_initial_init_and_fallback_copy_the_initial_model():
    init = {"w": np.arange(3.0)}
    for method, tiers, sizes in [
        ("initial", {"a": {"w": np.ones(3)}}, {"a": 2}),
        ("fleet-mean", {}, {}),
        ("fleet-mean", {"a": {"w": np.ones(3)}}, {}),
    ]:
        out = new_cluster_tier(tiers, sizes, init, method)
        assert_array_equal(out["w"], init["w"])
        assert out["w"] is not init["w"]
    with pytest.raises(ConfigError, match="'median'"):
        new_cluster_tier({}, {}, init, "median")
