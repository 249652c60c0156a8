"""Crops, equipment, fleet construction and heterogeneity levels."""

from __future__ import annotations

import collections
import dataclasses

import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim import crops, equipment, fleet
from hierfedcea.sim.weather import CLIMATE_ZONES

# DESIGN.md section 7: air VPD target ranges of the crop guides (kPa).
VPD_RANGES = {
    "cannabis_veg": (0.8, 1.1),
    "cannabis_flower": (1.0, 1.5),
    "lettuce": (0.6, 1.0),
    "tomato": (0.5, 1.0),
    "herbs": (0.8, 1.2),
    "strawberry": (0.7, 1.0),
}


def test_crops_follow_the_guides_and_the_documented_families() -> None:
    assert sorted(crops.CROPS) == sorted(VPD_RANGES)
    for name, (lo, hi) in VPD_RANGES.items():
        c = crops.CROPS[name]
        assert lo <= c.vpd_night_kpa <= c.vpd_day_kpa <= hi
    fam = {n: crops.crop_family(n) for n in crops.CROPS}
    assert fam == {
        "cannabis_flower": "cannabis",
        "cannabis_veg": "propagation",
        "lettuce": "leafy_greens",
        "herbs": "leafy_greens",
        "tomato": "fruiting",
        "strawberry": "fruiting",
    }
    assert crops.CROPS["cannabis_flower"].photoperiod_h == 12.0
    assert crops.CROPS["cannabis_veg"].photoperiod_h == 18.0


def test_equipment_profiles() -> None:
    assert len(equipment.EQUIPMENT) == 5
    kinds = collections.Counter(e.facility_type for e in equipment.EQUIPMENT.values())
    assert kinds == {"indoor": 4, "greenhouse": 1}
    for e in equipment.EQUIPMENT.values():
        moist_dead = e.dead_vent_s if e.is_greenhouse else e.dead_dehum_s
        assert 30.0 <= moist_dead <= 300.0  # dead times of 0.5-5 min
        assert min(e.tau_dehum_s, e.tau_vent_s) >= 30.0
        assert e.tau_sens_s <= 900.0
        if not e.is_greenhouse:
            assert 1.3 <= e.dehum_l_per_kwh <= 4.7
            assert 2.8 <= e.cop_cool <= 7.0


def test_make_fleet_is_deterministic_and_seeded() -> None:
    a = fleet.make_fleet(30, "full", seed=0)
    b = fleet.make_fleet(30, "full", seed=0)
    c = fleet.make_fleet(30, "full", seed=1)
    assert a == b
    assert a != c
    assert [f.facility_id for f in a] == [f"F{i:02d}" for i in range(30)]
    assert [f.index for f in a] == list(range(30))
    assert len({f.seed for f in a}) == 30
    assert all(f.num_zones == 10 for f in a)
    assert fleet.make_fleet(120, "low")[-1].facility_id == "F119"


def test_full_fleet_covers_everything_evenly() -> None:
    f = fleet.make_fleet(30, "full", seed=0)
    assert collections.Counter(x.crop for x in f) == {c: 5 for c in crops.CROPS}
    assert collections.Counter(x.equipment for x in f) == {e: 6 for e in equipment.EQUIPMENT}
    zones = collections.Counter(x.climate_zone for x in f)
    assert set(zones) == set(CLIMATE_ZONES)
    assert set(zones.values()) == {3, 4}
    for x in f:
        assert x.crop_family == crops.crop_family(x.crop)
        assert (x.facility_type == "greenhouse") == (x.equipment == "greenhouse_pipes_vents_fog")
    assert len({x.crop_family for x in f}) == 4


def test_levels_widen_step_by_step() -> None:
    prev: dict[str, set[str]] = {"crop": set(), "zone": set(), "equip": set()}
    sizes = []
    for level in ("iid", "low", "med", "high", "full"):
        f = fleet.make_fleet(30, level, seed=5)
        now = {
            "crop": {x.crop for x in f},
            "zone": {x.climate_zone for x in f},
            "equip": {x.equipment for x in f},
        }
        for key in now:
            assert prev[key] <= now[key]
        sizes.append(tuple(len(v) for v in now.values()))
        prev = now
    assert sizes == [(1, 1, 1), (2, 2, 2), (4, 4, 3), (5, 6, 4), (6, 8, 5)]
    iid = fleet.make_fleet(10, "iid", seed=5)
    assert {(x.ua_factor, x.leak_factor, x.sizing_factor, x.lights_on_h) for x in iid} == {
        (1.0, 1.0, 1.0, 6.0)
    }


@pytest.mark.parametrize("n", [0, -3, 2.5, "30", True])
def test_bad_facility_count_is_rejected(n: object) -> None:
    with pytest.raises(ConfigError, match="num_facilities") as info:
        fleet.make_fleet(n, "full")  # type: ignore[arg-type]
    assert repr(n) in str(info.value)


def test_bad_names_are_rejected_naming_them() -> None:
    with pytest.raises(ConfigError, match="'extreme'"):
        fleet.make_fleet(30, "extreme")
    with pytest.raises(ConfigError, match="'kale'"):
        fleet.make_facility("kale", "4A", "integrated_hvacd")
    with pytest.raises(ConfigError, match="'9Z'"):
        fleet.make_facility("lettuce", "9Z", "integrated_hvacd")
    with pytest.raises(ConfigError, match="'swamp_cooler'"):
        fleet.make_facility("lettuce", "4A", "swamp_cooler")
    with pytest.raises(ConfigError, match="seed"):
        fleet.make_fleet(3, "full", seed=-1)
    good = fleet.make_facility("lettuce", "4A", "integrated_hvacd", seed=2)
    with pytest.raises(ConfigError, match="family"):
        dataclasses.replace(good, crop_family="fruiting")
    with pytest.raises(ConfigError, match="facility_type"):
        dataclasses.replace(good, facility_type="greenhouse")
    with pytest.raises(ConfigError, match="ua_factor"):
        dataclasses.replace(good, ua_factor=0.0)
