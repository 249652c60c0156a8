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
