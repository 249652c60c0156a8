"""A facility's durable state by round: rollback to the server's checkpoint, ledger kept."""

from __future__ import annotations

import numpy as np

from hierfedcea.clients.durable import DurableState, durable_state
from hierfedcea.clients.state import FacilityState
from hierfedcea.clients.store import FacilityStore
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.ledger import PrivacyLedger

NOISE = TierNoise.from_dict({"global": {"clip_norm": 1.0, "noise_multiplier": 1.0}})


def _state(r: int, ledger: PrivacyLedger | None) -> FacilityState:
    return FacilityState(
        local={"b": np.array([r + 0.1], dtype=np.float32)},
        extra={"c": np.full((2, 3), r / 3, dtype=np.float64)},
        local_steps=5 * r,
        rounds=r,
        ledger=ledger,
    )


def _ledger(releases: int) -> PrivacyLedger:
    ledger = PrivacyLedger("sample", NOISE)
    for r in range(releases):
        ledger = ledger.record(0.1, 5, server_round=r + 1)
    return ledger


def test_state_is_restored_as_of_a_round_and_the_ledger_is_the_newest(tmp_path):
    ds = DurableState(FacilityStore(tmp_path, "F00", "job"))
    assert ds.load(10) is None
    for r in range(1, 5):
        ds.save(_state(r, _ledger(r)), r, keep_from=2)  # the server checkpointed round 2
    assert ds.versions() == [2, 4]
    now = ds.load(4)
    assert now is not None
    assert now.rounds == 4
    np.testing.assert_array_equal(now.local["b"], np.float32([4.1]))
    assert now.extra["c"].dtype == np.float64
    back = ds.load(3)  # a resume from the checkpoint of round 2 asks for the state before 3
    assert back is not None
    assert (back.rounds, back.local_steps) == (2, 10)
    np.testing.assert_array_equal(back.local["b"], np.float32([2.1]))  # bit for bit
    assert back.ledger is not None
    assert back.ledger.rounds == 4  # the releases of rounds 3 and 4 stay counted
    assert ds.load(1) is not None
    assert ds.load(1).rounds == 0  # nothing that early: a fresh state, the ledger kept


def test_rounds_run_again_replace_the_lost_ones(tmp_path):
    ds = DurableState(FacilityStore(tmp_path, "F00", "job"))
    for r in (1, 2, 3, 4):
        ds.save(_state(r, _ledger(r)), r, keep_from=2)
    resumed = ds.load(2)
    assert resumed is not None
    resumed.ledger = resumed.ledger.record(0.1, 5, server_round=3)  # round 3 again
    ds.save(_state(3, resumed.ledger), 3, keep_from=2)
    assert ds.versions() == [2, 3]  # round 4 was of the lost timeline
    assert ds.load(3).ledger.rounds == 5


def test_a_store_of_another_run_is_cleared(tmp_path):
    ds = DurableState(FacilityStore(tmp_path, "F00", "job"))
    ds.save(_state(3, None), 3, run_key="run-a")
    assert ds.load(5, "run-a") is not None
    assert ds.load(5, "run-b") is None
    assert ds.versions() == []


def test_there_is_a_durable_store_only_where_the_run_has_a_place_for_it(tmp_path):
    assert durable_state({}, "", 1, "F00", "j") is None
    on_node = durable_state({"store-dir": str(tmp_path / "node")}, "", 1, "F00", "j")
    assert on_node is not None
    assert on_node.store.directory == tmp_path / "node" / "F00" / "j"
    in_run = durable_state({}, str(tmp_path / "out"), 1, "F00", "j")
    assert in_run is not None
    assert in_run.store.directory == tmp_path / "out" / "facility-store" / "F00" / "j"
