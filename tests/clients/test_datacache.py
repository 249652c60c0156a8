"""The on-disk dataset cache: built once per key and simulator version, shared, optional."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hierfedcea.clients import datacache


def test_built_once_then_loaded(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(tmp_path))
    calls = []

    def build() -> dict[str, np.ndarray]:
        calls.append(1)
        return {"X": np.arange(6.0).reshape(2, 3), "Y": np.ones(2, dtype=np.float32)}

    first = datacache.cached_arrays({"index": 3, "days": 1.5}, build)
    again = datacache.cached_arrays({"days": 1.5, "index": 3}, build)  # key order is irrelevant
    other = datacache.cached_arrays({"index": 4, "days": 1.5}, build)
    assert len(calls) == 2
    for k in first:
        np.testing.assert_array_equal(again[k], first[k])
        assert again[k].dtype == first[k].dtype
    np.testing.assert_array_equal(other["X"], first["X"])
    files = list(datacache.data_cache_dir().glob("*.npz"))
    assert len(files) == 2
    assert datacache.data_cache_dir().parent == tmp_path
    assert not list(datacache.data_cache_dir().glob("*.tmp"))


def test_unusable_cache_builds_every_time(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(blocker))
    calls = []

    def build() -> dict[str, np.ndarray]:
        calls.append(1)
        return {"X": np.zeros(3)}

    for _ in range(2):
        np.testing.assert_array_equal(datacache.cached_arrays({"k": 1}, build)["X"], np.zeros(3))
    assert len(calls) == 2


def test_facility_data_is_the_same_from_the_cache(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from hierfedcea.clients import facility
    from hierfedcea.config import RunConfig, with_overrides

    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(tmp_path))
    cfg = with_overrides(RunConfig(), {"num-facilities": 3, "fleet.data-days": 0.5})
    facility._data.cache_clear()
    built = facility.facility_data(cfg, 1)
    facility._data.cache_clear()  # a fresh worker: only the disk cache remains
    loaded = facility.facility_data(cfg, 1)
    assert len(list(datacache.data_cache_dir().glob("*.npz"))) == 1
    for name in ("X_train", "Y_train", "X_val", "Y_val"):
        assert getattr(loaded, name).dtype == getattr(built, name).dtype
        assert bool((getattr(loaded, name) == getattr(built, name)).all())


def test_version_bump_leaves_stale_data_behind(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Data cached under another CACHE_VERSION are not loaded: they are built again."""
    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(tmp_path))
    calls = []

    def build() -> dict[str, np.ndarray]:
        calls.append(1)
        return {"X": np.full(2, float(len(calls)))}

    datacache._sim_digest.cache_clear()
    monkeypatch.setattr(datacache, "CACHE_VERSION", datacache.CACHE_VERSION - 1)
    old_dir = datacache.data_cache_dir()
    assert datacache.cached_arrays({"k": 1}, build)["X"][0] == 1.0
    datacache._sim_digest.cache_clear()
    monkeypatch.undo()
    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(tmp_path))
    try:
        assert datacache.data_cache_dir() != old_dir
        assert datacache.cached_arrays({"k": 1}, build)["X"][0] == 2.0  # rebuilt
    finally:
        datacache._sim_digest.cache_clear()
    assert len(calls) == 2
