"""The facility side of the preparation phase builds every job's data into the disk cache."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierfedcea.clients import algorithms, datacache, facility
from hierfedcea.clients.app import prepare_facility
from hierfedcea.config import RunConfig, to_run_config, with_overrides


def test_prepare_builds_the_data_of_every_job(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(tmp_path))
    cfg = with_overrides(RunConfig(), {"num-facilities": 3, "fleet.data-days": 0.5})
    run_config = to_run_config(cfg)
    facility._data.cache_clear()
    prepare_facility(run_config, 2, 1)
    assert len(list(datacache.data_cache_dir().glob("*.npz"))) == 1
    assert facility._data.cache_info().currsize == 1
    # the privacy plan is memoised for the facility's setting (its first train call reuses it)
    assert algorithms._calibrated.cache_info().currsize >= 1
    facility._data.cache_clear()
    facility.facility_data(cfg, 2)  # served from disk: no new file, same key
    assert len(list(datacache.data_cache_dir().glob("*.npz"))) == 1


def test_prepare_loads_the_label_solver_for_tuned_labels(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """Credible jobs label an on-policy day every round: the compiled root finder is loaded
    in the preparation phase, not in round 1 (paper jobs' SIMC labels never need it)."""
    from hierfedcea.sim import labels

    monkeypatch.setenv("HIERFEDCEA_DATA_CACHE", str(tmp_path))
    base = {"num-facilities": 3, "fleet.data-days": 0.5}
    labels._solver.cache_clear()
    prepare_facility(to_run_config(with_overrides(RunConfig(), base)), 1, 1)
    assert labels._solver.cache_info().currsize == 0
    credible = with_overrides(RunConfig(), {**base, "protocol": "credible"})
    assert credible.testbed.labels != "simc"
    prepare_facility(to_run_config(credible), 1, 1)  # builds the data: labels them
    facility._data.cache_clear()
    labels._solver.cache_clear()
    prepare_facility(to_run_config(credible), 1, 1)  # the data come from the disk cache
    assert labels._solver.cache_info().currsize == 1
    assert labels._solver().signatures  # compiled or loaded, ready for round 1
