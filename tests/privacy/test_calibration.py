"""Calibration: the calibrated noise gives the target epsilon; plans resolve configs."""

from __future__ import annotations

import math

import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP
from hierfedcea.privacy.accounting import epsilon
from hierfedcea.privacy.calibration import (
    calibrate_noise_multiplier,
    noised_tiers,
    plan_privacy,
    resolve_plan,
)
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.tiers import TierMap

N = 10_000  # records per facility (paper)


@pytest.mark.parametrize(
    ("target", "q", "steps", "accountant"),
    [
        (8.0, 64 / N, 500, "rdp"),
        (4.0, 64 / N, 500, "rdp"),
        (4.0, 64 / N, 500, "pld"),
        (8.0, 1.0, 100, "rdp"),
        (4.0, 1.0, 100, "pld"),
        (1.0, 0.02, 300, "rdp"),
    ],
)
def test_calibration_round_trips(target: float, q: float, steps: int, accountant: str) -> None:
    z = calibrate_noise_multiplier(
        target, delta=1e-5, sampling_rate=q, steps=steps, accountant=accountant
    )
    eps = epsilon(z, [(q, steps)], delta=1e-5, accountant=accountant)
    assert eps <= target * (1 + 1e-6)  # never above the target
    assert eps == pytest.approx(target, rel=0.01)
    # a slightly smaller multiplier would break the target: z is (close to) the smallest
    assert epsilon(z * 0.99, [(q, steps)], delta=1e-5, accountant=accountant) > target


def test_paper_defaults_per_tier_targets_and_the_joint_they_imply() -> None:
    plan = plan_privacy(
        PrivacyConfig(local_tier="frozen"), PAPER_TIER_MAP, rounds=100, num_examples=N
    )
    assert plan.noise is not None
    assert plan.noise.tiers == ("global", "cluster")
    assert plan.sampling_rate == pytest.approx(64 / N)
    spend = plan.planned_spend()
    tiers = dict(spend.tiers)
    assert tiers["global"].rdp == pytest.approx(8.0, rel=0.01)
    assert tiers["cluster"].rdp == pytest.approx(4.0, rel=0.01)
    # the separate budgets are not a guarantee: the joint epsilon is above their sum
    assert spend.joint.rdp > 12.0  # type: ignore[operator]
    assert spend.joint.pld > 12.0  # type: ignore[operator]
    assert plan.noise.noise_multiplier("global") < plan.noise.noise_multiplier("cluster")


def test_joint_target_with_split() -> None:
    cfg = PrivacyConfig(target_epsilon_joint=8.0, joint_split=(3.0, 1.0, 0.0), local_tier="frozen")
    plan = plan_privacy(cfg, PAPER_TIER_MAP, rounds=100, num_examples=N)
    assert plan.noise is not None
    spend = plan.planned_spend()
    assert spend.joint.rdp == pytest.approx(8.0, rel=0.01)
    assert spend.joint.rdp <= 8.0 * (1 + 1e-6)  # type: ignore[operator]
    z_joint = plan.noise.joint_noise_multiplier
    assert plan.noise.noise_multiplier("global") == pytest.approx(z_joint / math.sqrt(0.75))
    assert plan.noise.noise_multiplier("cluster") == pytest.approx(z_joint / math.sqrt(0.25))
    with pytest.raises(ConfigError, match="share > 0"):
        plan_privacy(
            PrivacyConfig(target_epsilon_joint=8.0, joint_split=(1.0, 1.0, 0.0)),
            PAPER_TIER_MAP,
            rounds=100,
            num_examples=N,
        )


def test_explicit_noise_is_kept_and_mixed_with_targets() -> None:
    cfg = PrivacyConfig(noise_global=0.8, noise_cluster=1.0, noise_local=1.0)
    plan = plan_privacy(cfg, PAPER_TIER_MAP, rounds=10, num_examples=N)
    assert plan.noise is not None
    assert plan.noise.noise_multipliers == (0.8, 1.0, 1.0)
    mixed = plan_privacy(PrivacyConfig(noise_global=0.8), PAPER_TIER_MAP, rounds=10, num_examples=N)
    assert mixed.noise is not None
    assert mixed.noise.noise_multiplier("global") == 0.8
    assert mixed.planned_spend().tiers[1][1].rdp == pytest.approx(4.0, rel=0.01)
    # a config with explicit noise resolves without calibration; one with targets does not
    resolved = resolve_plan(cfg, PAPER_TIER_MAP)
    assert resolved is not None
    assert resolved.noise == plan.noise
    with pytest.raises(ConfigError, match="plan_privacy"):
        resolve_plan(PrivacyConfig(), PAPER_TIER_MAP)
    assert resolve_plan(None, PAPER_TIER_MAP) is None


def test_noised_tiers_follow_mode_and_local_handling() -> None:
    present = PAPER_TIER_MAP.tiers_present
    assert noised_tiers(PrivacyConfig(), present) == ("global", "cluster", "local")
    assert noised_tiers(PrivacyConfig(local_tier="frozen"), present) == ("global", "cluster")
    assert noised_tiers(PrivacyConfig(local_tier="after_release"), present) == ("global", "cluster")
    assert noised_tiers(PrivacyConfig(mode="facility"), present) == ("global", "cluster")
    assert noised_tiers(PrivacyConfig(mode="none"), present) == ()
    flat = TierMap.uniform(["a", "b"])
    assert noised_tiers(PrivacyConfig(), flat.tiers_present) == ("global",)


def test_facility_plan() -> None:
    plan = plan_privacy(
        PrivacyConfig(mode="facility"), PAPER_TIER_MAP, rounds=100, num_facilities=30
    )
    assert plan.noise is not None
    assert plan.steps_per_round == 1
    assert plan.sampling_rate == 1.0
    assert plan.noise.noise_multiplier("global") == pytest.approx(6.38, abs=0.05)
    assert plan.noise.noise_multiplier("cluster") == pytest.approx(11.58, abs=0.05)
    assert plan.planned_spend(rounds=0).joint.rdp == 0.0
    none = plan_privacy(PrivacyConfig(mode="none"), PAPER_TIER_MAP, rounds=5)
    assert none.noise is None
    with pytest.raises(ConfigError, match="nothing is accounted"):
        none.new_ledger()


@pytest.mark.parametrize(
    ("kwargs", "bad"),
    [
        ({"num_examples": None}, "num_examples"),
        ({"num_examples": 50_000}, "delta"),
        ({"rounds": 0}, "0"),
        ({"batch_size": 0}, "0"),
        ({"steps_per_round": 0}, "0"),
    ],
)
def test_invalid_plans_are_refused(kwargs: dict[str, object], bad: str) -> None:
    args: dict[str, object] = {"rounds": 10, "num_examples": 1000, **kwargs}
    with pytest.raises(ConfigError, match=bad):
        plan_privacy(PrivacyConfig(delta=1e-4), PAPER_TIER_MAP, **args)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "bad"),
    [
        ({"target_epsilon": 0.0}, "0.0"),
        ({"target_epsilon": -1.0}, "-1.0"),
        ({"delta": 0.0}, "0.0"),
        ({"sampling_rate": 0.0}, "0.0"),
        ({"sampling_rate": 1.5}, "1.5"),
        ({"steps": 0}, "0"),
        ({"accountant": "prv"}, "prv"),
    ],
)
def test_invalid_calibration_arguments(kwargs: dict[str, object], bad: str) -> None:
    args: dict[str, object] = {
        "target_epsilon": 4.0,
        "delta": 1e-5,
        "sampling_rate": 0.01,
        "steps": 10,
        "accountant": "rdp",
        **kwargs,
    }
    target = args.pop("target_epsilon")
    with pytest.raises(ConfigError, match=bad):
        calibrate_noise_multiplier(target, **args)  # type: ignore[arg-type]
