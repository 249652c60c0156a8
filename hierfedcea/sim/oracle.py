r"""The oracle: target PID gains of paper eq. (2) by SIMC on the local VPD-loop model.

At an operating point x = [T_air, RH, T_leaf, CO2, PPFD, e_VPD, int e_VPD] of a facility
(its *nominal* parameters: the oracle does not know the per-zone perturbations), the VPD
loop is linearised as

    u  ->  actuator FOPDT (gain cap, lag tau_a, dead time theta_a)
       ->  humidity balance  m_hum dw/dt = -cap u - G_loss (w - w*)
       ->  VPD = e_s(T) - e_a(w)

(the vent's humidity removal uses the annual mean outdoor dew point; half its cooling at the
annual mean outdoor temperature counts, the heating feed-forward offsetting the rest after
the pipes' lag), with the moisture-loss conductance ``G_loss = -dE/dw + rho g_leak``
(kg m-2 s-1 per kg/kg):
the transpiration derivative comes analytically from :mod:`hierfedcea.sim.physics`
(leaf-temperature feedback and the stomatal VPD response included).  Hence the process

.. math:: G(s) = \frac{K e^{-\theta s}}{(\tau_1 s + 1)(\tau_2 s + 1)},\quad
    K = \frac{cap\, de_a/dw}{G_\mathrm{loss}} + b_T s_{e_s},\quad
    \tau_h = \frac{m_\mathrm{hum}}{G_\mathrm{loss}}

``tau1 = max(tau_h, tau_a)``, ``tau2 = min(tau_h, tau_a)``, ``theta = theta_a + tau_meas +
dt / 2`` (measurement filter and sampling by the half rule), and ``b_T s`` the static gain of
the cascade's temperature shift.  ``cap`` is the dehumidifier (or, in greenhouses, the vent
with the design outdoor humidity) or the humidifier, blended by ``0.5 (1 + tanh(I / 20
kPa s))``: the sign of the PID integrator tells which actuator is working.

SIMC (Skogestad 2003, *J. Process Control* 13, 291-309) for SOPDT processes, with the
closed-loop time constant ``tau_c = f theta`` set by the crop's tolerance
(``f = 1 + 5 (tol - 0.1 kPa)``: tight cannabis flower 1.0, tol 0.2 crops 1.5)::

    Kc = tau1 / (K (tau_c + theta)),  tau_I = min(tau1, 4 (tau_c + theta)),  tau_D = tau2

converted from series to parallel form: ``Kp = Kc (1 + tau_D / tau_I)``, ``Ki = Kc / tau_I``,
``Kd = Kc tau_D``.  The closed-loop tests show these gains beat x0.5 and x2 scalings of
themselves and the commissioning default on most facilities.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim._jit import Real, jitable
from hierfedcea.sim.control import HUMID_VENT
from hierfedcea.sim.features import check_features
from hierfedcea.sim.fleet import Facility, make_facility
from hierfedcea.sim.physics import ALPHA_LEAF, CP_AIR, H_RAD, R_B, psychrometric_constant_kpa_k
from hierfedcea.sim.plant import DT_S, facility_params
from hierfedcea.sim.psychro import EPS_MW, LATENT_HEAT_J_KG, _es_kpa, _es_slope_from_es, _w_from_e
from hierfedcea.sim.vecmath import tanh

__all__ = ["OraclePolicy", "commissioning_gains", "oracle_gains", "oracle_policy"]

FloatArray = NDArray[np.float64]
_I_BLEND = 20.0  # kPa s


@jitable
def oracle_gains(
    p: Real, x0: Real, x1: Real, x2: Real, x3: Real, x4: Real, x5: Real, x6: Real, dt: float
) -> tuple[Real, Real, Real]:
    """SIMC PID gains (Kp kPa-1, Ki kPa-1 s-1, Kd s kPa-1) at features x0..x6 for params ``p``."""
    pk = p[L.P_P]
    rh = np.minimum(np.maximum(x1, 0.0), 100.0)
    es = _es_kpa(x0)
    slope = _es_slope_from_es(x0, es)
    e_a = es * rh * 0.01
    w = _w_from_e(e_a, pk)
    rho = p[L.P_RHO]
    rho_cp = rho * CP_AIR
    gamma = psychrometric_constant_kpa_k(pk)
    # transpiration sensitivity dE/de_a (leaf-temperature feedback and stomatal VPD response)
    r_can = np.maximum(x4, 0.0) * p[L.P_RCAN_PPFD]
    lvpd = np.maximum(_es_kpa(x2) - e_a, 0.0)
    day = 1.0 * (r_can > 5.0)
    c3 = day * 6.1e-7 + (1.0 - day) * 1.1e-11
    c4 = day * 4.3e-6 + (1.0 - day) * 5.2e-6
    base = (
        p[L.P_RSMIN]
        * (r_can + 4.3)
        / (r_can + 0.54)
        * np.minimum(1.5, 1.0 + c3 * (x3 - 200.0) ** 2)
    )
    f_raw = 1.0 + c4 * 1e6 * lvpd * lvpd
    free = 1.0 * (f_raw < 5.8)
    inv_r = 1.0 / (R_B + base * np.minimum(f_raw, 5.8))
    lai = p[L.P_LAI]
    g_v = 2.0 * lai * inv_r
    g_h = (2.0 * lai * ALPHA_LEAF + H_RAD * p[L.P_FCAN]) / rho_cp
    dlv_dea = -g_h / (g_h + g_v * slope / gamma + 1e-12)
    dgv_dlv = -2.0 * lai * base * free * 2.0 * c4 * 1e6 * lvpd * inv_r * inv_r
    de_dea = rho_cp / (gamma * LATENT_HEAT_J_KG) * (g_v + lvpd * dgv_dlv) * dlv_dea
    dea_dw = pk * EPS_MW / (EPS_MW + w) ** 2
    leak = rho * p[L.P_GLEAK]
    loss = np.maximum(-de_dea * dea_dw + leak, 0.3 * leak)
    tau_h = p[L.P_MH] / loss
    # initial slope of VPD per unit u (kPa s-1): moisture + heat of the actuator + cascade
    wd = 0.5 * (1.0 + tanh(x6 * (1.0 / _I_BLEND)))
    gh = p[L.P_GH]
    g_vent = HUMID_VENT * p[L.P_VMAX]  # humidity venting, greenhouses (0 indoors)
    cap_d = p[L.P_DCAP] + g_vent * rho * np.maximum(w - p[L.P_WOUT_NOM], 0.0)
    heat_d = p[L.P_DEH_ROOM] * p[L.P_DCAP] * (
        LATENT_HEAT_J_KG + p[L.P_DEH_J_KG]
    ) - 0.5 * g_vent * rho_cp * np.maximum(x0 - p[L.P_TOUT_NOM], 0.0)
    heat_h = LATENT_HEAT_J_KG * p[L.P_HCAP]
    theta_t = p[L.P_DEAD_S] + p[L.P_TAU_S] + 0.5 * dt
    k_slope = (
        (wd * cap_d + (1.0 - wd) * p[L.P_HCAP]) * dea_dw * p[L.P_INV_MH]
        + slope * (wd * heat_d + (1.0 - wd) * heat_h) * p[L.P_INV_CTH]
        + p[L.P_BIAS_T] * slope / (2.0 * theta_t)
    )
    k = np.maximum(k_slope, 1e-5) * tau_h
    tau_a = wd * ((1.0 - gh) * p[L.P_TAU_D] + gh * p[L.P_TAU_V]) + (1.0 - wd) * p[L.P_TAU_H]
    theta = (
        wd * ((1.0 - gh) * p[L.P_DEAD_D] + gh * p[L.P_DEAD_V])
        + (1.0 - wd) * p[L.P_DEAD_H]
        + p[L.P_TAU_M]
        + 0.5 * dt
    )
    tau1 = np.maximum(tau_h, tau_a)
    tau2 = np.minimum(tau_h, tau_a)
    tc_theta = p[L.P_TAUC_F] * theta + theta
    kc = tau1 / (k * tc_theta)
    inv_ti = 1.0 / np.minimum(tau1, 4.0 * tc_theta)
    return kc * (1.0 + tau2 * inv_ti), kc * inv_ti, kc * tau2


@dataclasses.dataclass(frozen=True)
class OraclePolicy:
    """The oracle of one facility as a policy: ``policy(X (n, 7)) -> gains (n, 3)``."""

    facility: Facility
    dt_s: float = DT_S

    @property
    def params(self) -> FloatArray:
        """The facility's nominal parameter row (what the oracle knows)."""
        return facility_params(self.facility)

    def __call__(self, x: ArrayLike) -> FloatArray:
        """Oracle gains [Kp, Ki, Kd] (physical units) at the operating points ``x``."""
        arr = check_features(x)
        c = arr.T
        g = oracle_gains(self.params, c[0], c[1], c[2], c[3], c[4], c[5], c[6], self.dt_s)
        return np.stack([np.asarray(v, dtype=np.float64) for v in g], axis=1)


def oracle_policy(facility: Facility) -> OraclePolicy:
    """The oracle policy of ``facility`` (target gains of paper eq. 2)."""
    if not isinstance(facility, Facility):
        raise TypeError(f"oracle_policy needs a Facility. Found {type(facility).__name__}")
    return OraclePolicy(facility)


def commissioning_gains(facility: Facility) -> tuple[float, float, float]:
    """Fixed commissioning-default gains of ``facility``'s equipment profile.

    A vendor tunes a PI (no derivative) once per equipment profile for a reference room
    (lettuce, climate zone 4A, nominal size) at its day operating point, with a relaxed
    ``tau_c = 3 theta``; the default knows neither the crop nor the climate it will serve.
    """
    ref = make_facility("lettuce", "4A", facility.equipment, seed=0)
    p = facility_params(ref)
    p[L.P_TAUC_F] = 3.0
    crop = ref.crop_params
    t = crop.t_day_c
    rh = 100.0 * (1.0 - crop.vpd_day_kpa / float(_es_kpa(t)))
    kp, ki, kd = (
        float(g)
        for g in oracle_gains(
            p, t, rh, t - 0.5, crop.co2_day_ppm, p[L.P_PPFD_LAMP], 0.0, 100.0, DT_S
        )
    )
    # series Kc from parallel (Kp, Ki, Kd): Kp = Kc (1 + r), Kd Ki = Kc^2 r, r = tau_D / tau_I <= 1
    kc = 0.5 * (kp + np.sqrt(max(kp * kp - 4.0 * kd * ki, 0.0)))
    return kc, ki, 0.0
