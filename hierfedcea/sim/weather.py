"""Stochastic weather for 8 US climate zones: temperature, dew point and solar irradiance.

The generator follows the classic parametric weather-generator design (Richardson 1981,
WGEN): a deterministic seasonal + diurnal mean plus a correlated stochastic anomaly.

* Seasonal means: monthly normals (mean air temperature, mean daily range, mean dew point,
  mean daily global horizontal irradiance) interpolated periodically-linearly between
  mid-month days.
* Diurnal temperature shape: ``cos(w (h - 15)) + 0.25 cos(2 w (h - 14))`` (``w = 2 pi / 24``,
  ``h`` solar hour), maximum at 14:30 and minimum at 05:00 as in the pvlib TMY files, with
  peak-to-peak ``DIURNAL_FRACTION`` (0.8) times the normal mean daily range: the mean of
  daily max - min exceeds the amplitude of the mean diurnal cycle because day-to-day
  weather adds to each day's range (the ratio is 0.75-0.85 in the three TMY files).
* Anomalies: hourly AR(1) processes with correlation time ``tau_anom_h`` (48 h) for air
  temperature and dew point (innovations correlated ``anom_corr``), daily AR(1) logit-normal
  clearness for clouds.  Every day's innovations come from that day's own seed, and the AR
  recursion starts ``BURN_IN_DAYS`` before the window, so a window's weather depends only
  on (zone, seed, day): windows are prefix-consistent and any start day costs the same.
* Solar: Spencer (1971) declination, hour angle from solar time, Haurwitz (1945) clear-sky
  GHI ``1098 cos z exp(-0.059 / cos z)`` W m-2, times the day's clearness index whose
  monthly mean is calibrated (Gauss-Hermite quadrature) to the GHI normal.

Normals (``ClimateZone`` fields) are rounded transcriptions of NOAA NCEI 1991-2020 U.S.
Climate Normals (monthly mean temperature, mean daily maximum minus minimum, mean dew point)
and of NREL NSRDB monthly mean daily GHI, for one representative city per IECC/ASHRAE 169
climate zone.  Greensboro NC (4A) and Sand Point AK (7) stand for their zones because pvlib
ships their TMY3 files (and Miami's TMY2); the tests compare the generator with them.
Time is local solar time; the clock of a simulation starts at 00:00 of ``start_day``
(day 0 = 1 January).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from hierfedcea.errors import ConfigError
from hierfedcea.sim.psychro import _es_kpa, _w_from_e, standard_pressure_kpa

__all__ = [
    "BURN_IN_DAYS",
    "CLIMATE_ZONES",
    "DIURNAL_FRACTION",
    "ClimateZone",
    "WeatherSeries",
    "clear_sky_ghi_w_m2",
    "cos_zenith",
    "solar_declination_rad",
    "weather_series",
]

FloatArray = NDArray[np.float64]
BURN_IN_DAYS = 12  # e-folding of the 48 h AR(1) six times over
DIURNAL_FRACTION = 0.8
_MID_MONTH_DOY = np.array([15.5, 45.0, 74.5, 105.0, 135.5, 166.0, 196.5, 227.5, 258.0, 288.5,
                           319.0, 349.5])  # fmt: skip
_CLOUD_PHI = 0.3  # lag-1 correlation of daily clearness anomalies
_DAY_SEED_OFFSET = 1_000_000


def _diurnal_shape(hour: FloatArray) -> FloatArray:
    w = 2.0 * np.pi / 24.0
    return np.asarray(np.cos(w * (hour - 15.0)) + 0.25 * np.cos(2.0 * w * (hour - 14.0)))


_H = _diurnal_shape(np.linspace(0.0, 24.0, 24001))
_DIURNAL_HALF_RANGE = float(_H.max() - _H.min()) / 2.0  # so the shape spans -1..1


@dataclass(frozen=True)
class ClimateZone:
    """Monthly climate normals of one representative site (12-tuples, January first).

    Attributes
    ----------
    code, city : str
        IECC climate-zone code (e.g. ``"4A"``) and site name.
    latitude_deg, elevation_m : float
        Site latitude (deg N) and elevation (m); elevation sets the pressure (kPa).
    t_mean_c, t_range_k, t_dew_c : tuple of float
        Monthly mean air temperature (degC), mean daily range (K), mean dew point (degC).
    ghi_kwh_m2_day : tuple of float
        Monthly mean daily global horizontal irradiation (kWh m-2 day-1).
    t_anom_std_k, dew_anom_std_k : float
        Standard deviation of the temperature and dew-point anomalies (K).
    anom_corr : float
        Correlation of temperature and dew-point anomalies (-).
    tau_anom_h : float
        Correlation time of the anomalies (h).
    cloud_logit_std : float
        Standard deviation of the logit of the daily clearness index (-).
    """

    code: str
    city: str
    latitude_deg: float
    elevation_m: float
    t_mean_c: tuple[float, ...]
    t_range_k: tuple[float, ...]
    t_dew_c: tuple[float, ...]
    ghi_kwh_m2_day: tuple[float, ...]
    t_anom_std_k: float
    dew_anom_std_k: float
    anom_corr: float = 0.8
    tau_anom_h: float = 48.0
    cloud_logit_std: float = 0.9

    def __post_init__(self) -> None:
        for name in ("t_mean_c", "t_range_k", "t_dew_c", "ghi_kwh_m2_day"):
            if len(getattr(self, name)) != 12:
                raise ConfigError(f"{name} needs 12 monthly values. Found {getattr(self, name)!r}")
        if not -66.0 <= self.latitude_deg <= 66.0:
            raise ConfigError(f"latitude_deg must be within the polar circles. Found "
                              f"{self.latitude_deg!r}")  # fmt: skip
        if min(self.t_range_k) < 0 or min(self.ghi_kwh_m2_day) < 0:
            raise ConfigError(f"ranges and irradiation must be >= 0 in zone {self.code!r}")
        if not (0.0 <= self.anom_corr <= 1.0 and self.tau_anom_h > 0 and self.t_anom_std_k >= 0):
            raise ConfigError(f"bad anomaly parameters in zone {self.code!r}")

    @property
    def pressure_kpa(self) -> float:
        """Standard-atmosphere pressure at the site (kPa)."""
        return float(standard_pressure_kpa(self.elevation_m))


def _zone(code: str, city: str, lat: float, elev: float, t: str, rng: str, dew: str, ghi: str,
          t_std: float, dew_std: float) -> ClimateZone:  # fmt: skip
    def vals(s: str) -> tuple[float, ...]:
        return tuple(float(x) for x in s.split())

    return ClimateZone(code, city, lat, elev, vals(t), vals(rng), vals(dew), vals(ghi), t_std,
                       dew_std)  # fmt: skip


#: The 8 climate zones of the fleet, keyed by IECC code.
CLIMATE_ZONES: dict[str, ClimateZone] = {
    z.code: z
    for z in (
        _zone("1A", "Miami FL", 25.8, 2.0,
              "20.1 21.1 22.4 24.3 26.4 28.1 28.8 29.0 28.3 26.7 24.0 21.6",
              "8.0 8.0 8.0 7.5 7.0 6.5 6.5 6.5 6.5 7.0 7.5 8.0",
              "14.5 14.5 15.5 16.5 19.5 22.0 22.5 23.0 22.5 20.5 17.5 15.5",
              "3.7 4.5 5.4 6.2 6.2 5.8 5.9 5.6 5.0 4.4 3.8 3.4", 2.2, 3.0),
        _zone("2B", "Phoenix AZ", 33.4, 337.0,
              "13.8 15.8 19.1 22.9 28.0 33.4 35.3 34.7 31.4 24.9 18.1 13.1",
              "12.0 12.5 13.0 14.0 14.0 14.0 12.0 11.5 12.5 13.0 12.5 12.0",
              "0.5 0.5 0.5 -0.5 0.0 2.5 12.5 14.0 10.5 4.5 1.5 0.5",
              "3.3 4.3 5.6 7.0 7.8 8.1 7.4 6.9 6.1 4.9 3.7 3.0", 2.5, 4.0),
        _zone("3A", "Atlanta GA", 33.6, 308.0,
              "7.1 9.2 13.1 17.3 21.7 25.6 27.2 26.8 23.8 18.1 12.2 8.2",
              "10.0 10.5 11.0 11.5 11.0 10.0 9.5 9.5 10.0 11.0 11.0 10.0",
              "-1.0 1.0 4.0 8.0 13.5 18.0 20.0 20.0 17.0 10.5 5.0 1.0",
              "2.7 3.5 4.6 5.7 6.1 6.2 6.0 5.6 4.8 4.0 3.0 2.5", 3.5, 4.0),
        _zone("4A", "Greensboro NC", 36.1, 273.0,
              "4.3 6.2 10.2 15.2 19.7 23.9 25.9 25.1 21.6 15.8 10.1 5.8",
              "10.5 11.0 11.5 12.0 11.0 10.5 10.0 10.0 10.5 11.5 11.5 10.5",
              "-3.0 -2.0 1.5 5.5 11.5 16.5 19.0 18.5 15.5 9.0 3.5 -1.0",
              "2.6 3.4 4.5 5.6 6.0 6.2 6.0 5.4 4.6 3.7 2.8 2.3", 4.0, 4.5),
        _zone("5B", "Denver CO", 39.8, 1609.0,
              "-0.2 0.3 4.8 8.7 14.0 19.9 23.5 22.4 17.7 10.5 4.1 -0.5",
              "14.5 14.5 14.5 14.5 14.5 16.0 16.5 16.0 16.0 15.5 14.5 14.0",
              "-11.0 -10.0 -8.0 -4.0 2.0 6.0 9.0 9.0 4.0 -2.0 -7.0 -10.0",
              "2.6 3.5 4.8 5.9 6.5 7.2 7.0 6.2 5.3 4.0 2.8 2.3", 4.5, 4.0),
        _zone("6A", "Minneapolis MN", 44.9, 256.0,
              "-9.1 -6.7 0.3 7.9 14.8 20.2 23.0 21.7 16.7 9.4 1.1 -6.3",
              "8.5 9.0 9.5 11.0 11.5 11.0 10.5 10.5 11.0 10.5 8.5 8.0",
              "-14.0 -12.0 -6.0 0.0 6.5 13.0 16.0 15.0 10.0 3.0 -4.0 -11.0",
              "1.9 2.9 4.0 5.0 5.9 6.4 6.5 5.5 4.2 2.8 1.8 1.5", 5.0, 5.0),
        _zone("7", "Sand Point AK", 55.3, 7.0,
              "-0.5 -1.0 0.0 2.0 5.0 8.5 11.0 12.0 9.5 5.0 2.0 0.0",
              "3.5 3.5 3.5 4.0 4.0 4.5 4.5 4.0 3.5 3.5 3.5 3.5",
              "-3.5 -4.0 -3.0 -1.0 2.0 5.5 8.5 9.5 6.5 2.0 -1.5 -3.0",
              "0.6 1.2 2.3 3.4 3.9 4.1 4.0 3.2 2.5 1.4 0.7 0.4", 2.5, 2.5),
        _zone("8", "Fairbanks AK", 64.8, 132.0,
              "-22.2 -19.2 -11.6 0.3 9.8 15.9 17.1 14.2 7.8 -3.0 -14.7 -19.9",
              "9.0 10.0 12.0 12.0 12.0 11.5 11.0 10.0 9.5 7.5 7.5 8.0",
              "-26.0 -24.0 -18.0 -8.0 -1.0 6.0 9.0 7.0 1.0 -7.0 -18.0 -24.0",
              "0.1 0.7 2.2 4.1 5.2 5.7 5.0 3.5 2.1 0.9 0.2 0.03", 6.0, 6.0),
    )
}  # fmt: skip


@dataclass(frozen=True)
class WeatherSeries:
    """Outdoor weather on a regular time grid.

    Attributes
    ----------
    t_s : numpy.ndarray
        Time since 00:00 (local solar time) of ``start_day`` (s).
    t_out_c, dew_point_c : numpy.ndarray
        Outdoor air temperature and dew point (degC).
    w_out : numpy.ndarray
        Outdoor humidity ratio (kg water per kg dry air).
    ghi_w_m2 : numpy.ndarray
        Global horizontal irradiance (W m-2).
    pressure_kpa : float
        Site pressure (kPa).
    start_day : int
        Day of the year of ``t_s = 0`` (0 = 1 January; the year repeats every 365 days).
    """

    t_s: FloatArray
    t_out_c: FloatArray
    dew_point_c: FloatArray
    w_out: FloatArray
    ghi_w_m2: FloatArray
    pressure_kpa: float
    start_day: int


def solar_declination_rad(day_of_year: NDArray[np.float64] | float) -> FloatArray:
    """Solar declination (rad), Spencer (1971); ``day_of_year`` 1..365 (fractional ok)."""
    g = 2.0 * np.pi * (np.asarray(day_of_year, dtype=np.float64) - 1.0) / 365.0
    return np.asarray(
        0.006918 - 0.399912 * np.cos(g) + 0.070257 * np.sin(g) - 0.006758 * np.cos(2 * g)
        + 0.000907 * np.sin(2 * g) - 0.002697 * np.cos(3 * g) + 0.00148 * np.sin(3 * g)
    )  # fmt: skip


def cos_zenith(latitude_deg: float, day_of_year: FloatArray | float,
               solar_hour: FloatArray | float) -> FloatArray:  # fmt: skip
    """Cosine of the solar zenith angle (-); solar hour 0-24 local solar time."""
    lat = np.deg2rad(latitude_deg)
    dec = solar_declination_rad(day_of_year)
    omega = np.deg2rad(15.0 * (np.asarray(solar_hour, dtype=np.float64) - 12.0))
    return np.asarray(np.sin(lat) * np.sin(dec) + np.cos(lat) * np.cos(dec) * np.cos(omega))


def clear_sky_ghi_w_m2(cosz: FloatArray | float) -> FloatArray:
    """Clear-sky GHI ``1098 cos z exp(-0.059 / cos z)`` (W m-2), 0 at night.

    Haurwitz (1945) as given by Reno et al. (2012, SAND2012-2389) and pvlib.
    """
    c = np.asarray(cosz, dtype=np.float64)
    safe = np.maximum(c, 1e-6)
    return np.asarray(np.where(c > 0.0, 1098.0 * safe * np.exp(-0.059 / safe), 0.0))


def _seasonal(monthly: NDArray[np.float64], doy: FloatArray) -> FloatArray:
    """Periodic linear interpolation of 12 mid-month values at day of year ``doy``."""
    return np.asarray(np.interp(doy, _MID_MONTH_DOY, monthly, period=365.0))


@functools.lru_cache(maxsize=64)
def _cloud_logit_means(zone: ClimateZone) -> FloatArray:
    """Per-month mean of the clearness logit so that E[clearness] * clear-sky = GHI normal."""
    hours = np.arange(0.0, 24.0, 1.0 / 12.0)
    clear_kwh = np.array(
        [clear_sky_ghi_w_m2(cos_zenith(zone.latitude_deg, d, hours)).mean() * 24.0 / 1000.0
         for d in _MID_MONTH_DOY]
    )  # fmt: skip
    target = np.clip(np.asarray(zone.ghi_kwh_m2_day) / np.maximum(clear_kwh, 1e-9), 0.03, 0.97)
    z, wts = np.polynomial.hermite_e.hermegauss(40)
    wts = wts / wts.sum()
    lo, hi = np.full(12, -12.0), np.full(12, 12.0)
    for _ in range(80):  # bisection on E[sigmoid(mu + s Z)] = target
        mid = 0.5 * (lo + hi)
        mean = (1.0 / (1.0 + np.exp(-(mid[:, None] + zone.cloud_logit_std * z)))) @ wts
        lo, hi = np.where(mean < target, mid, lo), np.where(mean < target, hi, mid)
    return np.asarray(0.5 * (lo + hi))


def _day_normals(seed: int, days: range) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Hourly T and dew innovations (n_days*24 each) and daily cloud innovations, per-day seeds."""
    t_eps, d_eps, c_eps = [], [], []
    for d in days:
        g = np.random.default_rng(np.random.SeedSequence([seed, d + _DAY_SEED_OFFSET]))
        z = g.standard_normal(49)
        t_eps.append(z[:24])
        d_eps.append(z[24:48])
        c_eps.append(z[48:])
    return np.concatenate(t_eps), np.concatenate(d_eps), np.concatenate(c_eps)


def _ar1(eps: FloatArray, phi: float) -> FloatArray:
    """Unit-variance AR(1) driven by ``eps`` from a zero initial state."""
    return np.asarray(lfilter([np.sqrt(1.0 - phi * phi)], [1.0, -phi], eps))


def weather_series(
    zone: str | ClimateZone,
    *,
    start_day: int,
    days: float,
    dt_s: float = 300.0,
    seed: int,
) -> WeatherSeries:
    """Generate outdoor weather for ``days`` from 00:00 solar time of ``start_day``.

    Parameters
    ----------
    zone : str or ClimateZone
        IECC climate-zone code (a key of :data:`CLIMATE_ZONES`) or a zone record.
    start_day : int
        First day (0 = 1 January), >= 0; years repeat every 365 days.
    days : float
        Length of the window (days), > 0.
    dt_s : float, optional
        Grid step (s), default 300.  The grid has ``ceil(days * 86400 / dt_s) + 1`` points.
    seed : int
        Seed of the weather realisation (>= 0).

    Returns
    -------
    WeatherSeries
    """
    z = _resolve_zone(zone)
    if not isinstance(start_day, int | np.integer) or start_day < 0:
        raise ConfigError(f"start_day must be an integer >= 0. Found {start_day!r}")
    if not np.isfinite(days) or days <= 0:
        raise ConfigError(f"days must be > 0. Found {days!r}")
    if not np.isfinite(dt_s) or dt_s <= 0:
        raise ConfigError(f"dt_s must be > 0. Found {dt_s!r}")
    n = int(np.ceil(days * 86400.0 / dt_s - 1e-9)) + 1
    t_s = np.arange(n, dtype=np.float64) * float(dt_s)
    day_abs = start_day + t_s / 86400.0
    doy = np.mod(day_abs, 365.0) + 1.0
    hour = np.mod(t_s / 3600.0, 24.0)

    first = start_day - BURN_IN_DAYS
    last = start_day + int(np.ceil(days)) + 1
    t_eps, d_eps, c_eps = _day_normals(seed, range(first, last))
    phi = float(np.exp(-1.0 / z.tau_anom_h))
    a_t = _ar1(t_eps, phi)
    a_d = z.anom_corr * a_t + np.sqrt(1.0 - z.anom_corr**2) * _ar1(d_eps, phi)
    t_hours = (day_abs - first) * 24.0
    grid_h = np.arange(a_t.size, dtype=np.float64)
    t_anom = z.t_anom_std_k * np.interp(t_hours, grid_h, a_t)
    d_anom = z.dew_anom_std_k * np.interp(t_hours, grid_h, a_d)
    cloud = _ar1(c_eps, _CLOUD_PHI)[np.floor(day_abs - first).astype(np.int64)]

    shape = _diurnal_shape(hour) / _DIURNAL_HALF_RANGE
    t_out = (
        _seasonal(np.asarray(z.t_mean_c), doy)
        + 0.5 * DIURNAL_FRACTION * _seasonal(np.asarray(z.t_range_k), doy) * shape
        + t_anom
    )
    dew = np.minimum(_seasonal(np.asarray(z.t_dew_c), doy) + d_anom, t_out - 0.2)
    logit = _seasonal(_cloud_logit_means(z), doy) + z.cloud_logit_std * cloud
    clearness = 1.0 / (1.0 + np.exp(-logit))
    ghi = clearness * clear_sky_ghi_w_m2(cos_zenith(z.latitude_deg, doy, hour))
    p = z.pressure_kpa
    return WeatherSeries(
        t_s=t_s,
        t_out_c=t_out,
        dew_point_c=dew,
        w_out=np.asarray(_w_from_e(_es_kpa(dew), p)),
        ghi_w_m2=ghi,
        pressure_kpa=p,
        start_day=int(start_day),
    )


def _resolve_zone(zone: str | ClimateZone) -> ClimateZone:
    if isinstance(zone, ClimateZone):
        return zone
    try:
        return CLIMATE_ZONES[zone]
    except (KeyError, TypeError):
        raise ConfigError(
            f"unknown climate zone {zone!r}; known: {sorted(CLIMATE_ZONES)}"
        ) from None
