"""Facility datasets and the physics reference set."""

from __future__ import annotations

import numpy as np
import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim.crops import CROPS
from hierfedcea.sim.dataset import make_dataset, reference_dataset, samples_per_day
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.oracle import oracle_policy


@pytest.fixture(scope="module")
def facility():  # type: ignore[no-untyped-def]
    return make_fleet(30, "full", seed=0)[3]


def test_ten_days_give_about_ten_thousand_float32_samples(facility) -> None:  # type: ignore[no-untyped-def]
    d = make_dataset(facility, days=10, seed=0)
    assert d.X.dtype == np.float32
    assert d.Y.dtype == np.float32
    assert d.X.shape == (len(d), 7)
    assert d.Y.shape == (len(d), 3)
    assert 9500 <= len(d) <= 10500
    assert len(d) == 10 * (864000 // 860)  # every zone every 86th 10-s poll
    assert samples_per_day() == pytest.approx(1004.65, abs=0.01)
    assert np.all(np.diff(d.t) >= 0.0)
    assert set(np.unique(d.zone)) == set(range(10))
    assert np.all(np.isfinite(d.X))
    assert np.all(d.Y > 0)
    assert d.facility_id == facility.facility_id


def test_labels_are_the_oracle_at_the_true_operating_point(facility) -> None:  # type: ignore[no-untyped-def]
    d = make_dataset(facility, days=1, seed=1)
    at_measured = oracle_policy(facility)(d.X)
    rel = np.abs(at_measured - d.Y) / d.Y
    # sensor noise (0.1 K, 0.8 % RH, ...) moves the oracle a little, never a lot
    assert 0.0 < np.median(rel) < 0.05
    # measured features carry noise: the VPD error of a sample is not the controller's target
    assert np.std(d.X[:, 5]) > 0.005


def test_time_ordered_split(facility) -> None:  # type: ignore[no-untyped-def]
    d = make_dataset(facility, days=2, seed=0)
    train, val = d.split(0.2)
    assert len(train) + len(val) == len(d)
    assert train.t.max() < val.t.min()
    assert len(val) / len(d) == pytest.approx(0.2, abs=0.02)
    with pytest.raises(ConfigError, match="val_fraction"):
        d.split(1.0)


def test_small_windows_grow_day_by_day(facility) -> None:  # type: ignore[no-untyped-def]
    half = make_dataset(facility, days=0.5, seed=4, start_day=30)
    one = make_dataset(facility, days=1.0, seed=4, start_day=30)
    two = make_dataset(facility, days=2.0, seed=4, start_day=30)
    assert len(half) == 500
    for small in (half, one):
        np.testing.assert_array_equal(small.X, two.X[: len(small)])
        np.testing.assert_array_equal(small.Y, two.Y[: len(small)])
    assert one.t[0] >= 30 * 86400.0


def test_dataset_seeds(facility) -> None:  # type: ignore[no-untyped-def]
    a = make_dataset(facility, days=0.5, seed=2)
    b = make_dataset(facility, days=0.5, seed=2)
    c = make_dataset(facility, days=0.5, seed=3)
    np.testing.assert_array_equal(a.X, b.X)
    assert not np.array_equal(a.X, c.X)


@pytest.mark.parametrize("days", [-1.0, 0.0, 0.005])
def test_bad_dataset_windows_are_rejected(facility, days: float) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ConfigError, match="days"):
        make_dataset(facility, days=days)


def test_reference_dataset_spans_the_fleet_and_is_physics_labelled() -> None:
    x, y = reference_dataset(512, seed=0)
    assert x.shape == (512, 7)
    assert y.shape == (512, 3)
    assert x.dtype == y.dtype == np.float32
    x2, y2 = reference_dataset(512, seed=0)
    np.testing.assert_array_equal(x, x2)
    np.testing.assert_array_equal(y, y2)
    assert not np.array_equal(x, reference_dataset(512, seed=1)[0])
    # temperatures around all six crops' set points, dark and lit canopies
    t_sp = [c.t_night_c for c in CROPS.values()] + [c.t_day_c for c in CROPS.values()]
    assert x[:, 0].min() < min(t_sp)
    assert x[:, 0].max() > max(t_sp)
    assert (x[:, 4] == 0).any()
    assert x[:, 4].max() > 800
    # leaves mostly cooler than air under lamps (transpiration), never absurdly far off
    lit = x[:, 4] > 0
    assert np.mean(x[lit, 2] - x[lit, 0]) < -0.2
    assert np.all(np.abs(x[lit, 2] - x[lit, 0]) < 3.0)
    assert np.all(np.isfinite(y))
    assert np.all(y > 0)
    with pytest.raises(ConfigError, match="num_samples"):
        reference_dataset(0)
