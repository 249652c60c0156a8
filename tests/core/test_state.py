import numpy as np
import pytest

import hierfedcea.core.state as state_module
from hierfedcea.core import HierFedCEAParams, StrategyState, aggregate_round
from hierfedcea.errors import ConfigError

from ._fakes import GENERIC_MAP, FakeFleet, assert_tree_equal, fleet_g_ref, generic_arrays

PARAMS = HierFedCEAParams(t_warm=2, refine_every=3, t_warm_steps=10, tau=0.05, min_cluster_size=1)
FACILITIES = {"f0": "a", "f1": "a", "f2": "b", "f3": "b", "f4": "c", "late": "d"}


def _run(state, fleet, rounds):
    reports = []
    for _ in range(rounds):
        present = [f for f in FACILITIES if f != "late" or state.round >= 3]
        g_ref = fleet_g_ref(fleet, state)
        state, rep = aggregate_round(state, fleet.replies(state, PARAMS, present), g_ref, PARAMS)
        reports.append(rep.to_dict())
    return state, reports


def _mixed_arrays():
    a = generic_arrays(20)
    a["encoder/w"] = a["encoder/w"].astype(np.float32)  # keep mixed dtypes through save/load
    return a


def _fresh():
    state = StrategyState.initial(GENERIC_MAP, _mixed_arrays())
    return state, FakeFleet(state, FACILITIES, seed=3, noise=0.3)


def test_initial_state_with_founders():
    s = StrategyState.initial(GENERIC_MAP, generic_arrays(), founders={"f0": "a", "f1": "b"})
    assert s.round == 0
    assert s.registry.assignment() == {"f0": "a", "f1": "b"}
    assert set(s.cluster_tiers) == {"a", "b"}
    assert set(s.global_tier) == {"encoder/w"}
    assert set(s.initial_cluster_tier) == {"head.w"}


def test_to_dict_from_dict_round_trip():
    state, fleet = _fresh()
    state, _ = _run(state, fleet, 7)
    assert any(h.moves for h in state.history)  # the history being saved is not trivial
    back = StrategyState.from_dict(state.to_dict())
    assert_tree_equal(back.to_dict(), state.to_dict())
    assert back.registry == state.registry
    assert back.history == state.history


def test_save_load_is_lossless(tmp_path):
    state, fleet = _fresh()
    state, _ = _run(state, fleet, 7)
    path = state.save(tmp_path / "state.npz")
    back = StrategyState.load(path)
    assert_tree_equal(back.to_dict(), state.to_dict())
    assert back.global_tier["encoder/w"].dtype == np.float32
    assert back.cluster_tiers["a"]["head.w"].dtype == np.float64
    assert [p.name for p in tmp_path.iterdir()] == ["state.npz"]


def test_resume_is_bit_identical_to_not_stopping(tmp_path):
    state, fleet = _fresh()
    straight, straight_reports = _run(state, fleet, 12)

    first, first_reports = _run(state, fleet, 5)
    first.save(tmp_path / "ckpt.npz")
    resumed, resumed_reports = _run(StrategyState.load(tmp_path / "ckpt.npz"), fleet, 7)

    assert_tree_equal(resumed.to_dict(), straight.to_dict())
    assert first_reports + resumed_reports == straight_reports
    assert straight.registry["late"].newcomer


def test_a_crash_while_saving_leaves_the_previous_file_intact(tmp_path, monkeypatch):
    state, fleet = _fresh()
    path = state.save(tmp_path / "state.npz")
    later, _ = _run(state, fleet, 2)

    def crash(f, **kw):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(state_module.np, "savez", crash)
    with pytest.raises(OSError, match="disk full"):
        later.save(path)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["state.npz"]  # no temp file left
    assert_tree_equal(StrategyState.load(path).to_dict(), state.to_dict())


def test_not_a_state_is_refused():
    state, _ = _fresh()
    data = state.to_dict()
    data["version"] = 99
    with pytest.raises(ConfigError, match="99"):
        StrategyState.from_dict(data)


def test_inconsistent_states_are_refused():
    s = StrategyState.initial(GENERIC_MAP, generic_arrays(), founders={"f0": "a"})
    with pytest.raises(ConfigError, match="'a'"):
        StrategyState(s.layout, 1, s.global_tier, s.initial_cluster_tier, {}, s.registry)
    bad = {"encoder/w": np.full((4, 2), np.nan)}
    with pytest.raises(ConfigError, match="finite"):
        StrategyState(s.layout, 1, bad, s.initial_cluster_tier, s.cluster_tiers, s.registry)
    with pytest.raises(ConfigError, match=r"\(2, 4\)"):
        StrategyState(s.layout, 1, {"encoder/w": np.zeros((2, 4))}, s.initial_cluster_tier, {})
    with pytest.raises(ConfigError, match="-1"):
        StrategyState(s.layout, -1, s.global_tier, s.initial_cluster_tier, {})


def test_state_does_not_alias_the_callers_arrays():
    arrays = generic_arrays()
    s = StrategyState.initial(GENERIC_MAP, arrays)
    arrays["encoder/w"][0, 0] = 123.0
    assert s.global_tier["encoder/w"][0, 0] != 123.0
    d = s.to_dict()
    d["global_tier"]["encoder/w"][0, 0] = 456.0
    assert s.global_tier["encoder/w"][0, 0] != 456.0
