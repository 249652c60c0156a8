"""The closed-loop step of a zone, written once, run vectorised (numpy) or per lane (numba).

Per 10-s step of every lane: weather and disturbance inputs (linear interpolation on a
5-min grid) -> schedule -> every ``upd`` steps new gains from the policy -> VPD PID and
temperature PI -> actuator commands through dead-time ring buffers and first-order lags
(exact zero-order-hold discretisation ``1 - exp(-dt / tau)``) -> plant ODEs (explicit Euler,
dt = 10 s against time constants of minutes to hours) with energy ledger and metrics ->
noisy measurements for the next step.

The plant, per m2 floor (``layout`` names)::

    c_th dT/dt = Q_sens + P_lamp + Q_solar + P_fan + Q_int + f_d (L D + P_dehum) + P_humid
                 - L (E + H - D_c) - UA (T - T_out) - rho c_p g (T - T_out)
    m_hum dw/dt = E - D + H + M_event - D_c - rho g (w - w_out)
    h dCO2/dt  = injection - uptake + respiration - g (CO2 - 420)

with transpiration E (:mod:`hierfedcea.sim.physics`), dehumidification D = y_d d_cap,
humidification H = y_h h_cap, surface condensation D_c above saturation, ventilation
g = g_leak + y_v vent_max + g_door.  Summing the first two equations (times L) gives the
zone's total energy balance; the ledger accumulates its terms separately and closes
exactly (tested).

The drivers in :mod:`hierfedcea.sim.drivers` (numba per lane, numpy over lanes) call these
same ``@jitable`` functions and the same xorshift64* noise, so they agree to round-off.
"""

from __future__ import annotations

import numpy as np

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim._jit import Real, jitable
from hierfedcea.sim.control import commands, features, temperature_control, vpd_control
from hierfedcea.sim.physics import CP_AIR, cop_cooling, cop_heating, transpiration
from hierfedcea.sim.plant import NBUF, SUN_PAR_PER_W
from hierfedcea.sim.psychro import (
    LATENT_HEAT_J_KG,
    _e_from_w,
    _es_kpa,
    _es_slope_from_es,
)

__all__ = [
    "SLOW_EVERY",
    "SOLAR_SENSIBLE",
    "accumulate",
    "actuate",
    "canopy_step",
    "control_step",
    "ledger_step",
    "measure",
    "measure_features",
    "overshoot_close",
    "overshoot_open",
    "overshoot_track",
    "plant_step",
    "power",
    "record",
    "sense",
    "sense_features",
    "target_changed",
]

_MUL = np.uint64(2685821657736338717)
_SH12, _SH25, _SH27 = np.uint64(12), np.uint64(25), np.uint64(27)
_SH16, _SH32, _SH48, _M16 = np.uint64(16), np.uint64(32), np.uint64(48), np.uint64(0xFFFF)
_INV16 = 1.0 / 65536.0
_HALF16 = 0.5 / 65536.0  # centres each 16-bit uniform: mean exactly 1/2
_SQRT3 = float(np.sqrt(3.0))
SOLAR_SENSIBLE = 0.5  # share of greenhouse solar gain credited by the heating feed-forward
SLOW_EVERY = 3  # canopy fluxes and COPs are recomputed every 3 steps (30 s)
BUF_MASK = NBUF - 1  # NBUF is a power of two: (k - d) & mask is k - d modulo NBUF


@jitable
def _normal(x: Real) -> tuple[Real, Real]:
    """Next xorshift64* state (Vigna 2016) and an approximately standard normal variate.

    The 64 output bits make four 16-bit uniforms whose centred sum times sqrt(3) has mean
    0 and variance 1 (Irwin-Hall, n = 4: bounded at +-3.46, kurtosis 2.7): ample for
    sensor noise and an order of magnitude cheaper than Box-Muller.
    """
    x = x ^ (x >> _SH12)
    x = x ^ (x << _SH25)
    x = x ^ (x >> _SH27)
    r = x * _MUL
    acc = (r & _M16) + ((r >> _SH16) & _M16) + ((r >> _SH32) & _M16) + (r >> _SH48)
    return x, (acc * _INV16 + 4.0 * _HALF16 - 2.0) * _SQRT3


@jitable
def actuate(p: Real, s: Real, q: Real, d: Real, v: Real, h: Real) -> None:
    """First-order lags of the four actuators, driven by their delayed commands.

    Exact zero-order-hold steps ``y += (1 - exp(-dt / tau)) (u - y)``.  Outputs decaying
    toward 0 are flushed to exactly 0 below 1e-9 of full scale: an idle actuator's
    geometric decay would otherwise end in denormal floats, which cost the CPU about a
    hundred cycles per operation.
    """
    y = s[L.S_QS] + p[L.P_A_S] * (q - s[L.S_QS])
    s[L.S_QS] = y * (np.abs(y) > 1e-6)  # W m-2
    y = s[L.S_YD] + p[L.P_A_D] * (d - s[L.S_YD])
    s[L.S_YD] = y * (y > 1e-9)
    y = s[L.S_YV] + p[L.P_A_V] * (v - s[L.S_YV])
    s[L.S_YV] = y * (y > 1e-9)
    y = s[L.S_YH] + p[L.P_A_H] * (h - s[L.S_YH])
    s[L.S_YH] = y * (y > 1e-9)


@jitable
def canopy_step(
    p: Real, s: Real, t_out: Real, ghi: Real, lamp: Real, day: Real, ev_v: Real, dt_slow: float
) -> None:
    """The slow part of the zone, every ``SLOW_EVERY`` steps (``dt_slow`` = 30 s).

    Transpiration, leaf temperature and PPFD (held until the next call: both balance
    equations use the same E, so the energy ledger still closes exactly), the COPs at the
    outdoor temperature, and the CO2 balance (explicit Euler over ``dt_slow``, against
    time constants of hours).
    """
    t = s[L.S_T]
    es = s[L.S_ES]
    sol = p[L.P_GH] * p[L.P_TAUCOV] * ghi
    ppfd = lamp * p[L.P_PPFD_LAMP] + sol * SUN_PAR_PER_W
    r_can = lamp * p[L.P_LAMP_RAD] + sol
    e, t_leaf, lvpd = transpiration(
        p,
        t,
        es,
        _es_slope_from_es(t, es),
        s[L.S_EA],
        r_can,
        r_can * p[L.P_FCAN],
        s[L.S_CO2],
        s[L.S_LVPD],
    )
    s[L.S_E] = e
    s[L.S_TL] = t_leaf
    s[L.S_LVPD] = lvpd
    s[L.S_PPFD] = ppfd
    s[L.S_COPC] = 1.0 / cop_cooling(p, t_out)
    s[L.S_COPH] = 1.0 / cop_heating(p, t_out)
    co2 = s[L.S_CO2]
    g = p[L.P_GLEAK] + s[L.S_YV] * p[L.P_VMAX] + ev_v
    inj = day * np.minimum(p[L.P_CO2_INJ], np.maximum(0.02 * (p[L.P_CO2_SP] - co2), 0.0))
    uptake = 1.2e-3 * ppfd * p[L.P_FCAN] * co2 / (co2 + 300.0)
    dco2 = (inj - uptake + 0.05 * p[L.P_FCAN] - g * (co2 - 420.0)) * p[L.P_INV_H]
    s[L.S_CO2] = np.maximum(co2 + dt_slow * dco2, 0.0)


@jitable
def power(p: Real, s: Real, lamp: Real) -> tuple[Real, Real, Real, Real, Real]:
    """Electric (or fuel) power of cooling, heating, dehumidifier, humidifier, lamps (W m-2)."""
    q_s = s[L.S_QS]
    p_cool = np.maximum(-q_s, 0.0) * s[L.S_COPC]
    p_heat = np.maximum(q_s, 0.0) * s[L.S_COPH]
    p_d = s[L.S_YD] * p[L.P_DCAP] * p[L.P_DEH_J_KG]
    p_h = s[L.S_YH] * p[L.P_HCAP] * p[L.P_HUM_J_KG]
    return p_cool, p_heat, p_d, p_h, lamp * p[L.P_LAMP_W]


@jitable
def accumulate(p: Real, s: Real, m: Real, lamp: Real, target: Real, t_sp: Real, dt: float) -> None:
    """Add this step to the metric accumulators (after the warm-up; before :func:`plant_step`).

    Uses the state at the start of the step, after the actuators moved and the canopy
    fluxes were updated: the VPD error, energy by end use, transpiration, leaf VPD,
    saturation of the VPD loop and the temperature error.
    """
    p_cool, p_heat, p_d, p_h, p_lamp = power(p, s, lamp)
    err = s[L.S_ES] - s[L.S_EA] - target
    m[L.M_N] += 1.0
    m[L.M_SE] += err
    m[L.M_SE2] += err * err
    m[L.M_SAE] += np.abs(err)
    m[L.M_INB] += 1.0 * (np.abs(err) <= p[L.P_VPD_TOL])
    m[L.M_E_COOL] += dt * p_cool
    m[L.M_E_HEAT] += dt * p_heat
    m[L.M_E_DEH] += dt * p_d
    m[L.M_E_HUM] += dt * p_h
    m[L.M_E_FAN] += dt * p[L.P_FAN]
    m[L.M_E_LIGHT] += dt * p_lamp
    m[L.M_TRANSP] += dt * s[L.S_E]
    m[L.M_LVPD] += s[L.S_LVPD]
    m[L.M_SAT] += 1.0 * (np.abs(s[L.S_U]) >= 1.0)
    t_err = s[L.S_T] - t_sp
    m[L.M_TERR2] += t_err * t_err


@jitable
def ledger_step(
    p: Real,
    s: Real,
    lg: Real,
    t_out: Real,
    w_out: Real,
    ghi: Real,
    ev_m: Real,
    ev_v: Real,
    lamp: Real,
    dt: float,
) -> None:
    """Add this step's energy flows (J m-2) to the ledger (before :func:`plant_step`).

    The same terms as the energy balance of :func:`plant_step`, from the same state.
    """
    t = s[L.S_T]
    lam = LATENT_HEAT_J_KG
    d = s[L.S_YD] * p[L.P_DCAP]
    g = p[L.P_GLEAK] + s[L.S_YV] * p[L.P_VMAX] + ev_v
    lg[L.L_LIGHT] += dt * lamp * p[L.P_LAMP_W]
    lg[L.L_SOLAR] += dt * p[L.P_GH] * p[L.P_TAUCOV] * ghi
    lg[L.L_HVAC] += dt * s[L.S_QS]
    lg[L.L_INT] += dt * (p[L.P_FAN] + p[L.P_QINT])
    lg[L.L_DEH] += dt * p[L.P_DEH_ROOM] * (lam * d + d * p[L.P_DEH_J_KG])
    lg[L.L_HUM] += dt * s[L.S_YH] * p[L.P_HCAP] * p[L.P_HUM_J_KG]
    lg[L.L_COND] -= dt * lam * d
    lg[L.L_ENV] -= dt * p[L.P_UA] * (t - t_out)
    lg[L.L_VSENS] -= dt * p[L.P_RHO] * CP_AIR * g * (t - t_out)
    lg[L.L_VLAT] -= dt * lam * p[L.P_RHO] * g * (s[L.S_W] - w_out)
    lg[L.L_EVT] += dt * lam * ev_m


@jitable
def plant_step(
    p: Real,
    s: Real,
    t_out: Real,
    w_out: Real,
    ghi: Real,
    ev_m: Real,
    ev_v: Real,
    lamp: Real,
    dt: float,
) -> None:
    """Advance the plant (air temperature and humidity) one explicit-Euler step.

    The canopy fluxes (transpiration E, leaf temperature) come from the last
    :func:`canopy_step` and are held between its calls (zero-order hold: both balance
    equations use the same E, so the energy ledger still closes exactly).  Stores the
    step's starting air VPD in ``s[S_VPD]``.
    """
    t = s[L.S_T]
    w = s[L.S_W]
    lam = LATENT_HEAT_J_KG
    es = s[L.S_ES]
    e_a = s[L.S_EA]
    e = s[L.S_E]
    d = s[L.S_YD] * p[L.P_DCAP]
    h = s[L.S_YH] * p[L.P_HCAP]
    g = p[L.P_GLEAK] + s[L.S_YV] * p[L.P_VMAX] + ev_v
    d_c = p[L.P_DC] * np.maximum(e_a - es, 0.0)  # surface condensation above saturation
    sol = p[L.P_GH] * p[L.P_TAUCOV] * ghi
    gains = s[L.S_QS] + lamp * p[L.P_LAMP_W] + sol + p[L.P_FAN] + p[L.P_QINT]
    room = p[L.P_DEH_ROOM] * (lam * d + d * p[L.P_DEH_J_KG]) + h * p[L.P_HUM_J_KG]
    loss = lam * (e + h - d_c) + (p[L.P_UA] + p[L.P_RHO] * CP_AIR * g) * (t - t_out)
    dw = (e - d + h + ev_m - d_c - p[L.P_RHO] * g * (w - w_out)) * p[L.P_INV_MH]
    s[L.S_VPD] = es - e_a
    t_new = t + dt * (gains + room - loss) * p[L.P_INV_CTH]
    w_new = np.maximum(w + dt * dw, 1e-5)
    s[L.S_T] = t_new
    s[L.S_ES] = _es_kpa(t_new)
    s[L.S_W] = w_new
    s[L.S_EA] = _e_from_w(w_new, p[L.P_P])


@jitable
def target_changed(s: Real, target: Real) -> Real:
    """1 where the VPD target differs from the last step's (a set-point step), else 0."""
    return 1.0 * (np.abs(target - s[L.S_TGT]) > 1e-9)


@jitable
def overshoot_close(m: Real, s: Real, closing: Real) -> None:
    """Add ``100 peak / |step|`` of the windows that close now (``closing`` = 1) to the sum."""
    m[L.M_OS_SUM] += closing * 100.0 * s[L.S_OS_PEAK] / np.maximum(s[L.S_OS_MAG], 1e-9)
    m[L.M_OS_N] += closing


@jitable
def overshoot_open(s: Real, target: Real, changed: Real, count: float, os_window: float) -> None:
    """Open a window (after the warm-up) where the VPD target just ``changed`` (= 1)."""
    dtg = target - s[L.S_TGT]
    keep = 1.0 - changed
    s[L.S_OS_DIR] = changed * np.sign(dtg) + keep * s[L.S_OS_DIR]
    s[L.S_OS_MAG] = changed * np.abs(dtg) + keep * s[L.S_OS_MAG]
    s[L.S_OS_PEAK] = keep * s[L.S_OS_PEAK]
    s[L.S_OS_LEFT] = changed * count * os_window + keep * s[L.S_OS_LEFT]
    s[L.S_TGT] = changed * target + keep * s[L.S_TGT]


@jitable
def overshoot_track(s: Real, target: Real) -> Real:
    """Advance open windows one step: running peak of sign(step) (VPD - target), floored at 0.

    Returns 1 where a window closes at this step (its last step), else 0.
    """
    live = 1.0 * (s[L.S_OS_LEFT] > 0.0)
    s[L.S_OS_PEAK] = np.maximum(s[L.S_OS_PEAK], live * s[L.S_OS_DIR] * (s[L.S_VPD] - target))
    s[L.S_OS_LEFT] = s[L.S_OS_LEFT] - live
    return live * (s[L.S_OS_LEFT] <= 0.0)


@jitable
def measure(p: Real, s: Real, n1: Real, n2: Real, dt: float) -> None:
    """Noisy T and RH sensors, measured VPD through the 30-s filter and the derivative filter.

    The controller's e_s(T_meas) is evaluated by first-order expansion about the true T
    (the noise is 0.1 K: the neglected term is below 1e-4 kPa).
    """
    t = s[L.S_T]
    es = s[L.S_ES]
    rh = np.minimum(100.0 * s[L.S_EA] / es, 100.0)
    dtm = p[L.P_SIG_T] * n1
    mrh = np.minimum(np.maximum(rh + p[L.P_SIG_RH] * n2, 0.0), 100.0)
    vm = (es + _es_slope_from_es(t, es) * dtm) * (1.0 - 0.01 * mrh)
    prev = s[L.S_YF]
    yf = prev + p[L.P_A_MEAS] * (vm - prev)
    s[L.S_DF] = s[L.S_DF] + p[L.P_A_DERIV] * ((yf - prev) * (1.0 / dt) - s[L.S_DF])
    s[L.S_YF] = yf
    s[L.S_MT] = t + dtm
    s[L.S_MRH] = mrh


@jitable
def measure_features(p: Real, s: Real, n3: Real, n4: Real, n5: Real) -> None:
    """Noisy leaf-temperature (IR), CO2 and PPFD sensors (read before each gain update)."""
    s[L.S_MTL] = s[L.S_TL] + p[L.P_SIG_TL] * n3
    s[L.S_MCO2] = np.maximum(s[L.S_CO2] + p[L.P_SIG_CO2] * n4, 0.0)
    s[L.S_MPPFD] = np.maximum(s[L.S_PPFD] * (1.0 + p[L.P_SIG_PPFD] * n5), 0.0)


@jitable
def record(row: Real, p: Real, s: Real, t_s: float, target: Real, t_out: Real, lamp: Real) -> None:
    """Write one trace sample (``layout.TRACE_NAMES``) of a lane's state at time ``t_s``.

    ``lamp`` and ``t_out`` are the step's inputs; powers and transpiration are those of the
    step that just ended (actuator outputs and COPs do not change in :func:`plant_step`).
    The features are the controller's latest readings (T and RH of this step, leaf-T, CO2
    and PPFD of the last gain update): recording reads state and writes only ``row``.
    """
    t = s[L.S_T]
    es = s[L.S_ES]
    e_a = s[L.S_EA]
    x = features(s, target)
    p_cool, p_heat, p_d, p_h, p_lamp = power(p, s, lamp)
    row[L.T_TS] = t_s
    row[L.T_T] = t
    row[L.T_RH] = np.minimum(100.0 * e_a / es, 100.0)
    row[L.T_VPD] = es - e_a
    row[L.T_TGT] = target
    row[L.T_TL] = s[L.S_TL]
    row[L.T_CO2] = s[L.S_CO2]
    row[L.T_PPFD] = s[L.S_PPFD]
    row[L.T_U] = s[L.S_U]
    row[L.T_V] = s[L.S_V]
    row[L.T_QS] = s[L.S_QS]
    row[L.T_YD] = s[L.S_YD]
    row[L.T_YV] = s[L.S_YV]
    row[L.T_YH] = s[L.S_YH]
    row[L.T_E] = s[L.S_E]
    row[L.T_PHVAC] = p_cool + p_heat + p_d + p_h + p[L.P_FAN]
    row[L.T_PLIGHT] = p_lamp
    row[L.T_TOUT] = t_out
    row[L.T_KP] = s[L.S_KP]
    row[L.T_KI] = s[L.S_KI]
    row[L.T_KD] = s[L.S_KD]
    row[L.T_X0] = x[0]
    row[L.T_X1] = x[1]
    row[L.T_X2] = x[2]
    row[L.T_X3] = x[3]
    row[L.T_X4] = x[4]
    row[L.T_X5] = x[5]
    row[L.T_X6] = x[6]
    row[L.T_XT0] = t
    row[L.T_XT1] = row[L.T_RH]
    row[L.T_XT2] = s[L.S_TL]
    row[L.T_XT3] = s[L.S_CO2]
    row[L.T_XT4] = s[L.S_PPFD]
    row[L.T_XT5] = target - row[L.T_VPD]
    row[L.T_XT6] = s[L.S_I]
    row[L.T_W] = s[L.S_W]


@jitable
def control_step(
    p: Real, s: Real, target: Real, t_sp: Real, lamp: Real, ghi: Real, t_out: Real, dt: float
) -> tuple[Real, Real, Real, Real, Real]:
    """VPD PID and temperature PI; returns u and the four actuator commands."""
    u = vpd_control(s, target, dt)
    known = lamp * p[L.P_LAMP_W] + SOLAR_SENSIBLE * p[L.P_GH] * p[L.P_TAUCOV] * ghi
    vent_w_k = p[L.P_RHO] * CP_AIR * p[L.P_VMAX] * s[L.S_YV]
    v = temperature_control(p, s, t_sp, u, known, t_out, vent_w_k, dt)
    q, d, vent, h = commands(p, u, v, s[L.S_MT] - t_sp)
    return u, q, d, vent, h


@jitable
def sense(p: Real, s: Real, x: Real, dt: float) -> Real:
    """Read the T and RH sensors for the next step; returns the new RNG state ``x``."""
    x, n1 = _normal(x)
    x, n2 = _normal(x)
    measure(p, s, n1, n2, dt)
    return x


@jitable
def sense_features(p: Real, s: Real, x: Real) -> Real:
    """Read the leaf-T, CO2 and PPFD sensors (after :func:`sense`, before each gain update).

    Not on trace samples: a trace records the readings the controller last took (the
    leaf-T, CO2 and PPFD of the last gain update), so tracing draws no noise and a traced
    run equals an untraced one.

    Returns the new RNG state ``x``.
    """
    x, n3 = _normal(x)
    x, n4 = _normal(x)
    x, n5 = _normal(x)
    measure_features(p, s, n3, n4, n5)
    return x
