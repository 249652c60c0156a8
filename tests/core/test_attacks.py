import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from hierfedcea.core import (
    ATTACKS,
    AttackConfig,
    corrupt_parameters,
    gaussian_noise,
    scale,
    sign_flip,
)
from hierfedcea.errors import ConfigError


def test_sign_flip_and_scale_closed_form():
    u = np.array([1.0, -2.0, 0.5])
    assert_array_equal(sign_flip(u), [-1.0, 2.0, -0.5])
    assert_array_equal(scale(u, 4.0), [4.0, -8.0, 2.0])
    assert_array_equal(AttackConfig("none").apply(u, np.random.default_rng(0)), u)


def test_gaussian_noise_is_seeded_and_has_the_configured_std():
    u = np.zeros(200_000)
    a = gaussian_noise(u, 0.3, np.random.default_rng(7))
    b = gaussian_noise(u, 0.3, np.random.default_rng(7))
    assert_array_equal(a, b)
    # sample std has standard error 0.3 / sqrt(2 n) = 4.7e-4: a 1 % band is > 6 sigma wide
    assert abs(a.std() / 0.3 - 1.0) < 0.01
    assert abs(a.mean()) < 6 * 0.3 / np.sqrt(u.size)
    assert not np.array_equal(a, gaussian_noise(u, 0.3, np.random.default_rng(8)))


def test_corrupt_parameters_sign_flip_reflects_about_what_was_sent():
    sent = {"w": np.array([1.0, 2.0], dtype=np.float32), "b": np.array([0.0])}
    trained = {"w": np.array([1.5, 1.0], dtype=np.float32), "b": np.array([0.25])}
    out = corrupt_parameters(sent, trained, AttackConfig("sign-flip"), np.random.default_rng(0))
    assert_allclose(out["w"], [0.5, 3.0])
    assert out["w"].dtype == np.float32
    assert_allclose(out["b"], [-0.25])
    boosted = corrupt_parameters(
        sent, trained, AttackConfig("scale", factor=3.0), np.random.default_rng(0)
    )
    assert_allclose(boosted["b"], [0.75])


def test_attack_config_is_validated():
    assert set(ATTACKS) == {"none", "sign-flip", "scale", "gaussian", "garbage"}
    for kwargs, text in [
        ({"kind": "flip"}, "'flip'"),
        ({"std": -1.0}, "-1.0"),
        ({"factor": float("nan")}, "nan"),
    ]:
        with pytest.raises(ConfigError, match=text):
            AttackConfig(**kwargs)
    with pytest.raises(ConfigError, match="same keys"):
        corrupt_parameters(
            {"a": np.zeros(1)}, {"b": np.zeros(1)}, AttackConfig(), np.random.default_rng(0)
        )


def test_an_attack_on_one_tier_leaves_the_other_tiers_honest():
    from hierfedcea.tiers import parse_record_key, record_key

    sent = {
        record_key("global", "w"): np.array([1.0, 2.0]),
        record_key("cluster", "v"): np.array([0.5], dtype=np.float32),
    }
    trained = {
        record_key("global", "w"): np.array([2.0, 1.0]),
        record_key("cluster", "v"): np.array([1.0], dtype=np.float32),
    }

    def tier_of(key: str) -> str:
        return parse_record_key(key)[0].value

    rng = np.random.default_rng(0)
    flip = {t: AttackConfig("sign-flip", tiers=t) for t in ("shared", "global", "cluster")}
    both = corrupt_parameters(sent, trained, flip["shared"], rng, tier_of=tier_of)
    only_global = corrupt_parameters(sent, trained, flip["global"], rng, tier_of=tier_of)
    only_cluster = corrupt_parameters(sent, trained, flip["cluster"], rng, tier_of=tier_of)
    # sent - (trained - sent) where corrupted, trained elsewhere
    assert_allclose(both["global/w"], [0.0, 3.0])
    assert_allclose(both["cluster/v"], [0.0])
    assert_allclose(only_global["global/w"], [0.0, 3.0])
    assert_array_equal(only_global["cluster/v"], trained["cluster/v"])
    assert only_global["cluster/v"].dtype == np.float32
    assert_array_equal(only_cluster["global/w"], trained["global/w"])
    assert_allclose(only_cluster["cluster/v"], [0.0])
    # without tier_of every key is corrupted, whatever tiers says
    assert_allclose(corrupt_parameters(sent, trained, flip["cluster"], rng)["global/w"], [0, 3])
    with pytest.raises(ConfigError, match="'local'"):
        AttackConfig("sign-flip", tiers="local")


def test_run_config_carries_attack_tiers_and_trust_normalize():
    from hierfedcea.config import RunConfig, with_overrides

    cfg = with_overrides(
        RunConfig(), {"attack.tiers": "cluster", "aggregation.trust-normalize": True}
    )
    assert cfg.attack.core().tiers == "cluster"
    assert cfg.strategy.hierfedcea_params(0.01).trust_normalize is True
    assert RunConfig().strategy.hierfedcea_params(0.01).trust_normalize is False
    with pytest.raises(ConfigError, match="'both'"):
        with_overrides(RunConfig(), {"attack.tiers": "both"})
