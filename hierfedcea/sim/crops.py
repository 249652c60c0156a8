"""The six crops of the fleet: climate recipes, canopy and transpiration parameters.

Every recipe is a public grower-guide value (air VPD, not leaf VPD):

* cannabis flower / vegetative: Chandra et al. (2008, *Physiol. Mol. Biol. Plants* 14,
  299-306: optimum 25-30 degC, CO2 enrichment); Rodriguez-Morrison et al. (2021,
  *Front. Plant Sci.* 12, 646020: flower PPFD up to 1800, 900 typical); the 12/12 and 18/6
  photoperiods and the common grower VPD charts (flower 1.0-1.5 kPa, veg 0.8-1.1 kPa).
* lettuce: Cornell CEA Lettuce Handbook (Brechner & Both 2013: 24/19 degC, DLI 17 mol m-2,
  CO2 1000-1500 ppm); VPD 0.6-1.0 kPa.
* herbs (basil): Walters & Currey (2018, *HortScience*; 16 h, DLI 12-19 mol m-2).
* tomato: Heuvelink (2005, *Tomatoes*, CABI), GreenLight/Vanthoor (2011) set points
  (CO2 1000 ppm, LAI max 3, r_s,min 82 s m-1); VPD 0.5-1.0 kPa.
* strawberry: Hidaka et al. (2013, *Environ. Control Biol.*) and Kroggel & Kubota (2017)
  (day 20-24 degC, night 10-15 degC); VPD 0.7-1.0 kPa.

Crop families (the initial clusters of HierFedCEA, paper section IV-B): ``cannabis``
(flower), ``leafy_greens`` (lettuce, herbs), ``fruiting`` (tomato, strawberry) and
``propagation`` (cannabis vegetative / mother and clone rooms: long days, low light, lower
VPD, the nursery stage of the paper's C4).

The transpiration parameters feed the Stanghellini (1987) model in the GreenLight form
(Vanthoor 2011): minimum stomatal resistance ``r_s_min`` and leaf area index ``lai``
(mean over the cycle).  82 s m-1 is GreenLight's tomato value; lettuce, herbs and
strawberry use larger values (Stanghellini 1987; Both 1995), all marked *assumed* in
docs/simulator.md.
"""

from __future__ import annotations

from dataclasses import dataclass

from hierfedcea.errors import ConfigError

__all__ = ["CROPS", "CROP_FAMILIES", "Crop", "crop_family", "get_crop"]

#: The four crop families of the paper, in cluster order.
CROP_FAMILIES: tuple[str, ...] = ("cannabis", "leafy_greens", "fruiting", "propagation")


@dataclass(frozen=True)
class Crop:
    """Climate recipe and canopy parameters of one crop.

    Attributes
    ----------
    name, family : str
        Crop name and crop family (one of :data:`CROP_FAMILIES`).
    vpd_day_kpa, vpd_night_kpa : float
        Air VPD targets with lights on and off (kPa).
    vpd_tol_kpa : float
        Half-width of the tolerated VPD band around the target (kPa).
    photoperiod_h : float
        Lights-on hours per day (h).
    ppfd_umol_m2_s : float
        Lamp PPFD at the canopy with lights on (umol m-2 s-1).
    co2_day_ppm : float
        CO2 set point with lights on (ppm); no enrichment with lights off.
    t_day_c, t_night_c : float
        Air temperature set points with lights on and off (degC).
    lai : float
        Leaf area index, mean over the crop cycle (m2 leaf per m2 floor).
    r_s_min_s_m : float
        Minimum canopy stomatal resistance (s m-1).
    """

    name: str
    family: str
    vpd_day_kpa: float
    vpd_night_kpa: float
    vpd_tol_kpa: float
    photoperiod_h: float
    ppfd_umol_m2_s: float
    co2_day_ppm: float
    t_day_c: float
    t_night_c: float
    lai: float
    r_s_min_s_m: float

    def __post_init__(self) -> None:
        if self.family not in CROP_FAMILIES:
            raise ConfigError(f"crop family must be one of {CROP_FAMILIES}. Found {self.family!r}")
        checks = {
            "vpd_day_kpa": 0.1 <= self.vpd_day_kpa <= 3.0,
            "vpd_night_kpa": 0.1 <= self.vpd_night_kpa <= 3.0,
            "vpd_tol_kpa": 0.0 < self.vpd_tol_kpa <= 1.0,
            "photoperiod_h": 0.0 < self.photoperiod_h < 24.0,
            "ppfd_umol_m2_s": 0.0 < self.ppfd_umol_m2_s <= 2500.0,
            "co2_day_ppm": 300.0 <= self.co2_day_ppm <= 2000.0,
            "t_day_c": 5.0 <= self.t_day_c <= 40.0,
            "t_night_c": 5.0 <= self.t_night_c <= 40.0,
            "lai": 0.0 < self.lai <= 10.0,
            "r_s_min_s_m": 10.0 <= self.r_s_min_s_m <= 1000.0,
        }
        for field, ok in checks.items():
            if not ok:
                raise ConfigError(
                    f"crop {self.name!r}: {field} out of range. Found {getattr(self, field)!r}"
                )


#: The six crops, keyed by name.
CROPS: dict[str, Crop] = {
    c.name: c
    for c in (
        Crop("cannabis_flower", "cannabis", 1.2, 1.0, 0.10, 12.0, 900.0, 1100.0, 26.0, 21.0,
             3.5, 82.0),
        Crop("cannabis_veg", "propagation", 0.9, 0.8, 0.15, 18.0, 450.0, 800.0, 26.0, 22.0,
             1.5, 82.0),
        Crop("lettuce", "leafy_greens", 0.8, 0.6, 0.20, 16.0, 280.0, 1000.0, 23.0, 19.0,
             3.0, 100.0),
        Crop("herbs", "leafy_greens", 1.0, 0.8, 0.20, 16.0, 300.0, 800.0, 24.0, 20.0,
             2.5, 100.0),
        Crop("tomato", "fruiting", 0.8, 0.6, 0.20, 16.0, 500.0, 1000.0, 22.0, 18.0,
             3.0, 82.0),
        Crop("strawberry", "fruiting", 0.85, 0.7, 0.15, 16.0, 350.0, 900.0, 22.0, 14.0,
             2.0, 120.0),
    )
}  # fmt: skip


def get_crop(name: str) -> Crop:
    """Return the crop called ``name``; raise ConfigError naming an unknown crop."""
    try:
        return CROPS[name]
    except (KeyError, TypeError):
        raise ConfigError(f"unknown crop {name!r}; known: {sorted(CROPS)}") from None


def crop_family(name: str) -> str:
    """Crop family of the crop called ``name``."""
    return get_crop(name).family
