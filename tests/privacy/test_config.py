"""PrivacyConfig and TierNoise: defaults, validation with errors that name the bad value."""

from __future__ import annotations

import math

import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import PrivacyConfig, TierNoise


def test_defaults_are_the_papers_tier_targets() -> None:
    cfg = PrivacyConfig()
    assert cfg.mode == "sample"
    assert cfg.delta == 1e-5
    assert (cfg.target_epsilon_global, cfg.target_epsilon_cluster) == (8.0, 4.0)
    assert (cfg.clip_global, cfg.clip_cluster, cfg.clip_local) == (1.0, 1.0, 1.0)
    assert cfg.noise_global is None
    assert cfg.local_tier == "noised"
    assert cfg.enabled
    assert not PrivacyConfig(mode="none").enabled
    # secret noise by default: every draw from the OS CSPRNG, nothing derived from the seed
    assert cfg.secure_rng
    assert not cfg.reproducible_noise
    assert cfg.secret_noise
    assert not cfg.send_metrics
    assert cfg.notes() == ()


@pytest.mark.parametrize(
    ("kwargs", "bad"),
    [
        ({"target_epsilon_global": 0.0}, "0.0"),
        ({"target_epsilon_cluster": -1.0}, "-1.0"),
        ({"target_epsilon_local": math.inf}, "inf"),
        ({"target_epsilon_joint": 0.0}, "0.0"),
        ({"delta": 0.0}, "0.0"),
        ({"delta": 1.0}, "1.0"),
        ({"delta": -1e-5}, "-1e-05"),
        ({"noise_global": -0.1}, "-0.1"),
        ({"noise_local": math.nan}, "nan"),
        ({"clip_global": 0.0}, "0.0"),
        ({"clip_cluster": -2.0}, "-2.0"),
        ({"clip_local": math.inf}, "inf"),
        ({"reproducible_noise": 1}, "1"),
        ({"send_metrics": "no"}, "'no'"),
        ({"mode": "user"}, "'user'"),
        ({"local_tier": "ignored"}, "'ignored'"),
        ({"accountant": "prv"}, "'prv'"),
        ({"joint_split": (1.0, -1.0, 1.0)}, "-1.0"),
        ({"joint_split": (1.0, 1.0)}, "(1.0, 1.0)"),
        ({"joint_split": (0.0, 0.0, 1.0)}, "(0.0, 0.0, 1.0)"),
        ({"sampling_rate_grid": -0.1}, "-0.1"),
        ({"secure_rng": "yes"}, "'yes'"),
    ],
)
def test_invalid_settings_are_refused_naming_the_value(kwargs: dict[str, object], bad: str) -> None:
    with pytest.raises(ConfigError, match="Found") as err:
        PrivacyConfig(**kwargs)  # type: ignore[arg-type]
    assert bad in str(err.value)
    assert isinstance(err.value, ValueError)


def test_joint_target_refuses_explicit_noise() -> None:
    with pytest.raises(ConfigError, match="noise_cluster"):
        PrivacyConfig(target_epsilon_joint=8.0, noise_cluster=0.0)


def test_delta_must_be_below_one_over_n() -> None:
    cfg = PrivacyConfig(delta=1e-4)
    cfg.check_delta(9_999)
    with pytest.raises(ConfigError, match="1e-05"):
        PrivacyConfig(delta=1e-5).check_delta(100_000)
    with pytest.raises(ConfigError, match="0"):
        cfg.check_delta(0)


def test_tier_noise_joint_multiplier_and_round_trip() -> None:
    noise = TierNoise(("global", "cluster"), (1.0, 2.0), (3.0, 4.0))
    assert noise.joint_noise_multiplier == pytest.approx((3.0**-2 + 4.0**-2) ** -0.5)
    assert noise.noise_multiplier("cluster") == 4.0
    assert noise.clip_norm("cluster") == 2.0
    assert TierNoise.from_dict(noise.to_dict()) == noise
    assert TierNoise(("global",), (1.0,), (0.0,)).joint_noise_multiplier == 0.0
    with pytest.raises(ConfigError, match="local"):
        noise.noise_multiplier("local")
    with pytest.raises(ConfigError, match=r"-1\.0"):
        TierNoise(("global",), (1.0,), (-1.0,))
    with pytest.raises(ConfigError, match="distinct"):
        TierNoise(("global", "global"), (1.0, 1.0), (1.0, 1.0))


def test_hydra_structured_config_round_trips() -> None:
    from omegaconf import OmegaConf

    cfg = PrivacyConfig(noise_global=0.8, joint_split=(2.0, 1.0, 1.0))
    node = OmegaConf.structured(cfg)
    back = PrivacyConfig(**OmegaConf.to_container(node))  # type: ignore[arg-type]
    assert back == cfg
