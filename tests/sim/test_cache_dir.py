"""The compiled kernel's cache is per machine, not next to the sources (FLWR_HOME copies)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierfedcea.sim import _jit


def test_cache_dir_follows_numba_cache_dir_and_the_kernel_digest(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    assert _jit.cache_dir() == tmp_path / f"kernel-{_jit.sources_digest()[:16]}"
    monkeypatch.delenv("NUMBA_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _jit.cache_dir().parent == tmp_path / "xdg" / "hierfedcea" / "numba"


def test_cache_dir_does_not_depend_on_where_the_sources_are() -> None:
    sources = Path(_jit.__file__).resolve().parent
    assert sources not in _jit.cache_dir().resolve().parents


def test_the_kernel_dispatcher_uses_it() -> None:
    from hierfedcea.sim.tiles import get_tile_kernel

    cache = get_tile_kernel()._cache
    assert Path(cache.cache_path) == _jit.cache_dir()
