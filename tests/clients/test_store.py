import json
from pathlib import Path

import numpy as np
import pytest

from hierfedcea.clients.store import STORE_DIR_KEY, FacilityStore, store_base
from hierfedcea.errors import ConfigError


def test_arrays_round_trip_exactly(tmp_path: Path) -> None:
    store = FacilityStore(tmp_path, "F03", "job0")
    arrays = {"a": np.arange(6, dtype=np.float32).reshape(2, 3), "b": np.array([1.5e-8])}
    store.save_arrays("window", arrays)
    back = store.load_arrays("window")
    assert back is not None
    assert set(back) == {"a", "b"}
    for k, v in arrays.items():
        assert back[k].dtype == v.dtype
        np.testing.assert_array_equal(back[k], v)
    assert store.load_arrays("missing") is None
    assert not list(store.directory.glob("*.tmp"))


def test_arrays_file_is_a_sequence_of_npy_records(tmp_path: Path) -> None:
    """numpy itself reads the file back, record by record: names first, then each array."""
    store = FacilityStore(tmp_path, "F03", "job0")
    arrays = {
        "X": np.random.default_rng(0).normal(size=(5, 7)),
        "day": np.arange(5, dtype=np.int64),
        "empty": np.zeros((0, 3)),
    }
    store.save_arrays("onpolicy", arrays)
    with store.path("onpolicy", ".npys").open("rb") as fh:
        names = np.load(fh, allow_pickle=False)
        assert names.tolist() == ["X", "day", "empty"]
        for name in names:
            np.testing.assert_array_equal(np.load(fh, allow_pickle=False), arrays[str(name)])
        assert fh.read() == b""
    back = store.load_arrays("onpolicy")
    assert back is not None
    assert list(back) == ["X", "day", "empty"]
    assert back["empty"].shape == (0, 3)
    assert back["day"].dtype == np.int64


def test_json_and_jsonl(tmp_path: Path) -> None:
    store = FacilityStore(tmp_path, "F03", "job0")
    store.write_json("state", {"rounds": 3, "x": [1.0, 2.0]})
    assert store.read_json("state") == {"rounds": 3, "x": [1.0, 2.0]}
    store.append_jsonl("observations", {"round": 1, "rmse": np.float64(0.1)})
    store.append_jsonl("observations", {"round": 2, "rmse": 0.05})
    with store.path("observations", ".jsonl").open("a") as fh:
        fh.write('{"round": 3, "rm')  # a line torn by a crash
    assert [r["round"] for r in store.read_jsonl("observations")] == [1, 2]
    assert json.loads(store.path("observations", ".jsonl").read_text().splitlines()[0]) == {
        "round": 1,
        "rmse": 0.1,
    }
    store.clear()
    assert store.read_json("state") is None
    assert list(store.read_jsonl("observations")) == []


def test_jobs_and_facilities_do_not_share(tmp_path: Path) -> None:
    a, b = FacilityStore(tmp_path, "F01", "job0"), FacilityStore(tmp_path, "F01", "job1")
    a.write_json("state", {"v": 1})
    assert b.read_json("state") is None
    assert FacilityStore(tmp_path, "F02", "job0").read_json("state") is None


@pytest.mark.parametrize("bad", ["", "../x", "a/b", ".hidden", "sp ace"])
def test_bad_names_are_refused(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ConfigError, match="Found"):
        FacilityStore(tmp_path, bad, "job0")
    with pytest.raises(ConfigError, match="Found"):
        FacilityStore(tmp_path, "F01", bad)
    with pytest.raises(ConfigError, match="Found"):
        FacilityStore(tmp_path, "F01", "job0").path(bad, ".json")


def test_store_base_precedence(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    node = tmp_path / "node"
    assert store_base({STORE_DIR_KEY: str(node)}, tmp_path / "out", 7) == node.resolve()
    assert store_base({}, tmp_path / "out", 7) == (tmp_path / "out").resolve() / "facility-store"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert store_base({}, "", 7) == tmp_path / "cache" / "hierfedcea" / "facility-store" / "run-7"
