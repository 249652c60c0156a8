"""Policies, features and the overshoot metric, each against an independent reference."""

from __future__ import annotations

import numba
import numpy as np
import pytest
import torch

from hierfedcea.errors import ConfigError
from hierfedcea.model import PIDMLP, paper_view
from hierfedcea.sim import control
from hierfedcea.sim import features as F  # noqa: N812
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.kernel import overshoot_close, overshoot_open, overshoot_track
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import FixedGainPolicy, MLPPolicy, ScaledPolicy, default_policy


def _operating_points(n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(1)
    return np.column_stack(
        [
            rng.uniform(15, 30, n),
            rng.uniform(40, 90, n),
            rng.uniform(14, 30, n),
            rng.uniform(400, 1300, n),
            rng.uniform(0, 1000, n),
            rng.normal(0, 0.1, n),
            rng.normal(0, 200, n),
        ]
    )


def test_mlp_policy_equals_the_torch_model_of_eq_1() -> None:
    model = PIDMLP(generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        for prm in model.parameters():
            prm.add_(0.3 * torch.randn(prm.shape, generator=torch.Generator().manual_seed(5)))
    policy = MLPPolicy.from_paper_view(paper_view(model))
    x = _operating_points()
    with torch.no_grad():
        scaled = model.double()(torch.as_tensor(F.scale_features(x))).numpy()
    np.testing.assert_allclose(policy(x), F.unscale_gains(scaled), rtol=1e-12, atol=1e-12)


def test_feature_and_gain_scaling_round_trips_and_names() -> None:
    assert F.FEATURE_NAMES == ("t_air", "rh", "t_leaf", "co2", "ppfd", "e_vpd", "int_e_vpd")
    assert len(F.FEATURE_UNITS) == 7
    assert F.GAIN_NAMES == ("kp", "ki", "kd")
    x = _operating_points()
    np.testing.assert_allclose(F.scale_features(x) * F.FEATURE_SCALE + F.FEATURE_CENTER, x)
    y = oracle_policy(make_fleet(3)[0])(x)
    np.testing.assert_allclose(F.unscale_gains(F.scale_gains(y)), y)


@pytest.mark.parametrize(("col", "name"), [(0, "t_air"), (4, "ppfd"), (6, "int_e_vpd")])
def test_nan_or_inf_features_name_the_feature(col: int, name: str) -> None:
    x = _operating_points(5)
    x[2, col] = np.nan if col != 4 else np.inf
    for fn in (F.scale_features, oracle_policy(make_fleet(1)[0]), FixedGainPolicy(1, 0, 0)):
        with pytest.raises(ConfigError, match=name):
            fn(x)
    with pytest.raises(ConfigError, match="shape"):
        F.scale_features(np.zeros((4, 6)))


def test_policy_validation() -> None:
    with pytest.raises(ConfigError, match="kp"):
        FixedGainPolicy(-1.0, 0.0, 0.0)
    with pytest.raises(ConfigError, match="W1"):
        MLPPolicy(np.zeros((3, 6)), np.zeros(3), np.zeros((3, 3)), np.zeros(3))
    with pytest.raises(ConfigError, match="b2"):
        MLPPolicy(np.zeros((3, 7)), np.zeros(3), np.zeros((3, 3)), np.array([0, np.nan, 0]))
    with pytest.raises(ConfigError, match="scale"):
        ScaledPolicy(FixedGainPolicy(1, 1, 1), (1.0, -1.0, 1.0))
    with pytest.raises(ConfigError, match=r"Found 0\.5"):
        ScaledPolicy(FixedGainPolicy(1, 1, 1), 0.5)  # type: ignore[arg-type]
    fac = make_fleet(1)[0]
    x = _operating_points(4)
    np.testing.assert_allclose(
        ScaledPolicy.uniform(oracle_policy(fac), 2.0)(x), 2.0 * oracle_policy(fac)(x)
    )
    d = default_policy(fac)
    assert d.kd == 0.0
    assert d.kp > 0.0
    assert d.ki > 0.0


def _overshoot_pct(vpd: np.ndarray, old: float, new: float) -> float:
    """Run the kernel's overshoot functions over a VPD trajectory after a target step."""
    s = np.zeros((L.N_STATE, 1))
    m = np.zeros((L.N_METRIC, 1))
    s[L.S_TGT] = old
    for k, v in enumerate(vpd):
        target = new if k > 0 else old
        s[L.S_VPD] = v
        changed = 1.0 * (np.abs(target - s[L.S_TGT]) > 1e-9)
        overshoot_close(m, s, changed * (s[L.S_OS_LEFT] > 0.0))
        overshoot_open(s, target, changed, 1.0, 30.0)
        overshoot_close(m, s, overshoot_track(s, target))
    assert m[L.M_OS_N, 0] == 1.0  # one window, closed after its 30 steps
    return float(m[L.M_OS_SUM, 0] / m[L.M_OS_N, 0])


def test_overshoot_metric_on_synthetic_trajectories() -> None:
    """Step 1.0 -> 1.2 kPa, VPD climbs to 1.26 and settles: 0.06 / 0.2 = 30 %; downward
    1.0 -> 0.8 undershooting to 0.75: 25 %; no excursion beyond the target: 0 %."""
    up = np.concatenate([np.linspace(1.0, 1.26, 10), np.linspace(1.26, 1.2, 10), np.full(40, 1.2)])
    assert _overshoot_pct(up, 1.0, 1.2) == pytest.approx(30.0)
    down = np.concatenate([[1.0], np.linspace(1.0, 0.75, 10), np.full(40, 0.8)])
    assert _overshoot_pct(down, 1.0, 0.8) == pytest.approx(25.0)
    assert _overshoot_pct(np.linspace(1.0, 1.19, 50), 1.0, 1.2) == 0.0


DT = 10.0  # s, the VPD loop's sample time


def _pid_step_by_hand(
    kp: float, ki: float, kd: float, integ: float, err: float, deriv: float
) -> tuple[float, float]:
    """docs/simulator.md, "Control": u' = Kp e + Ki I - Kd D_f, u = clip(u', -1, 1),
    I += e dt + (u - u') dt / (Ki T_t) with T_t = max(Kp / Ki, 10 dt), then |Ki I| <= 1."""
    raw = kp * err + ki * integ - kd * deriv
    u = min(max(raw, -1.0), 1.0)
    t_track = max(kp / ki, 10.0 * DT)
    new = integ + err * DT + (u - raw) * DT / (ki * t_track)
    return u, min(max(new, -1.0 / ki), 1.0 / ki)


@numba.njit
def _jitted_step(s: np.ndarray, target: float, dt: float) -> float:
    return control.vpd_control(s, target, dt)


@pytest.mark.parametrize(
    ("kp", "ki", "kd", "integ", "err", "deriv", "expected"),
    [
        # saturated high, T_t = Kp / Ki = 1000 s: 2 + 5 + (1 - 25.1) * 10 / 50 = 2.18
        (50.0, 0.05, 0.0, 2.0, 0.5, 0.0, (1.0, 2.18)),
        # saturated low through the derivative, T_t = 10 dt: -3 - 4 + 1.35 * 10 / 5 = -4.3
        (0.5, 0.05, 1000.0, -3.0, -0.4, 0.002, (-1.0, -4.3)),
        # not saturated: no back-calculation, I += e dt
        (2.0, 0.01, 0.0, 10.0, 0.1, 0.0, (0.3, 11.0)),
        # saturated and past the clamp: 22.5 - 1.15 = 21.35 -> 1 / Ki = 20
        (2.0, 0.05, 0.0, 19.5, 0.3, 0.0, (1.0, 20.0)),
    ],
)
def test_one_vpd_pid_step_against_the_documented_law(
    kp: float,
    ki: float,
    kd: float,
    integ: float,
    err: float,
    deriv: float,
    expected: tuple[float, float],
) -> None:
    u_hand, i_hand = _pid_step_by_hand(kp, ki, kd, integ, err, deriv)
    assert (u_hand, i_hand) == pytest.approx(expected, abs=1e-12)  # the numbers above
    target = 1.0
    s = np.zeros(L.N_STATE)
    control.set_gains(s, kp, ki, kd, False)
    assert s[L.S_ITRACK] == pytest.approx(DT / (ki * max(kp / ki, 10.0 * DT)), rel=1e-12)
    assert s[L.S_ILIM] == pytest.approx(1.0 / ki, rel=1e-12)
    s[L.S_I], s[L.S_YF], s[L.S_DF] = integ, target - err, deriv
    jitted = s.copy()
    u = control.vpd_control(s, target, DT)  # the numpy path (plain Python)
    assert (u, s[L.S_U], s[L.S_I]) == pytest.approx((u_hand, u_hand, i_hand), rel=1e-12, abs=1e-12)
    u_jit = _jitted_step(jitted, target, DT)  # the numba path (inlined, per lane)
    assert (u_jit, jitted[L.S_I]) == pytest.approx((u_hand, i_hand), rel=1e-12, abs=1e-12)


def test_a_change_of_ki_keeps_ki_times_the_integrator() -> None:
    s = np.zeros(L.N_STATE)
    control.set_gains(s, 1.0, 0.04, 0.0, False)
    s[L.S_I] = 12.5  # Ki I = 0.5
    control.set_gains(s, 1.0, 0.1, 0.0, False)
    assert s[L.S_I] * 0.1 == pytest.approx(0.5, rel=1e-12)
    s[L.S_U0] = 0.3
    control.set_gains(s, 1.0, 0.02, 0.0, True)  # first step: starts at the steady output u0
    assert s[L.S_I] * 0.02 == pytest.approx(0.3, rel=1e-12)
    control.set_gains(s, 500.0, 5.0, -1.0, False)  # clipped to [0, GAIN_MAX]
    assert (s[L.S_KP], s[L.S_KI], s[L.S_KD]) == (200.0, 1.0, 0.0)
