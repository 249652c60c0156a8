r"""Psychrometrics of moist air, vectorised numpy, SI units (kPa, degC, kg/kg).

Saturation vapour pressure over liquid water uses the Buck (1996) equation

.. math:: e_s(T) = 0.61121 \exp\big((18.678 - T/234.5)\, T / (257.14 + T)\big)\ \text{kPa}

(Buck, A. L., 1981, *J. Appl. Meteor.* 20, 1527-1532, updated coefficients of the 1996
Buck Research manual), which agrees with the ASHRAE Handbook Fundamentals (2017, ch. 1,
Hyland-Wexler) values to better than 0.05 % over 0-50 degC.  The same liquid-water branch
is used below 0 degC (supercooled water, the meteorological convention for dew point).

Humidity ratio, moist-air density, specific heat and enthalpy follow ASHRAE Handbook
Fundamentals (2017) ch. 1, eqs. 20, 11 and 30 (dry-air gas constant 287.042 J kg-1 K-1,
molecular-weight ratio 0.621945).  ``psychrolib`` (ASHRAE, SI) is the reference in the tests.

The underscore-prefixed kernels are plain arithmetic, valid for numpy arrays and scalars
and compiled by numba when the closed-loop kernel uses them; the public functions validate
their input and raise :class:`~hierfedcea.errors.ConfigError` naming a bad value.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim._jit import Real, jitable
from hierfedcea.sim.vecmath import exp

__all__ = [
    "LATENT_HEAT_J_KG",
    "STANDARD_PRESSURE_KPA",
    "dew_point_c",
    "humidity_ratio_from_vapor_pressure",
    "latent_heat_j_kg",
    "leaf_vpd_kpa",
    "moist_air_density_kg_m3",
    "moist_air_enthalpy_j_kg",
    "moist_air_specific_heat_j_kg_k",
    "relative_humidity_pct",
    "rh_from_vpd_pct",
    "saturation_vapor_pressure_kpa",
    "saturation_vapor_pressure_slope_kpa_k",
    "standard_pressure_kpa",
    "vapor_pressure_from_humidity_ratio_kpa",
    "vapor_pressure_kpa",
    "vpd_kpa",
]

#: Standard sea-level atmospheric pressure (kPa).
STANDARD_PRESSURE_KPA = 101.325
#: Latent heat of vaporisation used by the plant model (J kg-1), GreenLight's ``L``
#: (Vanthoor 2011).  A constant keeps the sensible/latent exchange exactly energy-conserving.
LATENT_HEAT_J_KG = 2.45e6
#: Ratio of the molecular weights of water vapour and dry air (ASHRAE 2017 ch. 1).
EPS_MW = 0.621945
_R_DRY_AIR = 287.042  # J kg-1 K-1
_CP_DRY_AIR = 1006.0  # J kg-1 K-1
_CP_VAPOR = 1860.0  # J kg-1 K-1
_H_FG0 = 2.501e6  # J kg-1, at 0 degC

FloatArray = NDArray[np.float64]


@jitable
def _es_kpa(t_c: Real) -> Real:
    """Saturation vapour pressure (kPa) at ``t_c`` (degC), Buck (1996)."""
    return 0.61121 * exp((18.678 - t_c * (1.0 / 234.5)) * (t_c / (257.14 + t_c)))


@jitable
def _es_slope_from_es(t_c: Real, es: Real) -> Real:
    """Slope d e_s / dT (kPa K-1) at ``t_c`` (degC) given ``es = _es_kpa(t_c)`` (no exp)."""
    inv_b = 1.0 / (257.14 + t_c)
    return es * inv_b * ((18.678 - t_c * (1.0 / 234.5)) * 257.14 * inv_b - t_c * (1.0 / 234.5))


@jitable
def _es_slope_kpa_k(t_c: Real) -> Real:
    """Slope d e_s / dT (kPa K-1) at ``t_c`` (degC), the exact derivative of :func:`_es_kpa`."""
    return _es_slope_from_es(t_c, _es_kpa(t_c))


@jitable
def _w_from_e(e_kpa: Real, p_kpa: Real) -> Real:
    """Humidity ratio (kg water per kg dry air) from vapour pressure and pressure (kPa)."""
    return EPS_MW * e_kpa / (p_kpa - e_kpa)


@jitable
def _e_from_w(w: Real, p_kpa: Real) -> Real:
    """Vapour pressure (kPa) from humidity ratio (kg/kg) and pressure (kPa)."""
    return p_kpa * w / (EPS_MW + w)


def _as_float(name: str, value: ArrayLike) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if np.any(bad):
        raise ConfigError(f"{name} must be finite. Found {arr[bad].ravel()[0]!r}")
    return arr


def _check_rh(rh_pct: ArrayLike) -> FloatArray:
    rh = _as_float("rh_pct", rh_pct)
    bad = (rh < 0.0) | (rh > 100.0)
    if np.any(bad):
        raise ConfigError(
            f"rh_pct is relative humidity in percent and must be in [0, 100]. "
            f"Found {rh[bad].ravel()[0]!r}"
        )
    return rh


def _check_positive(name: str, value: ArrayLike) -> FloatArray:
    arr = _as_float(name, value)
    bad = arr <= 0.0
    if np.any(bad):
        raise ConfigError(f"{name} must be > 0. Found {arr[bad].ravel()[0]!r}")
    return arr


def saturation_vapor_pressure_kpa(t_c: ArrayLike) -> FloatArray:
    """Saturation vapour pressure over liquid water.

    Parameters
    ----------
    t_c : array_like
        Temperature (degC).

    Returns
    -------
    numpy.ndarray
        Saturation vapour pressure e_s (kPa), same shape as ``t_c``.
    """
    return np.asarray(_es_kpa(_as_float("t_c", t_c)), dtype=np.float64)


def saturation_vapor_pressure_slope_kpa_k(t_c: ArrayLike) -> FloatArray:
    """Slope of the saturation curve d e_s / dT (kPa K-1) at temperature ``t_c`` (degC)."""
    return np.asarray(_es_slope_kpa_k(_as_float("t_c", t_c)), dtype=np.float64)


def vapor_pressure_kpa(t_c: ArrayLike, rh_pct: ArrayLike) -> FloatArray:
    """Actual vapour pressure e_a = e_s(T) RH / 100 (kPa) from T (degC) and RH (%, 0-100)."""
    rh = _check_rh(rh_pct)
    return np.asarray(_es_kpa(_as_float("t_c", t_c)) * rh / 100.0, dtype=np.float64)


def relative_humidity_pct(t_c: ArrayLike, e_kpa: ArrayLike) -> FloatArray:
    """Relative humidity (%) of air at T (degC) holding vapour pressure ``e_kpa`` (kPa).

    Values above saturation are returned as computed (> 100 %); callers that need a
    physical RH clip it.
    """
    e = _as_float("e_kpa", e_kpa)
    return np.asarray(100.0 * e / _es_kpa(_as_float("t_c", t_c)), dtype=np.float64)


def vpd_kpa(t_air_c: ArrayLike, rh_pct: ArrayLike) -> FloatArray:
    """Air vapour-pressure deficit VPD = e_s(T_air) (1 - RH/100).

    Parameters
    ----------
    t_air_c : array_like
        Air temperature (degC).
    rh_pct : array_like
        Relative humidity (%, 0-100).

    Returns
    -------
    numpy.ndarray
        VPD (kPa), broadcast shape of the inputs.

    Raises
    ------
    ConfigError
        If an RH value is outside [0, 100] or any input is not finite.
    """
    rh = _check_rh(rh_pct)
    return np.asarray(_es_kpa(_as_float("t_air_c", t_air_c)) * (1.0 - rh / 100.0))


def leaf_vpd_kpa(t_leaf_c: ArrayLike, t_air_c: ArrayLike, rh_pct: ArrayLike) -> FloatArray:
    """Leaf-to-air VPD = e_s(T_leaf) - e_a(T_air, RH) (kPa); T in degC, RH in % (0-100)."""
    e_a = vapor_pressure_kpa(t_air_c, rh_pct)
    return np.asarray(_es_kpa(_as_float("t_leaf_c", t_leaf_c)) - e_a, dtype=np.float64)


def rh_from_vpd_pct(t_air_c: ArrayLike, vpd: ArrayLike) -> FloatArray:
    """Relative humidity (%) that gives air VPD ``vpd`` (kPa, >= 0) at T (degC)."""
    v = _as_float("vpd", vpd)
    if np.any(v < 0.0):
        raise ConfigError(f"vpd must be >= 0 kPa. Found {v[v < 0.0].ravel()[0]!r}")
    rh = 100.0 * (1.0 - v / _es_kpa(_as_float("t_air_c", t_air_c)))
    if np.any(rh < 0.0):
        raise ConfigError(f"vpd exceeds the saturation pressure. Found {v.max()!r} kPa")
    return np.asarray(rh, dtype=np.float64)


def humidity_ratio_from_vapor_pressure(
    e_kpa: ArrayLike, p_kpa: ArrayLike = STANDARD_PRESSURE_KPA
) -> FloatArray:
    """Humidity ratio W = 0.621945 e / (p - e) (kg water per kg dry air), ASHRAE eq. 20.

    Parameters
    ----------
    e_kpa : array_like
        Vapour pressure (kPa), >= 0 and below ``p_kpa``.
    p_kpa : array_like, optional
        Total pressure (kPa), default 101.325.
    """
    e = _as_float("e_kpa", e_kpa)
    p = _check_positive("p_kpa", p_kpa)
    if np.any((e < 0.0) | (e >= p)):
        raise ConfigError(f"e_kpa must be in [0, p_kpa). Found {e.ravel()[0]!r}")
    return np.asarray(_w_from_e(e, p), dtype=np.float64)


def vapor_pressure_from_humidity_ratio_kpa(
    w: ArrayLike, p_kpa: ArrayLike = STANDARD_PRESSURE_KPA
) -> FloatArray:
    """Vapour pressure e = p W / (0.621945 + W) (kPa) of humidity ratio ``w`` (kg/kg, >= 0)."""
    ww = _as_float("w", w)
    if np.any(ww < 0.0):
        raise ConfigError(f"humidity ratio w must be >= 0. Found {ww[ww < 0].ravel()[0]!r}")
    return np.asarray(_e_from_w(ww, _check_positive("p_kpa", p_kpa)), dtype=np.float64)


def dew_point_c(e_kpa: ArrayLike) -> FloatArray:
    """Dew point (degC) of air with vapour pressure ``e_kpa`` (kPa, > 0).

    Inverts the Buck equation by Newton's method from a Magnus first guess (four steps;
    the residual is below 1e-12 kPa over -40..60 degC), so that
    ``dew_point_c(saturation_vapor_pressure_kpa(t)) == t`` to round-off.
    """
    e = _check_positive("e_kpa", e_kpa)
    ln = np.log(e / 0.61094)
    t = 243.04 * ln / (17.625 - ln)  # Magnus (Alduchov & Eskridge 1996) guess
    for _ in range(4):
        t = t - (_es_kpa(t) - e) / _es_slope_kpa_k(t)
    return np.asarray(t, dtype=np.float64)


def latent_heat_j_kg(t_c: ArrayLike) -> FloatArray:
    """Latent heat of vaporisation of water, 2.501e6 - 2361 T (J kg-1), T in degC.

    Linear fit valid over -20..50 degC (Rogers & Yau 1989, within 0.1 % of steam tables).
    The plant model uses the constant :data:`LATENT_HEAT_J_KG` instead.
    """
    return np.asarray(2.501e6 - 2361.0 * _as_float("t_c", t_c), dtype=np.float64)


def moist_air_density_kg_m3(
    t_c: ArrayLike, w: ArrayLike, p_kpa: ArrayLike = STANDARD_PRESSURE_KPA
) -> FloatArray:
    """Moist-air density (kg m-3) from T (degC), humidity ratio (kg/kg), pressure (kPa).

    ASHRAE (2017) ch. 1 eqs. 26 and 11: v = R_da T_K (1 + 1.607858 W) / p, rho = (1 + W) / v.
    """
    ww = _as_float("w", w)
    t_k = _as_float("t_c", t_c) + 273.15
    p_pa = _check_positive("p_kpa", p_kpa) * 1000.0
    v = _R_DRY_AIR * t_k * (1.0 + 1.607858 * ww) / p_pa
    return np.asarray((1.0 + ww) / v, dtype=np.float64)


def moist_air_specific_heat_j_kg_k(w: ArrayLike) -> FloatArray:
    """Specific heat of moist air per kg dry air, 1006 + 1860 W (J kg-1 K-1)."""
    return np.asarray(_CP_DRY_AIR + _CP_VAPOR * _as_float("w", w), dtype=np.float64)


def moist_air_enthalpy_j_kg(t_c: ArrayLike, w: ArrayLike) -> FloatArray:
    """Moist-air enthalpy h = 1006 T + W (2.501e6 + 1860 T) (J per kg dry air), ASHRAE eq. 30."""
    t = _as_float("t_c", t_c)
    return np.asarray(_CP_DRY_AIR * t + _as_float("w", w) * (_H_FG0 + _CP_VAPOR * t))


def standard_pressure_kpa(elevation_m: ArrayLike) -> FloatArray:
    """Standard-atmosphere pressure (kPa) at ``elevation_m`` (m), ASHRAE (2017) ch. 1 eq. 3."""
    z = _as_float("elevation_m", elevation_m)
    return np.asarray(STANDARD_PRESSURE_KPA * (1.0 - 2.25577e-5 * z) ** 5.2559)
