"""Policies, features and the overshoot metric, each against an independent reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hierfedcea.errors import ConfigError
from hierfedcea.model import PIDMLP, paper_view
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
