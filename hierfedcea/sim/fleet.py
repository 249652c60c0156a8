"""Facilities and the heterogeneous fleet (paper section VII-A and Fig. 2).

:func:`make_fleet` is deterministic in its seed.  Heterogeneity levels widen step by step
(each level contains the previous one's values):

========  =====  ==========================================  ==============  =====  =======
level     crops  climate zones                               equipment       sigma  lights
========  =====  ==========================================  ==============  =====  =======
``iid``   1      4A                                          hvacd           0.00   6
``low``   2      + 3A                                        + minisplit     0.05   6, 18
``med``   4      + 5B, 6A                                    + rooftop       0.10   6, 18
``high``  5      + 1A, 2B                                    + chilled-water 0.15   0-18
``full``  6      + 7, 8 (all 8)                              + greenhouse    0.20   0-18
========  =====  ==========================================  ==============  =====  =======

Crops in order: cannabis_flower, lettuce (low), tomato, cannabis_veg (med), herbs (high),
strawberry (full).  Within a level every allowed value is used equally often (facility
``i`` takes value ``perm[i] % m`` of an independent seeded permutation per attribute, so
with 30 facilities at ``full`` each crop has 5 facilities, each equipment profile 6, each
climate zone 3-4).  ``sigma`` is the standard deviation of the log of three facility-level
multipliers (envelope conductance, infiltration, equipment sizing); "lights" are the
possible lights-on hours (solar time) with ``0-18`` meaning one of 0, 6, 12, 18.  On top,
every facility's zones differ by small seeded perturbations (``hierfedcea.sim.plant``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hierfedcea.errors import ConfigError
from hierfedcea.sim.crops import Crop, get_crop
from hierfedcea.sim.equipment import Equipment, get_equipment
from hierfedcea.sim.weather import CLIMATE_ZONES, ClimateZone

__all__ = ["HETEROGENEITY_LEVELS", "Facility", "HeterogeneityLevel", "make_facility", "make_fleet"]


@dataclass(frozen=True)
class HeterogeneityLevel:
    """The values a fleet of one heterogeneity level draws from."""

    crops: tuple[str, ...]
    climate_zones: tuple[str, ...]
    equipment: tuple[str, ...]
    facility_sigma: float
    lights_on_h: tuple[float, ...]


_CROP_ORDER = ("cannabis_flower", "lettuce", "tomato", "cannabis_veg", "herbs", "strawberry")
_ZONE_ORDER = ("4A", "3A", "5B", "6A", "1A", "2B", "7", "8")
_EQUIP_ORDER = ("integrated_hvacd", "minisplit_portable", "rooftop_reheat",
                "chilled_water_fancoil", "greenhouse_pipes_vents_fog")  # fmt: skip

#: The five heterogeneity levels of the paper's Fig. 2.
HETEROGENEITY_LEVELS: dict[str, HeterogeneityLevel] = {
    "iid": HeterogeneityLevel(_CROP_ORDER[:1], _ZONE_ORDER[:1], _EQUIP_ORDER[:1], 0.0, (6.0,)),
    "low": HeterogeneityLevel(_CROP_ORDER[:2], _ZONE_ORDER[:2], _EQUIP_ORDER[:2], 0.05,
                              (6.0, 18.0)),
    "med": HeterogeneityLevel(_CROP_ORDER[:4], _ZONE_ORDER[:4], _EQUIP_ORDER[:3], 0.10,
                              (6.0, 18.0)),
    "high": HeterogeneityLevel(_CROP_ORDER[:5], _ZONE_ORDER[:6], _EQUIP_ORDER[:4], 0.15,
                               (0.0, 6.0, 12.0, 18.0)),
    "full": HeterogeneityLevel(_CROP_ORDER, _ZONE_ORDER, _EQUIP_ORDER, 0.20,
                               (0.0, 6.0, 12.0, 18.0)),
}  # fmt: skip


@dataclass(frozen=True)
class Facility:
    """One CEA facility of the fleet (all fields primitive, so it serialises trivially).

    Attributes
    ----------
    facility_id : str
        Identity reported to the server, e.g. ``"F07"``.
    index : int
        Position in the fleet (0-based).
    crop, crop_family : str
        Crop name (:data:`hierfedcea.sim.crops.CROPS`) and its family.
    climate_zone : str
        IECC climate-zone code (:data:`hierfedcea.sim.weather.CLIMATE_ZONES`).
    equipment, facility_type : str
        Equipment profile name and facility type (``"indoor"`` or ``"greenhouse"``).
    num_zones : int
        Number of independently controlled climate zones (rooms / compartments).
    seed : int
        The facility's own seed: its zones' parameter perturbations and its disturbances.
    ua_factor, leak_factor, sizing_factor : float
        Facility-level multipliers of envelope conductance, infiltration and equipment
        capacity (-).
    lights_on_h : float
        Lights-on time, local solar hour (h).
    """

    facility_id: str
    index: int
    crop: str
    crop_family: str
    climate_zone: str
    equipment: str
    facility_type: str
    num_zones: int = 10
    seed: int = 0
    ua_factor: float = 1.0
    leak_factor: float = 1.0
    sizing_factor: float = 1.0
    lights_on_h: float = 6.0

    def __post_init__(self) -> None:
        crop = get_crop(self.crop)
        if self.crop_family != crop.family:
            raise ConfigError(
                f"crop {self.crop!r} belongs to family {crop.family!r}. Found {self.crop_family!r}"
            )
        if self.climate_zone not in CLIMATE_ZONES:
            raise ConfigError(
                f"unknown climate zone {self.climate_zone!r}; known: {sorted(CLIMATE_ZONES)}"
            )
        equip = get_equipment(self.equipment)
        if self.facility_type != equip.facility_type:
            raise ConfigError(
                f"equipment {self.equipment!r} serves {equip.facility_type!r} facilities. "
                f"Found facility_type={self.facility_type!r}"
            )
        if not isinstance(self.num_zones, int) or not 1 <= self.num_zones <= 1000:
            raise ConfigError(
                f"num_zones must be an integer in [1, 1000]. Found {self.num_zones!r}"
            )
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f"seed must be an integer >= 0. Found {self.seed!r}")
        for name in ("ua_factor", "leak_factor", "sizing_factor"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0.2 <= value <= 5.0):
                raise ConfigError(f"{name} must be in [0.2, 5]. Found {value!r}")
        if not 0.0 <= self.lights_on_h < 24.0:
            raise ConfigError(f"lights_on_h must be in [0, 24). Found {self.lights_on_h!r}")

    @property
    def crop_params(self) -> Crop:
        """The crop's recipe record."""
        return get_crop(self.crop)

    @property
    def equipment_params(self) -> Equipment:
        """The equipment profile record."""
        return get_equipment(self.equipment)

    @property
    def zone(self) -> ClimateZone:
        """The climate-zone record."""
        return CLIMATE_ZONES[self.climate_zone]


def make_facility(
    crop: str,
    climate_zone: str,
    equipment: str,
    *,
    seed: int = 0,
    index: int = 0,
    facility_id: str | None = None,
    num_zones: int = 10,
    ua_factor: float = 1.0,
    leak_factor: float = 1.0,
    sizing_factor: float = 1.0,
    lights_on_h: float = 6.0,
) -> Facility:
    """Build one facility (e.g. a newcomer) from names; see :class:`Facility` for fields."""
    equip = get_equipment(equipment)
    return Facility(
        facility_id=facility_id if facility_id is not None else f"F{index:02d}",
        index=index,
        crop=crop,
        crop_family=get_crop(crop).family,
        climate_zone=climate_zone,
        equipment=equipment,
        facility_type=equip.facility_type,
        num_zones=num_zones,
        seed=seed,
        ua_factor=ua_factor,
        leak_factor=leak_factor,
        sizing_factor=sizing_factor,
        lights_on_h=lights_on_h,
    )


def make_fleet(
    num_facilities: int = 30, heterogeneity: str = "full", seed: int = 0
) -> tuple[Facility, ...]:
    """Build a deterministic fleet of facilities.

    Parameters
    ----------
    num_facilities : int, optional
        Number of facilities (>= 1), default 30.
    heterogeneity : str, optional
        One of ``"iid"``, ``"low"``, ``"med"``, ``"high"``, ``"full"`` (module docstring).
    seed : int, optional
        Fleet seed (>= 0); the same seed gives the identical fleet.

    Returns
    -------
    tuple of Facility
        ``facility_id`` ``"F00"``, ``"F01"``, ... in index order.
    """
    if isinstance(num_facilities, bool) or not isinstance(num_facilities, int | np.integer):
        raise ConfigError(f"num_facilities must be an integer. Found {num_facilities!r}")
    if num_facilities < 1:
        raise ConfigError(f"num_facilities must be >= 1. Found {num_facilities!r}")
    if heterogeneity not in HETEROGENEITY_LEVELS:
        raise ConfigError(
            f"unknown heterogeneity level {heterogeneity!r}; known: {list(HETEROGENEITY_LEVELS)}"
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0. Found {seed!r}")
    level = HETEROGENEITY_LEVELS[heterogeneity]
    n = int(num_facilities)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xF1EE7]))
    perm = {key: rng.permutation(n) for key in ("crop", "zone", "equip")}
    seeds = rng.integers(0, 2**31 - 1, size=n)
    mult = np.exp(level.facility_sigma * rng.standard_normal((n, 3)))
    lights = rng.choice(np.asarray(level.lights_on_h), size=n)
    width = max(2, len(str(n - 1)))
    fleet = []
    for i in range(n):
        fleet.append(
            make_facility(
                level.crops[perm["crop"][i] % len(level.crops)],
                level.climate_zones[perm["zone"][i] % len(level.climate_zones)],
                level.equipment[perm["equip"][i] % len(level.equipment)],
                seed=int(seeds[i]),
                index=i,
                facility_id=f"F{i:0{width}d}",
                ua_factor=float(mult[i, 0]),
                leak_factor=float(mult[i, 1]),
                sizing_factor=float(np.sqrt(mult[i, 2])),
                lights_on_h=float(lights[i]),
            )
        )
    return tuple(fleet)
