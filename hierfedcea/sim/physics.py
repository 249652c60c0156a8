r"""Canopy transpiration, leaf temperature, schedules and equipment efficiency (shared kernels).

Transpiration is the Stanghellini (1987) model in the GreenLight form (Vanthoor et al.
2011, *Biosyst. Eng.* 110, eqs. 46-51; Katzin et al. 2020):

.. math::

    E = \frac{2 \rho c_p \mathrm{LAI}}{\lambda \gamma (r_b + r_s)} (e_s(T_\mathrm{leaf}) - e_a),
    \qquad r_s = r_{s,\min}\, f_R\, f_{CO_2}\, f_{VPD}

with ``r_b = 275 s m-1``, ``f_R = (R + 4.3) / (R + 0.54)`` (R: radiation above the canopy,
W m-2), ``f_CO2 = min(1.5, 1 + c3 (CO2 - 200)^2)`` and ``f_VPD = min(5.8, 1 + c4 VPD_leaf^2)``
(VPD in Pa), day/night coefficients ``c3 = 6.1e-7 / 1.1e-11 ppm-2``, ``c4 = 4.3e-6 /
5.2e-6 Pa-2`` (day when R > 5 W m-2).  ``f_VPD`` uses the previous step's leaf VPD (one
10-s step of stomatal lag).

Leaf temperature solves the canopy energy balance ``R_abs = H + lambda E`` with sensible
exchange ``H = (2 LAI alpha + h_R f_can)(T_leaf - T_air)`` (``alpha = 5 W m-2 K-1`` per
leaf side, GreenLight ``alfaLeafAir``; ``h_R = 6 W m-2 K-1`` long-wave exchange with
surfaces at air temperature) and ``e_s(T_leaf)`` linearised about ``T_air``:

.. math:: T_\mathrm{leaf} - T_\mathrm{air} =
    \frac{R_\mathrm{abs} - \rho c_p g_V \mathrm{VPD}_\mathrm{air} / \gamma}
         {\rho c_p (g_H + g_V s / \gamma)}

(Penman-Monteith's linearisation; ``g_V = 2 LAI / (r_b + r_s)``, ``g_H`` the sensible
conductance in m s-1, ``s`` the slope of the saturation curve, ``gamma = c_p p / (0.622
lambda)`` the psychrometric constant).  Under LEDs this puts leaves 0.3-1.5 K below air.
"""

from __future__ import annotations

import numpy as np

from hierfedcea.sim._jit import Real, jitable
from hierfedcea.sim.layout import (
    P_COP_C,
    P_COP_H,
    P_COP_SLOPE,
    P_FCAN,
    P_LAI,
    P_LON_H,
    P_P,
    P_PHOTO_H,
    P_RHO,
    P_RSMIN,
    P_T_DAY,
    P_T_NIGHT,
    P_VPD_DAY,
    P_VPD_NIGHT,
)
from hierfedcea.sim.psychro import LATENT_HEAT_J_KG

__all__ = [
    "ALPHA_LEAF",
    "CP_AIR",
    "R_B",
    "cop_cooling",
    "cop_heating",
    "psychrometric_constant_kpa_k",
    "schedule",
    "transpiration",
]

R_B = 275.0  # canopy boundary-layer resistance to vapour, s m-1 (GreenLight rB)
ALPHA_LEAF = 5.0  # convective heat exchange leaf-air per leaf side, W m-2 K-1
H_RAD = 6.0  # long-wave exchange coefficient canopy-surroundings, W m-2 K-1
CP_AIR = 1006.0  # J kg-1 K-1
_EPS = 0.621945


@jitable
def psychrometric_constant_kpa_k(p_kpa: Real) -> Real:
    """Psychrometric constant gamma = c_p p / (0.622 lambda) (kPa K-1) at pressure (kPa)."""
    return CP_AIR * p_kpa / (_EPS * LATENT_HEAT_J_KG)


@jitable
def transpiration(
    p: Real,
    t_air: Real,
    es: Real,
    slope: Real,
    e_a: Real,
    r_can: Real,
    r_abs: Real,
    co2: Real,
    leaf_vpd_prev: Real,
) -> tuple[Real, Real, Real]:
    """Canopy transpiration and leaf temperature.

    Parameters
    ----------
    p : array
        Lane parameters (``layout.PARAM_NAMES``).
    t_air : float or array
        Air temperature (degC).
    es, slope : float or array
        Saturation vapour pressure (kPa) and its slope (kPa K-1) at ``t_air``.
    e_a : float or array
        Air vapour pressure (kPa).
    r_can, r_abs : float or array
        Radiation above the canopy and radiation absorbed by the canopy (W m-2).
    co2 : float or array
        CO2 concentration (ppm).
    leaf_vpd_prev : float or array
        Leaf-to-air VPD of the previous step (kPa), for the stomatal VPD response.

    Returns
    -------
    tuple
        Transpiration (kg m-2 s-1), leaf temperature (degC), leaf-to-air VPD (kPa).
    """
    rho_cp = p[P_RHO] * CP_AIR
    gamma = psychrometric_constant_kpa_k(p[P_P])
    vpd_air = np.maximum(es - e_a, 0.0)
    day = 1.0 * (r_can > 5.0)
    c3 = day * 6.1e-7 + (1.0 - day) * 1.1e-11
    c4 = day * 4.3e-6 + (1.0 - day) * 5.2e-6
    f_r = (r_can + 4.3) / (r_can + 0.54)
    f_c = np.minimum(1.5, 1.0 + c3 * (co2 - 200.0) ** 2)
    lv_pa = 1000.0 * np.maximum(leaf_vpd_prev, 0.0)
    f_v = np.minimum(5.8, 1.0 + c4 * lv_pa * lv_pa)
    r_s = p[P_RSMIN] * f_r * f_c * f_v
    lai = p[P_LAI]
    g_v = 2.0 * lai / (R_B + r_s)
    g_h = (2.0 * lai * ALPHA_LEAF + H_RAD * p[P_FCAN]) / rho_cp
    d_t = (r_abs - rho_cp * g_v * vpd_air / gamma) / (rho_cp * (g_h + g_v * slope / gamma) + 1e-9)
    leaf_vpd = np.maximum(vpd_air + slope * d_t, 0.0)
    e = rho_cp * g_v * leaf_vpd / (gamma * LATENT_HEAT_J_KG)
    return e, t_air + d_t, leaf_vpd


@jitable
def schedule(p: Real, hour: Real) -> tuple[Real, Real, Real]:
    """Lights-on flag (1/0), VPD target (kPa) and temperature set point (degC) at a solar hour."""
    since = hour - p[P_LON_H]  # both in [0, 24)
    day = 1.0 * (since + 24.0 * (since < 0.0) < p[P_PHOTO_H])
    target = day * p[P_VPD_DAY] + (1.0 - day) * p[P_VPD_NIGHT]
    t_sp = day * p[P_T_DAY] + (1.0 - day) * p[P_T_NIGHT]
    return day, target, t_sp


@jitable
def cop_cooling(p: Real, t_out: Real) -> Real:
    """Cooling COP at outdoor temperature ``t_out`` (degC): rated at 35 degC, +slope per K below."""
    f = np.minimum(np.maximum(1.0 + p[P_COP_SLOPE] * (35.0 - t_out), 0.5), 1.6)
    return np.maximum(p[P_COP_C] * f, 0.1)


@jitable
def cop_heating(p: Real, t_out: Real) -> Real:
    """Heating COP (or fuel efficiency) at ``t_out`` (degC): rated at 7 degC, -slope per K below."""
    f = np.minimum(np.maximum(1.0 + p[P_COP_SLOPE] * (t_out - 7.0), 0.35), 1.5)
    return np.maximum(p[P_COP_H] * f, 0.1)
