"""Plant physics: energy balance, closed-form drift and equilibrium, actuator limits, dead time."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.optimize import fsolve

from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import simulate
from hierfedcea.sim.features import GAIN_MAX
from hierfedcea.sim.fleet import make_facility, make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.physics import CP_AIR
from hierfedcea.sim.plant import DT_S, build_lanes, derive_params, steady_transpiration
from hierfedcea.sim.policies import FixedGainPolicy, ScaledPolicy
from hierfedcea.sim.psychro import LATENT_HEAT_J_KG, _e_from_w, _w_from_e
from hierfedcea.sim.weather import WeatherSeries


def _constant_weather(days: float, t_out: float, w_out: float, pressure: float) -> WeatherSeries:
    t = np.arange(int(days * 288) + 2) * 300.0
    one = np.ones_like(t)
    return WeatherSeries(t, t_out * one, 0.0 * one, w_out * one, 0.0 * one, pressure, 0)


def _lanes_without_actuators(fac, lamps: bool, plants: bool):  # type: ignore[no-untyped-def]
    lanes = build_lanes([fac])
    p = lanes.params.copy()
    for col in (L.P_QHEAT, L.P_QCOOL, L.P_QCREF, L.P_DCAP, L.P_HCAP, L.P_VMAX, L.P_CO2_INJ):
        p[:, col] = 0.0
    if not lamps:
        p[:, [L.P_PPFD_LAMP, L.P_LAMP_W, L.P_LAMP_RAD]] = 0.0
    else:
        p[:, L.P_PHOTO_H] = 24.0  # lamps on all the time
    if not plants:
        p[:, L.P_LAI] = 0.0
        p[:, L.P_FCAN] = 0.0
    p[:, L.P_FF] = 0.0
    return dataclasses.replace(lanes, params=derive_params(p))


def _passive(fac, lanes, days: float, t_out: float, w_out: float, **kw):  # type: ignore[no-untyped-def]
    weather = _constant_weather(days, t_out, w_out, fac.zone.pressure_kpa)
    return simulate([fac], [FixedGainPolicy(0.0, 0.0, 0.0)], days=days, seed=1, lanes=lanes,
                    weather=[weather], disturbances=False, **kw)  # fmt: skip


def test_energy_ledger_closes_over_a_day() -> None:
    """C_th dT + L m_hum dw equals the sum of the separately booked energy flows."""
    fleet = make_fleet(30, "full", seed=0)
    facs = [fleet[i] for i in (7, 11, 20, 26)]  # rooftop indoor, two greenhouses, chilled water
    assert {f.facility_type for f in facs} == {"indoor", "greenhouse"}
    res = simulate(facs, [oracle_policy(f) for f in facs], days=1.0, seed=2, ledger=True)
    p = res.lanes.params
    u0 = (
        p[:, L.P_CTH] * res.state0[:, L.S_T]
        + LATENT_HEAT_J_KG * p[:, L.P_MH] * res.state0[:, L.S_W]
    )
    u1 = p[:, L.P_CTH] * res.state[:, L.S_T] + LATENT_HEAT_J_KG * p[:, L.P_MH] * res.state[:, L.S_W]
    booked = res.ledger.sum(axis=1)
    throughput = np.abs(res.ledger).sum(axis=1)
    assert np.all(throughput > 1e6)  # MJ per m2 and day flow through every zone
    np.testing.assert_allclose(u1 - u0, booked, atol=1e-9 * throughput.max())
    # and the balance is not trivially zero: lamps and HVAC dominate indoors
    assert np.all(np.abs(res.ledger[:, L.L_LIGHT]) > 0)


def test_zone_without_actuators_drifts_to_the_closed_form_equilibrium() -> None:
    """No plants, lamps or actuators: T and w relax exponentially to the passive equilibrium."""
    fac = make_facility("lettuce", "4A", "integrated_hvacd", seed=5)
    lanes = _lanes_without_actuators(fac, lamps=False, plants=False)
    t_out, w_out = 5.0, 0.004
    res = _passive(fac, lanes, 2.0, t_out, w_out, trace_every_s=DT_S)
    p = lanes.params
    g_env = p[:, L.P_UA] + p[:, L.P_RHO] * CP_AIR * p[:, L.P_GLEAK]
    t_eq = t_out + (p[:, L.P_FAN] + p[:, L.P_QINT]) / g_env
    tau_t = p[:, L.P_CTH] / g_env
    tau_w = p[:, L.P_MH] / (p[:, L.P_RHO] * p[:, L.P_GLEAK])
    t_trace = res.traces.channel("t_air")
    w_trace = res.traces.channel("w")
    t_s = res.traces.channel("t_s")[0]
    t0, w0 = res.state0[:, L.S_T], res.state0[:, L.S_W]
    exact_t = t_eq[:, None] + (t0 - t_eq)[:, None] * np.exp(-t_s[None, :] / tau_t[:, None])
    exact_w = w_out + (w0 - w_out)[:, None] * np.exp(-t_s[None, :] / tau_w[:, None])
    # explicit Euler with dt / tau ~ 3e-4 stays within 0.1 % of the deviation of the exact curve
    assert np.max(np.abs(t_trace - exact_t)) < 1e-3 * np.max(np.abs(t0 - t_eq))
    assert np.max(np.abs(w_trace - exact_w)) < 1e-3 * np.max(np.abs(w0 - w_out))
    # after 2 days (~5 tau) the zone sits near its equilibrium
    assert np.all(np.abs(res.state[:, L.S_T] - t_eq) < 0.05 * np.abs(t0 - t_eq))


@pytest.mark.slow
def test_lit_canopy_without_actuators_reaches_the_balance_of_its_equations() -> None:
    """With lamps and transpiration the end state solves the steady balances (scipy fsolve)."""
    fac = make_facility("cannabis_veg", "4A", "integrated_hvacd", seed=3)
    lanes = _lanes_without_actuators(fac, lamps=True, plants=True)
    t_out, w_out = 10.0, 0.006
    pk = fac.zone.pressure_kpa
    res = _passive(fac, lanes, 5.0, t_out, w_out)
    for j in (0, 4, 9):
        p = lanes.params[j]
        col = p[:, None]

        def residual(z: np.ndarray, col: np.ndarray = col, p: np.ndarray = p) -> list[float]:
            t, w = z[0], z[1] * 1e-3
            e, _, _ = steady_transpiration(
                col,
                np.array([t]),
                _e_from_w(np.array([w]), pk),
                np.array([p[L.P_LAMP_RAD]]),
                np.array([420.0]),
            )
            g = p[L.P_GLEAK]
            heat = (
                p[L.P_LAMP_W]
                + p[L.P_FAN]
                + p[L.P_QINT]
                - LATENT_HEAT_J_KG * e[0]
                - (p[L.P_UA] + p[L.P_RHO] * CP_AIR * g) * (t - t_out)
            )
            return [heat, 1e4 * (e[0] - p[L.P_RHO] * g * (w - w_out))]

        t_eq, w_eq = fsolve(residual, [30.0, 20.0], xtol=1e-12)
        assert res.state[j, L.S_T] == pytest.approx(t_eq, abs=0.05)
        assert res.state[j, L.S_W] == pytest.approx(w_eq * 1e-3, rel=5e-3)
        assert _w_from_e(0.0, pk) == 0.0


def test_actuator_and_gain_limits_hold_under_extreme_gains() -> None:
    fleet = make_fleet(30, "full", seed=0)
    facs = list(fleet[:10])
    pols = [ScaledPolicy.uniform(oracle_policy(f), 100.0) for f in facs]
    res = simulate(facs, pols, days=0.5, seed=4, trace_every_s=60.0)
    tr = res.traces
    p = res.lanes.params
    for name in ("y_dehum", "y_vent", "y_humid"):
        assert tr.channel(name).min() >= 0.0
        assert tr.channel(name).max() <= 1.0
    q = tr.channel("q_sens")
    assert np.all(q <= p[:, L.P_QHEAT, None] + 1e-9)
    assert np.all(q >= -p[:, L.P_QCOOL, None] - 1e-9)
    assert np.all(np.abs(tr.channel("u")) <= 1.0)
    assert tr.channel("rh").max() <= 100.0
    for i, name in enumerate(("kp", "ki", "kd")):
        assert tr.channel(name).max() <= GAIN_MAX[i]
        assert tr.channel(name).min() >= 0.0
    assert tr.channel("kp").max() == GAIN_MAX[0]  # x100 really hit the clip


class _SwitchOn:
    """A Python-side policy: zero gains, then from call ``at`` on a huge proportional gain."""

    def __init__(self, at: int) -> None:
        self.calls = 0
        self.at = at

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.calls += 1
        kp = 0.0 if self.calls <= self.at else 1000.0
        return np.tile([kp, 0.0, 0.0], (x.shape[0], 1))


def test_dead_time_shows_in_the_step_response() -> None:
    """A command step reaches the dehumidifier exactly one dead time later, then first order."""
    fac = make_facility("cannabis_flower", "4A", "minisplit_portable", seed=8, lights_on_h=0.0)
    at = 120  # 120 gain updates of 60 s: the step comes at t = 2 h, k = 720
    k_step = at * 6
    kw = {"days": 0.15, "seed": 1, "disturbances": False, "trace_every_s": DT_S}
    res = simulate([fac], [_SwitchOn(at)], **kw)
    ref = simulate([fac], [FixedGainPolicy(0.0, 0.0, 0.0)], **kw)
    y = res.traces.channel("y_dehum")
    u = res.traces.channel("u")
    assert np.all(u[:, k_step] == 1.0)  # humid after 2 h without control: full dehumidification
    assert np.all(u[:, :k_step] == 0.0)
    for j in range(fac.num_zones):
        d = int(res.lanes.delays[j, 1])
        a = 1.0 - np.exp(-DT_S / res.lanes.params[j, L.P_TAU_D])
        assert d >= 12  # 180 s +- zone perturbation
        assert y[j, k_step + d - 1] == 0.0  # nothing before the dead time has passed
        held = int(np.argmax(u[j, k_step:] < 1.0))  # steps the command stayed at 1
        assert held > d + 10
        m = np.arange(held - d)
        np.testing.assert_allclose(y[j, k_step + d + m], 1.0 - (1.0 - a) ** (m + 1), rtol=1e-12)
    # the zone's air is that of the uncontrolled zone until an actuator (the dehumidifier, or
    # the heat pump moved by the cascade set point) has passed its dead time
    first = k_step + int(res.lanes.delays[:, :2].min())
    for name in ("w", "t_air"):
        np.testing.assert_array_equal(
            res.traces.channel(name)[:, :first], ref.traces.channel(name)[:, :first]
        )
    w, w_ref = res.traces.channel("w"), ref.traces.channel("w")
    assert np.all(w[:, k_step + 60 :] < w_ref[:, k_step + 60 :])


def test_lamp_energy_matches_the_photoperiod_in_closed_form() -> None:
    fac = make_facility("lettuce", "5B", "chilled_water_fancoil", seed=9)
    rec = simulate([fac], [oracle_policy(fac)], days=2.0, seed=0, warmup_s=0.0).records[0]
    p = build_lanes([fac]).params
    expected = np.mean(p[:, L.P_LAMP_W] * p[:, L.P_PHOTO_H] / 1000.0)
    assert rec.lights_kwh_m2_day == pytest.approx(expected, rel=1e-3)
    # 2.8 umol/J LEDs at 280 umol m-2 s-1 for 16 h: 1.6 kWh m-2 day-1
    assert rec.lights_kwh_m2_day == pytest.approx(280 / 2.8 * 16 / 1000, rel=1e-3)
