"""Weather generator: solar geometry against pvlib, statistics against pvlib's real TMY files."""

from __future__ import annotations

import os

import numpy as np
import pandas as pd
import pvlib
import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim import weather as wx

TMY_DIR = os.path.join(os.path.dirname(pvlib.__file__), "data")


def test_declination_and_zenith_match_pvlib_analytical() -> None:
    doy = np.arange(1, 366, dtype=float)
    np.testing.assert_allclose(
        wx.solar_declination_rad(doy), pvlib.solarposition.declination_spencer71(doy), atol=1e-12
    )
    hours = np.linspace(0.0, 24.0, 97)
    for lat in (25.8, 36.1, 64.8):
        for d in (15.0, 172.0, 300.0):
            ref = pvlib.solarposition.solar_zenith_analytical(
                np.deg2rad(lat),
                np.deg2rad(15.0 * (hours - 12.0)),
                pvlib.solarposition.declination_spencer71(d),
            )
            np.testing.assert_allclose(wx.cos_zenith(lat, d, hours), np.cos(ref), atol=1e-12)


def test_zenith_agrees_with_nrel_spa_in_solar_time() -> None:
    # Miami, every 20 minutes of 2001; SPA (Reda & Andreas 2004) is the reference, our
    # geometry runs on local solar time (longitude and equation of time removed).
    lat, lon = 25.8, -80.27
    times = pd.date_range("2001-01-01", "2001-12-31 23:40", freq="20min", tz="UTC")
    spa = pvlib.solarposition.get_solarposition(times, lat, lon, method="nrel_numpy")
    doy = times.day_of_year.to_numpy(dtype=float)
    eot_min = pvlib.solarposition.equation_of_time_spencer71(doy)
    solar_hour = np.mod(times.hour + times.minute / 60.0 + lon / 15.0 + eot_min / 60.0, 24.0)
    ours = np.rad2deg(np.arccos(wx.cos_zenith(lat, doy, solar_hour)))
    assert np.max(np.abs(ours - spa["zenith"].to_numpy())) < 0.6  # degrees


def test_clear_sky_is_haurwitz_as_in_pvlib() -> None:
    zen = np.linspace(0.0, 89.0, 90)
    ref = pvlib.clearsky.haurwitz(pd.Series(zen))["ghi"].to_numpy()
    np.testing.assert_allclose(wx.clear_sky_ghi_w_m2(np.cos(np.deg2rad(zen))), ref, rtol=1e-9)
    assert wx.clear_sky_ghi_w_m2(-0.2) == 0.0


def _tmy(name: str) -> pd.DataFrame:
    path = os.path.join(TMY_DIR, name)
    if name.endswith(".tm2"):
        raw, _ = pvlib.iotools.read_tmy2(path)
        return pd.DataFrame(
            {"temp_air": raw.DryBulb / 10.0, "temp_dew": raw.DewPoint / 10.0, "ghi": raw.GHI},
            index=raw.index,
        )
    df, _ = pvlib.iotools.read_tmy3(path, map_variables=True, coerce_year=1990)
    return df


def _monthly(values: np.ndarray, month: np.ndarray) -> np.ndarray:
    return np.array([values[month == m].mean() for m in range(1, 13)])


@pytest.mark.parametrize(
    ("zone", "tmy_file"), [("1A", "12839.tm2"), ("4A", "723170TYA.CSV"), ("7", "703165TY.csv")]
)
def test_generator_statistics_match_real_tmy(zone: str, tmy_file: str) -> None:
    """Ten generated years against one typical meteorological year of the same site.

    Tolerances are those of comparing 30-year normals with a TMY, whose months are single
    historical months (their monthly-mean anomalies reach 2-4 K; TMY2 Miami is 1961-1990,
    the normals 1991-2020): annual mean T within 1.2 K, monthly mean T within 2 K RMS and
    5 K worst, monthly dew point within 2.5 K RMS, the mean diurnal cycle's peak-to-peak
    within 1.5 K on average, annual GHI within 8 %, each month within -30 %/+35 %, and the
    standard deviation of daily-mean temperature anomalies within a factor 1.6.
    """
    tmy = _tmy(tmy_file)
    t_month = tmy.index.month.to_numpy()
    gen = wx.weather_series(zone, start_day=0, days=3650, dt_s=3600.0, seed=11)
    day = np.floor(gen.t_s / 86400.0).astype(int)
    g_month = pd.to_datetime(day % 365, unit="D", origin="1990-01-01").month.to_numpy()
    hour = np.round(gen.t_s / 3600.0).astype(int) % 24

    dt = _monthly(gen.t_out_c, g_month) - _monthly(tmy["temp_air"].to_numpy(), t_month)
    assert abs(gen.t_out_c.mean() - tmy["temp_air"].mean()) < 1.2
    assert np.sqrt(np.mean(dt**2)) < 2.0
    assert np.max(np.abs(dt)) < 5.0
    dd = _monthly(gen.dew_point_c, g_month) - _monthly(tmy["temp_dew"].to_numpy(), t_month)
    assert np.sqrt(np.mean(dd**2)) < 2.5

    def p2p(values: np.ndarray, month: np.ndarray, hr: np.ndarray) -> np.ndarray:
        cyc = pd.Series(values).groupby([month, hr]).mean()
        return cyc.groupby(level=0).agg(lambda x: x.max() - x.min()).to_numpy()

    amp = p2p(gen.t_out_c, g_month, hour) - p2p(
        tmy["temp_air"].to_numpy(), t_month, tmy.index.hour.to_numpy()
    )
    assert np.mean(np.abs(amp)) < 1.5

    ratio = _monthly(gen.ghi_w_m2, g_month) / _monthly(tmy["ghi"].to_numpy(), t_month)
    assert abs(gen.ghi_w_m2.mean() / tmy["ghi"].mean() - 1.0) < 0.08
    assert np.all((ratio > 0.70) & (ratio < 1.35)), ratio

    def anomaly_std(values: np.ndarray, days: np.ndarray, month_of_day: np.ndarray) -> float:
        daily = pd.Series(values).groupby(days).mean().to_numpy()
        mo = pd.Series(month_of_day).groupby(days).first().to_numpy()
        clim = np.array([daily[mo == m].mean() for m in range(1, 13)])
        return float(np.std(daily - clim[mo - 1]))

    tmy_day = (tmy.index.day_of_year.to_numpy() - 1) % 365
    ratio_std = anomaly_std(gen.t_out_c, day, g_month) / anomaly_std(
        tmy["temp_air"].to_numpy(), tmy_day, t_month
    )
    assert 1 / 1.6 < ratio_std < 1.6


def test_windows_are_prefix_consistent_and_seeded() -> None:
    long = wx.weather_series("6A", start_day=40, days=5.0, seed=3)
    short = wx.weather_series("6A", start_day=40, days=2.0, seed=3)
    later = wx.weather_series("6A", start_day=42, days=1.0, seed=3)
    n = short.t_s.size
    for field in ("t_out_c", "dew_point_c", "w_out", "ghi_w_m2"):
        np.testing.assert_allclose(getattr(short, field), getattr(long, field)[:n], atol=1e-12)
        # a window starting later reproduces the same days (the AR burn-in covers the gap
        # up to e^-6 of the anomaly, i.e. a few mK)
        np.testing.assert_allclose(
            getattr(later, field),
            getattr(long, field)[n - 1 : n - 1 + later.t_s.size],
            atol=0.05 if field != "w_out" else 1e-4,
        )
    other = wx.weather_series("6A", start_day=40, days=2.0, seed=4)
    assert not np.allclose(other.t_out_c, short.t_out_c)
    assert np.all(short.dew_point_c < short.t_out_c)
    assert np.all(short.ghi_w_m2 >= 0.0)
    assert short.pressure_kpa == pytest.approx(98.3, abs=0.2)  # 256 m


def test_zone_table_is_complete_and_distinct() -> None:
    assert sorted(wx.CLIMATE_ZONES) == ["1A", "2B", "3A", "4A", "5B", "6A", "7", "8"]
    annual = {k: np.mean(z.t_mean_c) for k, z in wx.CLIMATE_ZONES.items()}
    assert annual["1A"] > annual["2B"] - 2 > annual["4A"] > annual["6A"] > annual["8"]
    assert wx.CLIMATE_ZONES["5B"].pressure_kpa == pytest.approx(83.4, abs=0.1)


def test_bad_weather_arguments_are_rejected() -> None:
    with pytest.raises(ConfigError, match="9Z"):
        wx.weather_series("9Z", start_day=0, days=1.0, seed=0)
    with pytest.raises(ConfigError, match="start_day"):
        wx.weather_series("1A", start_day=-1, days=1.0, seed=0)
    with pytest.raises(ConfigError, match="days"):
        wx.weather_series("1A", start_day=0, days=-2.0, seed=0)
