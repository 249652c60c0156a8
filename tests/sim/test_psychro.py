"""Psychrometrics against psychrolib (ASHRAE 2017, SI) and published steam-table values."""

from __future__ import annotations

import numpy as np
import psychrolib
import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim import psychro

psychrolib.SetUnitSystem(psychrolib.SI)

T_GRID = np.linspace(0.0, 45.0, 91)


def test_saturation_pressure_matches_psychrolib_within_half_percent() -> None:
    ours = psychro.saturation_vapor_pressure_kpa(T_GRID)
    ref = np.array([psychrolib.GetSatVapPres(float(t)) / 1000.0 for t in T_GRID])
    np.testing.assert_allclose(ours, ref, rtol=5e-3)
    # Buck (1996) is in fact much closer than the 0.5 % bar.
    assert np.max(np.abs(ours / ref - 1.0)) < 1e-3


@pytest.mark.parametrize(
    ("t_c", "p_kpa"),
    # IAPWS-IF97 saturation pressures of water (Wagner & Pruss 2002; steam tables).
    [
        (0.01, 0.61166),
        (10.0, 1.2282),
        (20.0, 2.3393),
        (25.0, 3.1699),
        (30.0, 4.2470),
        (40.0, 7.3849),
        (45.0, 9.5953),
    ],
)
def test_saturation_pressure_matches_steam_tables(t_c: float, p_kpa: float) -> None:
    assert psychro.saturation_vapor_pressure_kpa(t_c) == pytest.approx(p_kpa, rel=2e-3)


def test_slope_is_the_derivative_of_the_saturation_curve() -> None:
    h = 1e-4
    numeric = (
        psychro.saturation_vapor_pressure_kpa(T_GRID + h)
        - psychro.saturation_vapor_pressure_kpa(T_GRID - h)
    ) / (2 * h)
    np.testing.assert_allclose(
        psychro.saturation_vapor_pressure_slope_kpa_k(T_GRID), numeric, rtol=1e-7
    )
    # FAO-56 (Allen et al. 1998) Annex 2, Table 2.4: slope at 25 C is 0.189 kPa/K (Tetens).
    assert psychro.saturation_vapor_pressure_slope_kpa_k(25.0) == pytest.approx(0.189, rel=1e-2)


def test_vpd_published_point_and_arrays() -> None:
    # 25 C, 60 % RH: VPD = 0.4 e_s(25 C) = 0.4 x 3.1699 kPa (IAPWS).
    assert psychro.vpd_kpa(25.0, 60.0) == pytest.approx(0.4 * 3.1699, rel=2e-3)
    t = np.array([20.0, 26.0, 30.0])
    rh = np.array([70.0, 60.0, 0.0])
    np.testing.assert_allclose(
        psychro.vpd_kpa(t, rh), psychro.saturation_vapor_pressure_kpa(t) * (1 - rh / 100)
    )
    assert psychro.vpd_kpa(22.0, 100.0) == 0.0
    # The sensitivities quoted in DESIGN.md near 26 C / 60 % RH.
    d_rh = psychro.vpd_kpa(26.0, 59.0) - psychro.vpd_kpa(26.0, 60.0)
    d_t = psychro.vpd_kpa(26.5, 60.0) - psychro.vpd_kpa(25.5, 60.0)
    assert d_rh == pytest.approx(0.034, abs=1e-3)
    assert d_t == pytest.approx(0.08, abs=5e-3)


def test_leaf_vpd_and_rh_round_trips() -> None:
    assert psychro.leaf_vpd_kpa(25.0, 25.0, 60.0) == pytest.approx(psychro.vpd_kpa(25.0, 60.0))
    assert psychro.leaf_vpd_kpa(24.0, 25.0, 60.0) < psychro.vpd_kpa(25.0, 60.0)
    rh = psychro.rh_from_vpd_pct(T_GRID, 0.5)
    np.testing.assert_allclose(psychro.vpd_kpa(T_GRID, rh), 0.5, rtol=1e-12)
    e = psychro.vapor_pressure_kpa(T_GRID, 55.0)
    np.testing.assert_allclose(psychro.relative_humidity_pct(T_GRID, e), 55.0, rtol=1e-12)


@pytest.mark.parametrize("p_kpa", [101.325, 83.4])
def test_humidity_ratio_matches_psychrolib(p_kpa: float) -> None:
    e = np.linspace(0.2, 6.0, 30)
    ours = psychro.humidity_ratio_from_vapor_pressure(e, p_kpa)
    ref = np.array([psychrolib.GetHumRatioFromVapPres(x * 1000, p_kpa * 1000) for x in e])
    np.testing.assert_allclose(ours, ref, rtol=1e-6)
    np.testing.assert_allclose(psychro.vapor_pressure_from_humidity_ratio_kpa(ours, p_kpa), e)


def test_dew_point_matches_psychrolib_and_inverts_saturation() -> None:
    # Above the triple point only: psychrolib switches to ice (frost point) below 0.01 C.
    e = np.linspace(0.62, 9.0, 40)
    ours = psychro.dew_point_c(e)
    ref = np.array([psychrolib.GetTDewPointFromVapPres(50.0, float(x) * 1000) for x in e])
    np.testing.assert_allclose(ours, ref, atol=0.02)
    np.testing.assert_allclose(
        psychro.dew_point_c(psychro.saturation_vapor_pressure_kpa(T_GRID)), T_GRID, atol=1e-9
    )


def test_density_enthalpy_specific_heat_match_psychrolib() -> None:
    for t in (0.0, 15.0, 26.0, 40.0):
        for w in (0.002, 0.01, 0.02):
            assert psychro.moist_air_density_kg_m3(t, w) == pytest.approx(
                psychrolib.GetMoistAirDensity(t, w, 101325.0), rel=5e-4
            )
            assert psychro.moist_air_enthalpy_j_kg(t, w) == pytest.approx(
                psychrolib.GetMoistAirEnthalpy(t, w), rel=1e-6
            )
    assert psychro.moist_air_specific_heat_j_kg_k(0.0) == 1006.0
    for z in (0.0, 273.0, 1609.0):
        assert psychro.standard_pressure_kpa(z) == pytest.approx(
            psychrolib.GetStandardAtmPressure(z) / 1000.0, rel=1e-9
        )


def test_latent_heat_published_values() -> None:
    # Steam tables: h_fg = 2501 kJ/kg at 0 C, 2442 kJ/kg at 25 C, 2407 kJ/kg at 40 C.
    np.testing.assert_allclose(
        psychro.latent_heat_j_kg([0.0, 25.0, 40.0]), [2.501e6, 2.442e6, 2.407e6], rtol=1.5e-3
    )


@pytest.mark.parametrize("rh", [-0.1, 100.5, float("nan")])
def test_rh_outside_range_is_rejected_naming_the_value(rh: float) -> None:
    with pytest.raises(ConfigError, match="rh_pct") as info:
        psychro.vpd_kpa(25.0, [50.0, rh])
    assert isinstance(info.value, ValueError)
    if not np.isnan(rh):
        assert repr(rh) in str(info.value)


def test_other_bad_inputs_are_rejected() -> None:
    with pytest.raises(ConfigError, match="t_c"):
        psychro.saturation_vapor_pressure_kpa([20.0, np.inf])
    with pytest.raises(ConfigError, match="e_kpa"):
        psychro.dew_point_c(0.0)
    with pytest.raises(ConfigError, match="w"):
        psychro.vapor_pressure_from_humidity_ratio_kpa(-0.01)
    with pytest.raises(ConfigError, match="vpd"):
        psychro.rh_from_vpd_pct(20.0, 5.0)
