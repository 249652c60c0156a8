"""Zone parameters of a fleet: envelopes, design sizing, zone perturbations, initial state.

One *lane* is one climate zone.  :func:`build_lanes` turns facilities into the parameter
matrix the kernel runs on (``layout.PARAM_NAMES``), sizing each facility's equipment from
its design loads (``Equipment.*_sizing`` times the design transpiration, heat and cooling
loads at the crop's day / night set points and the climate zone's design temperatures,
mean +- half the daily range +- 2 anomaly standard deviations).  Every zone of a facility
then gets seeded multiplicative perturbations (log-normal; standard deviations in
``ZONE_SIGMA``): real rooms differ in leakage, thermal mass, canopy and equipment.  The
*nominal* row of a facility (no zone perturbation) is what the oracle knows.

Envelopes (per m2 floor; *assumed* typical values, DESIGN.md section 7 and GreenLight):

=============  ======  =========  ===========  =========  =====  =========
type           height  C_th       UA           leakage    C_hum  cover tau
=============  ======  =========  ===========  =========  =====  =========
indoor         4 m     40 kJ/K    0.8 W/K      0.3 ACH    3      -
greenhouse     5 m     30 kJ/K    6.5 W/K      0.5 ACH    2      0.70
=============  ======  =========  ===========  =========  =====  =========

``C_hum`` multiplies the air's moisture capacity rho h for hygroscopic buffering
(substrate, walls, plants).  Lamps are LEDs of 2.8 umol J-1 (greenhouses: supplemental at
half the crop PPFD, off above 300 W m-2 GHI); all lamp power ends as heat in the zone.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim.fleet import Facility
from hierfedcea.sim.physics import CP_AIR, transpiration
from hierfedcea.sim.psychro import EPS_MW, LATENT_HEAT_J_KG, _es_kpa, _es_slope_from_es, _w_from_e

__all__ = [
    "DT_S",
    "ENVELOPES",
    "NBUF",
    "ZONE_SIGMA",
    "Envelope",
    "Lanes",
    "build_lanes",
    "derive_params",
    "facility_params",
    "steady_transpiration",
]

DT_S = 10.0  # sensor polling and control period, s
NBUF = 64  # dead-time ring buffer length (steps); dead times must be < NBUF * dt
LAMP_EFFICACY = 2.8  # umol J-1 (LED)
LAMP_PAR_PER_W = 5.0  # umol per J of lamp PAR radiant energy (LED spectrum)
SUN_PAR_PER_W = 2.3  # umol per J of global radiation (0.5 PAR fraction x 4.6 umol/J)
GH_LAMP_FRACTION = 0.5
DESIGN_SUN_W_M2 = 500.0  # radiation inside a greenhouse at the design point, W m-2


@dataclass(frozen=True)
class Envelope:
    """Building envelope of a facility type (per m2 floor)."""

    height_m: float
    c_th_j_m2_k: float
    ua_w_m2_k: float
    ach_leak_per_h: float
    c_hum: float
    tau_cover: float


ENVELOPES: dict[str, Envelope] = {
    "indoor": Envelope(4.0, 40e3, 0.8, 0.3, 3.0, 0.0),
    "greenhouse": Envelope(5.0, 30e3, 6.5, 0.5, 2.0, 0.70),
}

#: Log-normal standard deviation of the per-zone perturbation of each parameter.
ZONE_SIGMA: dict[str, float] = {
    "c_th": 0.10,
    "ua": 0.10,
    "g_leak": 0.15,
    "m_hum": 0.10,
    "lai": 0.10,
    "r_s_min": 0.10,
    "d_cap": 0.05,
    "h_cap": 0.05,
    "q_heat": 0.05,
    "q_cool": 0.05,
    "tau_sens": 0.15,
    "tau_dehum": 0.15,
    "tau_vent": 0.15,
    "tau_humid": 0.15,
    "dead_sens": 0.15,
    "dead_dehum": 0.15,
    "dead_vent": 0.15,
    "dead_humid": 0.15,
}

FloatArray = NDArray[np.float64]
_ZONE_COLS = np.array([L.PARAM_NAMES.index(name) for name in ZONE_SIGMA])


@dataclass(frozen=True)
class Lanes:
    """The zones of a list of facilities, ready for the kernel.

    Attributes
    ----------
    params : numpy.ndarray
        (n_lanes, N_PARAM) zone parameters (``layout.PARAM_NAMES``).
    nominal : numpy.ndarray
        (n_lanes, N_PARAM) the facility's unperturbed parameters, row per lane (oracle).
    delays : numpy.ndarray
        (n_lanes, 4) dead times in steps: sensible, dehumidifier, vent, humidifier.
    facility : numpy.ndarray
        (n_lanes,) index of the lane's facility in ``facilities``.
    zone : numpy.ndarray
        (n_lanes,) zone number within the facility.
    facilities : tuple of Facility
    """

    params: FloatArray
    nominal: FloatArray
    delays: NDArray[np.int64]
    facility: NDArray[np.int64]
    zone: NDArray[np.int64]
    facilities: tuple[Facility, ...]

    @property
    def n(self) -> int:
        """Number of lanes."""
        return int(self.params.shape[0])


def steady_transpiration(
    p: FloatArray, t_air: FloatArray, e_a: FloatArray, r_can: FloatArray, co2: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Transpiration (kg m-2 s-1), leaf T (degC) and leaf VPD (kPa) with settled stomata.

    ``p`` is a parameter matrix transposed to (N_PARAM, n); the stomatal VPD response is
    iterated to its fixed point (8 passes).
    """
    r_abs = r_can * p[L.P_FCAN]
    es = _es_kpa(t_air)
    slope = _es_slope_from_es(t_air, es)
    lvpd = np.maximum(es - e_a, 0.0)
    for _ in range(8):
        e, t_leaf, lvpd = transpiration(p, t_air, es, slope, e_a, r_can, r_abs, co2, lvpd)
    return np.asarray(e), np.asarray(t_leaf), np.asarray(lvpd)


def _temperature_loop_gains(c_th: float, dead: float, tau: float) -> tuple[float, float]:
    """SIMC PI (W m-2 K-1, W m-2 K-1 s-1) for the integrating thermal process 1 / c_th.

    The actuator lag is folded into the dead time (half rule, conservatively whole) and
    tau_c = theta: Kc = c_th / (2 theta), tau_I = 8 theta (Skogestad 2003, integrating).
    """
    theta = dead + tau + 0.5 * DT_S
    kc = c_th / (2.0 * theta)
    return kc, kc / (8.0 * theta)


def derive_params(params: FloatArray, dt_s: float = DT_S) -> FloatArray:
    """Fill the derived columns (reciprocals, filter gains) of a parameter row or matrix.

    Call it again after editing any parameter of a lane (returns the same array).
    """
    p = params.T
    p[L.P_INV_CTH] = 1.0 / p[L.P_CTH]
    p[L.P_INV_MH] = 1.0 / p[L.P_MH]
    p[L.P_INV_H] = 1.0 / p[L.P_HEIGHT]
    p[L.P_DEH_J_KG] = 3.6e6 / p[L.P_DEH_EFF]
    p[L.P_HUM_J_KG] = 3.6e6 * p[L.P_HUM_KWH]
    p[L.P_A_MEAS] = dt_s / (p[L.P_TAU_M] + dt_s)
    p[L.P_A_DERIV] = dt_s / (p[L.P_TAU_DF] + dt_s)
    p[L.P_ITLIM] = np.maximum(p[L.P_QHEAT], p[L.P_QCREF]) / np.maximum(p[L.P_KI_T], 1e-12)
    p[L.P_GENV] = p[L.P_UA] + p[L.P_RHO] * CP_AIR * p[L.P_GLEAK]
    p[L.P_DC] = p[L.P_MH] * EPS_MW / (p[L.P_P] * 60.0)  # dw/de ~ 0.622 / p, 60-s relaxation
    p[L.P_INV_QCREF] = 1.0 / np.maximum(p[L.P_QCREF], 1e-9)
    for lag, a in (
        (L.P_TAU_S, L.P_A_S),
        (L.P_TAU_D, L.P_A_D),
        (L.P_TAU_V, L.P_A_V),
        (L.P_TAU_H, L.P_A_H),
    ):
        p[a] = 1.0 - np.exp(-dt_s / p[lag])  # exact zero-order-hold step of a first-order lag
    p[L.P_ITTRACK] = dt_s / np.maximum(np.maximum(p[L.P_KP_T], 10.0 * dt_s * p[L.P_KI_T]), 1e-12)
    return params


def facility_params(facility: Facility) -> FloatArray:
    """Nominal (unperturbed) parameter row of ``facility`` (``layout.PARAM_NAMES``; a copy)."""
    return _facility_params(facility).copy()


@functools.lru_cache(maxsize=1024)
def _facility_params(facility: Facility) -> FloatArray:
    crop, eq, zone = facility.crop_params, facility.equipment_params, facility.zone
    env = ENVELOPES[facility.facility_type]
    gh = 1.0 if eq.is_greenhouse else 0.0
    p = np.zeros(L.N_PARAM)
    pressure = zone.pressure_kpa
    rho = pressure * 1000.0 / (287.042 * 293.15)
    p[L.P_CTH], p[L.P_UA] = env.c_th_j_m2_k, env.ua_w_m2_k * facility.ua_factor
    p[L.P_GLEAK] = env.ach_leak_per_h / 3600.0 * env.height_m * facility.leak_factor
    p[L.P_MH], p[L.P_HEIGHT], p[L.P_RHO], p[L.P_P] = (
        rho * env.height_m * env.c_hum,
        env.height_m,
        rho,
        pressure,
    )
    p[L.P_GH], p[L.P_TAUCOV] = gh, env.tau_cover
    p[L.P_LAI], p[L.P_RSMIN] = crop.lai, crop.r_s_min_s_m
    p[L.P_FCAN] = 1.0 - np.exp(-0.7 * crop.lai)
    ppfd = crop.ppfd_umol_m2_s * (GH_LAMP_FRACTION if gh else 1.0)
    p[L.P_PPFD_LAMP], p[L.P_LAMP_W], p[L.P_LAMP_RAD] = (
        ppfd,
        ppfd / LAMP_EFFICACY,
        ppfd / LAMP_PAR_PER_W,
    )
    p[L.P_LAMP_OFF] = 300.0 if gh else 1e9
    p[L.P_LON_H], p[L.P_PHOTO_H] = facility.lights_on_h, crop.photoperiod_h
    p[L.P_T_DAY], p[L.P_T_NIGHT] = crop.t_day_c, crop.t_night_c
    p[L.P_VPD_DAY], p[L.P_VPD_NIGHT], p[L.P_VPD_TOL] = (
        crop.vpd_day_kpa,
        crop.vpd_night_kpa,
        crop.vpd_tol_kpa,
    )
    p[L.P_CO2_SP], p[L.P_QINT], p[L.P_FAN] = crop.co2_day_ppm, 3.0, eq.fan_w_m2
    p[L.P_COP_C], p[L.P_COP_H], p[L.P_COP_SLOPE] = eq.cop_cool, eq.cop_heat, eq.cop_slope_per_k
    p[L.P_DEH_EFF] = eq.dehum_l_per_kwh if eq.dehum_l_per_kwh > 0 else 1.0
    p[L.P_DEH_ROOM], p[L.P_VMAX], p[L.P_HUM_KWH] = (
        eq.dehum_heat_to_room,
        eq.vent_max_m_s,
        eq.humid_kwh_per_kg,
    )
    p[L.P_TAU_S], p[L.P_TAU_D], p[L.P_TAU_V], p[L.P_TAU_H] = (
        eq.tau_sens_s,
        eq.tau_dehum_s,
        eq.tau_vent_s,
        eq.tau_humid_s,
    )
    p[L.P_DEAD_S], p[L.P_DEAD_D], p[L.P_DEAD_V], p[L.P_DEAD_H] = (
        eq.dead_sens_s,
        eq.dead_dehum_s,
        eq.dead_vent_s,
        eq.dead_humid_s,
    )
    p[L.P_BIAS_T], p[L.P_CO2_INJ] = eq.cascade_bias_k, 3.0
    p[L.P_SIG_T], p[L.P_SIG_RH], p[L.P_SIG_TL], p[L.P_SIG_CO2], p[L.P_SIG_PPFD] = (
        0.1,
        0.8,
        0.3,
        15.0,
        0.02,
    )
    p[L.P_TAU_M], p[L.P_TAU_DF] = 30.0, 60.0
    p[L.P_RCAN_PPFD] = 1.0 / SUN_PAR_PER_W if gh else 1.0 / LAMP_PAR_PER_W
    p[L.P_TAUC_F] = 0.3 + 1.5 * (crop.vpd_tol_kpa - 0.1)
    p[L.P_WOUT_NOM] = float(_w_from_e(_es_kpa(np.mean(zone.t_dew_c)), pressure))
    p[L.P_TOUT_NOM] = float(np.mean(zone.t_mean_c))

    # design point: lights on at the day set points
    t_d = np.array([crop.t_day_c])
    e_a = _es_kpa(t_d) - crop.vpd_day_kpa
    r_can = np.array([p[L.P_LAMP_RAD] + gh * env.tau_cover * DESIGN_SUN_W_M2])
    e_design = float(
        steady_transpiration(p[:, None], t_d, e_a, r_can, np.array([crop.co2_day_ppm]))[0][0]
    )
    size = facility.sizing_factor
    p[L.P_E_DESIGN] = e_design
    p[L.P_DCAP] = 0.0 if gh else eq.dehum_sizing * size * e_design
    p[L.P_HCAP] = eq.humid_sizing * size * e_design
    vent_k = p[L.P_UA] + rho * CP_AIR * p[L.P_GLEAK]
    t_hot = max(np.add(zone.t_mean_c, 0.5 * np.asarray(zone.t_range_k))) + 2.0 * zone.t_anom_std_k
    t_cold = (
        min(np.subtract(zone.t_mean_c, 0.5 * np.asarray(zone.t_range_k))) - 2.0 * zone.t_anom_std_k
    )
    dehum_heat = eq.dehum_heat_to_room * p[L.P_DCAP] * (LATENT_HEAT_J_KG + 3.6e6 / p[L.P_DEH_EFF])
    cool_load = (
        p[L.P_LAMP_W]
        + eq.fan_w_m2
        + 3.0
        + dehum_heat
        - LATENT_HEAT_J_KG * e_design
        + vent_k * max(t_hot - crop.t_day_c, 0.0)
    )
    p[L.P_QCOOL] = 0.0 if gh else eq.cool_sizing * size * max(cool_load, 30.0)
    heat_load = vent_k * max(crop.t_night_c - t_cold, 0.0) + 20.0
    if gh:  # boilers also cover the canopy's latent load and humidity venting at 10 K
        heat_load += LATENT_HEAT_J_KG * e_design + rho * CP_AIR * 0.25 * eq.vent_max_m_s * 10.0
    p[L.P_QHEAT] = eq.heat_sizing * size * heat_load
    p[L.P_QCREF] = rho * CP_AIR * eq.vent_max_m_s * 5.0 if gh else p[L.P_QCOOL]
    p[L.P_KP_T], p[L.P_KI_T] = _temperature_loop_gains(p[L.P_CTH], eq.dead_sens_s, eq.tau_sens_s)
    p[L.P_FF] = 1.0
    if gh:  # fog (pad-and-fan class) sized for fully open vents at the driest dew point
        w_dry = float(_w_from_e(_es_kpa(min(zone.t_dew_c)), pressure))
        w_day = float(_w_from_e(e_a[0], pressure))
        vent_load = rho * eq.vent_max_m_s * max(w_day - w_dry, 0.0)
        p[L.P_HCAP] = max(p[L.P_HCAP], size * vent_load)
    return derive_params(p)


def build_lanes(facilities: tuple[Facility, ...] | list[Facility], dt_s: float = DT_S) -> Lanes:
    """Parameter rows of every zone of ``facilities`` (seeded by each facility's seed)."""
    facs = tuple(facilities)
    rows, nominal, fac_idx, zone_idx = [], [], [], []
    for i, f in enumerate(facs):
        nom = facility_params(f)
        rng = np.random.default_rng(np.random.SeedSequence([f.seed, 0x20E5]))
        mult = np.exp(
            rng.standard_normal((f.num_zones, len(ZONE_SIGMA)))
            * np.array(list(ZONE_SIGMA.values()))
        )
        for z in range(f.num_zones):
            p = nom.copy()
            p[_ZONE_COLS] *= mult[z]
            p[L.P_FCAN] = 1.0 - np.exp(-0.7 * p[L.P_LAI])
            p[L.P_LON_H] = (nom[L.P_LON_H] + (z % 3)) % 24.0  # rooms staggered by 0-2 h
            if p[L.P_GH] == 0.0:
                p[L.P_QCREF] = p[L.P_QCOOL]
            rows.append(p)
            nominal.append(nom)
            fac_idx.append(i)
            zone_idx.append(z)
    params = derive_params(np.array(rows))
    dead_cols = [L.P_DEAD_S, L.P_DEAD_D, L.P_DEAD_V, L.P_DEAD_H]
    delays = np.rint(params[:, dead_cols] / dt_s).astype(np.int64)
    delays = np.ascontiguousarray(np.clip(delays, 0, NBUF - 1))
    return Lanes(
        params,
        np.array(nominal),
        delays,
        np.array(fac_idx, dtype=np.int64),
        np.array(zone_idx, dtype=np.int64),
        facs,
    )
