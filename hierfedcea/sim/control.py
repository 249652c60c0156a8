"""The control system of a zone: the VPD cascade loop, the temperature loop, the MLP policy.

VPD loop (positional parallel PID, sample time dt = 10 s)::

    e  = VPD_target - VPD_f                          (VPD_f: measured VPD, 30-s first-order filter)
    u' = Kp e + Ki I - Kd D_f                        (D_f: dVPD_f/dt through a 60-s filter:
                                                      derivative on measurement, no set-point kick)
    u  = clip(u', -1, 1)                             (+: dehumidify / vent, -: humidify / fog)
    I += e dt + (u - u') dt / (Ki T_t)               (back-calculation anti-windup, tracking
                                                      time T_t = max(Kp / Ki, 10 dt))
    |Ki I| <= 1                                      (integrator clamp)

Gains come from the policy every ``gain_update_s`` (60 s) and are clipped to
``[0, GAIN_MAX]``; on a change of Ki the integrator is rescaled so that ``Ki I`` is kept
(bumpless gain scheduling).  At the first step the integrator starts at the steady-state
output ``u0`` estimated from the initial moisture balance.

Cascade: the VPD output shifts the temperature set point by ``bias_t * u`` (0.5 K indoors,
1.5 K in greenhouses: heating raises VPD).  The inner temperature loop is a fixed SIMC PI
on the heat-flow demand ``v`` (W m-2; integrating process 1 / c_th, tau_c = theta) with a
weather-compensated feed-forward (envelope loss at the measured outdoor temperature minus
the known lamp and solar heat), saturating at the heating capacity and the cooling
range: cooling capacity indoors, or in greenhouses the vents (``q_cool_ref`` = vents fully
open at 5 K indoor-outdoor difference).  Greenhouse humidity venting is closed off as the
air falls 1-2 K below its set point (in the spirit of GreenLight's ``ventCold`` rule):
``vent = min(1, 0.25 u+ * clip(2 + (T_meas - T_sp) / 1 K, 0, 1) + v- / q_cool_ref)``: humidity
venting is limited to a quarter of the vent area (growers' "maximum humidity vent" setting),
the rest is for cooling.
"""

from __future__ import annotations

import numpy as np

from hierfedcea.sim._jit import Real, jitable
from hierfedcea.sim.features import FEATURE_CENTER, FEATURE_SCALE, GAIN_CENTER, GAIN_MAX, GAIN_SCALE
from hierfedcea.sim.layout import (
    P_BIAS_T,
    P_FF,
    P_GENV,
    P_GH,
    P_INV_QCREF,
    P_ITLIM,
    P_ITTRACK,
    P_KI_T,
    P_KP_T,
    P_QCOOL,
    P_QCREF,
    P_QHEAT,
    S_DF,
    S_I,
    S_ILIM,
    S_IT,
    S_ITRACK,
    S_KD,
    S_KI,
    S_KP,
    S_MCO2,
    S_MPPFD,
    S_MRH,
    S_MT,
    S_MTL,
    S_U,
    S_U0,
    S_V,
    S_YF,
)
from hierfedcea.sim.vecmath import sigmoid

__all__ = [
    "HUMID_VENT",
    "KIND_CALLABLE",
    "KIND_FIXED",
    "KIND_MLP",
    "KIND_MLP_IA",
    "KIND_ORACLE",
    "commands",
    "features",
    "mlp_gains",
    "set_gains",
    "temperature_control",
    "temperature_feedforward",
    "vpd_control",
]

#: Policy kinds of the kernel; KIND_MLP_IA is the MLP whose feature 6 is the integral action
#: ``Ki I`` (``MLPPolicy(feature_mode="integral-action")``) instead of the integrator ``I``.
KIND_FIXED, KIND_MLP, KIND_ORACLE, KIND_CALLABLE, KIND_MLP_IA = 0, 1, 2, 3, 4
HUMID_VENT = 0.25  # fraction of the vent area the VPD loop may open in greenhouses
TRACK_DT = 10.0  # control period of the anti-windup tracking term (s), = plant.DT_S
_C0, _C1, _C2, _C3, _C4, _C5, _C6 = (float(c) for c in FEATURE_CENTER)
_S0, _S1, _S2, _S3, _S4, _S5, _S6 = (float(c) for c in FEATURE_SCALE)
_GC0, _GC1, _GC2 = (float(c) for c in GAIN_CENTER)
_GS0, _GS1, _GS2 = (float(c) for c in GAIN_SCALE)
_GM0, _GM1, _GM2 = (float(c) for c in GAIN_MAX)


@jitable
def features(s: Real, target: Real) -> tuple[Real, Real, Real, Real, Real, Real, Real]:
    """The 7 policy features (physical units) from a lane's measured state and VPD target."""
    return s[S_MT], s[S_MRH], s[S_MTL], s[S_MCO2], s[S_MPPFD], target - s[S_YF], s[S_I]


@jitable
def _hidden(w: Real, z: Real, j: int) -> Real:
    """Hidden unit ``j``: sigmoid(W1[j] . z + b1[j]) (straight-line: numba inlines it)."""
    r = 7 * j
    a = w[r] * z[0] + w[r + 1] * z[1] + w[r + 2] * z[2] + w[r + 3] * z[3] + w[r + 4] * z[4]
    return sigmoid(a + w[r + 5] * z[5] + w[r + 6] * z[6] + w[21 + j])


@jitable
def mlp_gains(
    w: Real, x0: Real, x1: Real, x2: Real, x3: Real, x4: Real, x5: Real, x6: Real
) -> tuple[Real, Real, Real]:
    """Paper eq. (1) on scaled features, gains unscaled to physical units.

    ``w`` holds the 36 parameters in paper order: W1 (3 x 7, row-major), b1 (3), W2
    (3 x 3, row-major), b2 (3).
    """
    z = (
        (x0 - _C0) / _S0, (x1 - _C1) / _S1, (x2 - _C2) / _S2, (x3 - _C3) / _S3,
        (x4 - _C4) / _S4, (x5 - _C5) / _S5, (x6 - _C6) / _S6,
    )  # fmt: skip
    h0, h1, h2 = _hidden(w, z, 0), _hidden(w, z, 1), _hidden(w, z, 2)
    y0 = w[24] * h0 + w[25] * h1 + w[26] * h2 + w[33]
    y1 = w[27] * h0 + w[28] * h1 + w[29] * h2 + w[34]
    y2 = w[30] * h0 + w[31] * h1 + w[32] * h2 + w[35]
    return y0 * _GS0 + _GC0, y1 * _GS1 + _GC1, y2 * _GS2 + _GC2


@jitable
def set_gains(s: Real, kp: Real, ki: Real, kd: Real, first: bool) -> None:
    """Install new gains (clipped to [0, GAIN_MAX]) with a bumpless integrator rescale."""
    kp = np.minimum(np.maximum(kp, 0.0), _GM0)
    ki = np.minimum(np.maximum(ki, 0.0), _GM1)
    kd = np.minimum(np.maximum(kd, 0.0), _GM2)
    on = 1.0 * (ki > 0.0)
    safe = np.maximum(ki, 1e-12)
    s[S_I] = s[S_I] * (on * s[S_KI] / safe + (1.0 - on))
    if first:
        s[S_I] = on * s[S_U0] / safe
    s[S_ILIM] = 1.0 / safe
    s[S_ITRACK] = on * TRACK_DT / np.maximum(np.maximum(kp, 10.0 * TRACK_DT * ki), 1e-12)
    s[S_KP] = kp
    s[S_KI] = ki
    s[S_KD] = kd


@jitable
def vpd_control(s: Real, target: Real, dt: float) -> Real:
    """One step of the VPD PID; updates the integrator; returns u in [-1, 1]."""
    e = target - s[S_YF]
    raw = s[S_KP] * e + s[S_KI] * s[S_I] - s[S_KD] * s[S_DF]
    u = np.minimum(np.maximum(raw, -1.0), 1.0)
    lim = s[S_ILIM]
    s[S_I] = np.minimum(np.maximum(s[S_I] + e * dt + (u - raw) * s[S_ITRACK], -lim), lim)
    s[S_U] = u
    return u


@jitable
def temperature_feedforward(
    p: Real, t_set: Real, known_w: Real, t_out: Real, vent_w_k: Real
) -> Real:
    """Feed-forward heat demand (W m-2): envelope and ventilation loss minus known gains.

    ``(G_env + rho c_p g_vent) (T_set - T_out) - known_w`` with ``G_env = UA + rho c_p
    g_leak``, ``g_vent`` the current vent flow (greenhouses; the vent position is measured)
    and ``known_w``
    the lamp heat plus (greenhouses) half the measured solar gain (the other half drives
    transpiration): the weather-compensated heating curve of greenhouse controllers.
    """
    return p[P_FF] * ((p[P_GENV] + vent_w_k) * (t_set - t_out) - known_w)


@jitable
def temperature_control(
    p: Real, s: Real, t_sp: Real, u: Real, known_w: Real, t_out: Real, vent_w_k: Real, dt: float
) -> Real:
    """One step of the inner temperature PI; returns the heat-flow demand v (W m-2, + heat)."""
    t_set = t_sp + p[P_BIAS_T] * u
    e = t_set - s[S_MT]
    ki = p[P_KI_T]
    hi = p[P_QHEAT]
    lo = p[P_QCREF]
    raw = p[P_KP_T] * e + ki * s[S_IT] + temperature_feedforward(p, t_set, known_w, t_out, vent_w_k)
    v = np.minimum(np.maximum(raw, -lo), hi)
    lim = p[P_ITLIM]
    s[S_IT] = np.minimum(np.maximum(s[S_IT] + e * dt + (v - raw) * p[P_ITTRACK], -lim), lim)
    s[S_V] = v
    return v


@jitable
def commands(p: Real, u: Real, v: Real, t_err: Real) -> tuple[Real, Real, Real, Real]:
    """Actuator commands: sensible heat (W m-2, + heating), dehumidifier, vent, humidifier (0-1).

    ``t_err`` is the measured temperature minus its set point (K), for the vent lock.
    """
    gh = p[P_GH]
    u_pos = np.maximum(u, 0.0)
    lock = np.minimum(np.maximum(2.0 + t_err, 0.0), 1.0)
    vent = gh * np.minimum(1.0, HUMID_VENT * u_pos * lock + np.maximum(-v, 0.0) * p[P_INV_QCREF])
    return np.maximum(v, -p[P_QCOOL]), (1.0 - gh) * u_pos, vent, np.maximum(-u, 0.0)
