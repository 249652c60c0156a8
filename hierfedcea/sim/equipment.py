"""Five HVAC / dehumidification equipment profiles as first-order-plus-dead-time actuators.

Each profile has up to four actuator channels, each ``y' = (u(t - theta) - y) / tau``
(saturating command ``u`` in [0, 1], dead time ``theta``, lag ``tau``):

* sensible: heating/cooling heat flow (W m-2), signed;
* dehumidification: condensing dehumidifier or cooling coil (kg m-2 s-1); greenhouses use
  roof vents instead (ventilation, m3 m-2 s-1);
* humidification: ultrasonic/atomising humidifier or high-pressure fog (kg m-2 s-1).

Capacities are sized per facility from its design loads (``*_sizing`` factors times the
design transpiration / heat loads, see :mod:`hierfedcea.sim.plant`).  Efficiencies are
public typical values: DX COP 2.8-3.8, chiller COP 5-7 (ASHRAE 90.1 minimums; AHRI),
stand-alone dehumidifiers 1.3-2.8 L/kWh (US DOE 10 CFR 430 IEF), integrated HVAC-D units
3.5-4.7 L/kWh (manufacturer data, e.g. Quest, Surna, DesertAire), boilers 0.8-0.9.  Time
constants of a few minutes and dead times of 1-5 min (compressor anti-short-cycle delays,
staging, duct and valve transport) follow DESIGN.md section 7; they are *assumed* typical
values, not measured for a specific product.

``cop_heat < 1`` denotes fuel heating (boiler or gas furnace efficiency); its energy is
reported as HVAC energy (final energy), like electricity.
"""

from __future__ import annotations

from dataclasses import dataclass

from hierfedcea.errors import ConfigError

__all__ = ["EQUIPMENT", "FACILITY_TYPES", "Equipment", "get_equipment"]

#: Facility types: indoor (opaque, insulated) and greenhouse (glazed, solar gain, vents).
FACILITY_TYPES: tuple[str, ...] = ("indoor", "greenhouse")


@dataclass(frozen=True)
class Equipment:
    """One equipment profile.

    Attributes
    ----------
    name, facility_type : str
        Profile name and the facility type it serves (one of :data:`FACILITY_TYPES`).
    tau_sens_s, dead_sens_s : float
        Lag and dead time of the sensible (heating/cooling) channel (s).
    cop_cool, cop_heat : float
        Rated cooling COP and heating COP or fuel efficiency (-); cooling 0 = no cooling coil.
    cop_slope_per_k : float
        Relative COP change per K of outdoor temperature below 35 degC (cooling) or above
        7 degC (heating) (K-1); 0 for boilers.
    tau_dehum_s, dead_dehum_s : float
        Lag and dead time of the dehumidification channel (s).
    dehum_l_per_kwh : float
        Condensing dehumidification efficiency (L kWh-1); 0 for vent dehumidification.
    dehum_heat_to_room : float
        Fraction of the dehumidifier's latent plus electrical heat released in the room (-).
    tau_vent_s, dead_vent_s : float
        Lag and dead time of the vent actuator (s) (greenhouses).
    vent_max_m_s : float
        Ventilation rate with vents fully open (m3 m-2 s-1); 0 indoors.
    tau_humid_s, dead_humid_s : float
        Lag and dead time of the humidifier (s).
    humid_kwh_per_kg : float
        Humidifier electricity per kg of water (kWh kg-1).
    fan_w_m2 : float
        Constant fan power (W m-2).
    cascade_bias_k : float
        Temperature set-point shift per unit VPD-loop output (K): the VPD cascade.
    dehum_sizing, humid_sizing, cool_sizing, heat_sizing : float
        Capacity as a multiple of the facility's design load (-).
    """

    name: str
    facility_type: str
    tau_sens_s: float
    dead_sens_s: float
    cop_cool: float
    cop_heat: float
    cop_slope_per_k: float
    tau_dehum_s: float
    dead_dehum_s: float
    dehum_l_per_kwh: float
    dehum_heat_to_room: float
    tau_vent_s: float
    dead_vent_s: float
    vent_max_m_s: float
    tau_humid_s: float
    dead_humid_s: float
    humid_kwh_per_kg: float
    fan_w_m2: float
    cascade_bias_k: float
    dehum_sizing: float = 1.4
    humid_sizing: float = 0.5
    cool_sizing: float = 1.3
    heat_sizing: float = 1.3

    def __post_init__(self) -> None:
        if self.facility_type not in FACILITY_TYPES:
            raise ConfigError(
                f"facility_type must be one of {FACILITY_TYPES}. Found {self.facility_type!r}"
            )
        for field in ("tau_sens_s", "tau_dehum_s", "tau_vent_s", "tau_humid_s"):
            if getattr(self, field) <= 0:
                raise ConfigError(
                    f"{self.name}: {field} must be > 0. Found {getattr(self, field)!r}"
                )
        for field in ("dead_sens_s", "dead_dehum_s", "dead_vent_s", "dead_humid_s"):
            if not 0 <= getattr(self, field) <= 600:
                raise ConfigError(
                    f"{self.name}: {field} must be in [0, 600] s. Found {getattr(self, field)!r}"
                )
        if not 0.0 <= self.dehum_heat_to_room <= 1.0:
            raise ConfigError(
                f"dehum_heat_to_room must be in [0, 1]. Found {self.dehum_heat_to_room!r}"
            )
        if self.cop_heat <= 0 or self.cop_cool < 0:
            raise ConfigError(f"{self.name}: COPs must be positive. Found {self.cop_heat!r}")
        if (self.facility_type == "greenhouse") != (self.vent_max_m_s > 0):
            raise ConfigError(f"{self.name}: only greenhouses have vents (vent_max_m_s > 0)")
        if self.facility_type == "indoor" and self.dehum_l_per_kwh <= 0:
            raise ConfigError(f"{self.name}: indoor profiles need a condensing dehumidifier")

    @property
    def is_greenhouse(self) -> bool:
        """Whether the profile serves a greenhouse (vents, solar gain)."""
        return self.facility_type == "greenhouse"


#: The five profiles, keyed by name.
EQUIPMENT: dict[str, Equipment] = {
    e.name: e
    for e in (
        # Ductless heat pump + portable dehumidifiers (DOE IEF ~1.8 L/kWh, compressor
        # restart delay ~3 min) + ultrasonic humidifier.
        Equipment("minisplit_portable", "indoor", 120.0, 60.0, 3.0, 2.8, 0.02,
                  180.0, 180.0, 1.8, 1.0, 60.0, 0.0, 0.0, 60.0, 30.0, 0.03, 5.0, 0.5),
        # Packaged rooftop unit with hot-gas reheat: duct and staging delays, gas heat.
        Equipment("rooftop_reheat", "indoor", 240.0, 180.0, 3.2, 0.8, 0.02,
                  300.0, 240.0, 1.5, 0.6, 60.0, 0.0, 0.0, 120.0, 60.0, 0.03, 8.0, 0.5),
        # Integrated variable-speed HVAC-D: fast, efficient, part of the heat rejected out.
        Equipment("integrated_hvacd", "indoor", 90.0, 45.0, 3.8, 3.5, 0.02,
                  90.0, 60.0, 3.5, 0.35, 60.0, 0.0, 0.0, 60.0, 30.0, 0.03, 4.0, 0.5),
        # Air-cooled chiller + fan coils (dehumidification by coil over-cooling) + boiler.
        Equipment("chilled_water_fancoil", "indoor", 300.0, 90.0, 5.5, 0.9, 0.015,
                  300.0, 120.0, 2.5, 0.2, 60.0, 0.0, 0.0, 60.0, 30.0, 0.03, 6.0, 0.5),
        # Greenhouse: hot-water heating pipes (boiler), roof vents, high-pressure fog.
        Equipment("greenhouse_pipes_vents_fog", "greenhouse", 900.0, 120.0, 0.0, 0.9, 0.0,
                  60.0, 0.0, 0.0, 0.0, 120.0, 60.0, 0.03, 30.0, 15.0, 0.005, 2.0, 1.5,
                  humid_sizing=1.0),
    )
}  # fmt: skip


def get_equipment(name: str) -> Equipment:
    """Return the equipment profile called ``name``; raise ConfigError if unknown."""
    try:
        return EQUIPMENT[name]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown equipment profile {name!r}; known: {sorted(EQUIPMENT)}"
        ) from None
