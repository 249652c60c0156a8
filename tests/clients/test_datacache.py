"""The opt-in disk cache of facility datasets gives exactly the freshly built dataset."""

from __future__ import annotations

import torch

from hierfedcea.clients import facility
from hierfedcea.config import RunConfig, with_overrides


def test_a_cached_dataset_equals_the_built_one_and_is_built_once(tmp_path, monkeypatch):
    plain = with_overrides(RunConfig(), {"num-facilities": 3, "fleet.data-days": 0.5})
    cached = with_overrides(plain, {"fleet.dataset-cache": str(tmp_path)})
    built = []
    real = facility.make_dataset
    monkeypatch.setattr(facility, "make_dataset", lambda *a, **k: built.append(1) or real(*a, **k))
    fresh = facility.facility_data(plain, 2)
    first = facility.facility_data(cached, 2)  # builds and writes
    facility._data.cache_clear()  # another process: nothing in memory
    again = facility.facility_data(cached, 2)  # loads
    assert len(built) == 2  # the plain one and the first cached one; the last was loaded
    assert len(list(tmp_path.glob("*.npz"))) == 1
    for a, b, c in zip(
        (fresh.X_train, fresh.Y_train, fresh.X_val, fresh.Y_val),
        (first.X_train, first.Y_train, first.X_val, first.Y_val),
        (again.X_train, again.Y_train, again.X_val, again.Y_val),
        strict=True,
    ):
        assert torch.equal(a, b)
        assert torch.equal(a, c)
    other = facility.facility_data(cached, 1)  # another key, another file
    assert not torch.equal(other.X_train[:10], fresh.X_train[:10])
    assert len(list(tmp_path.glob("*.npz"))) == 2
