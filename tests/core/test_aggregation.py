from fractions import Fraction

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal
from scipy.spatial.distance import cdist, cosine

from hierfedcea.core import (
    cosine_matrix,
    cosine_similarity,
    trust_scores,
    trust_weighted_delta,
    weighted_mean,
)
from hierfedcea.errors import ConfigError


def test_weighted_mean_matches_np_average():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(7, 11))
    w = rng.uniform(0, 100, size=7)
    assert_allclose(weighted_mean(v, w), np.average(v, axis=0, weights=w), rtol=1e-12)


def test_weighted_mean_exact_rational_case():
    v = [[1, 2, -3], [4, 0, 5], [7, 8, 9]]
    w = [1, 0, 3]
    exact = [
        sum(Fraction(w[k]) * Fraction(v[k][j]) for k in range(3)) / sum(map(Fraction, w))
        for j in range(3)
    ]
    assert_array_equal(weighted_mean(v, w), [float(x) for x in exact])  # 22/4, 26/4, 24/4


@pytest.mark.parametrize(
    "weights",
    [[1.0, -1.0, 2.0], [1.0, float("nan"), 2.0], [1.0, float("inf"), 2.0], [0.0, 0.0, 0.0], [1.0]],
)
def test_weighted_mean_rejects_bad_weights_and_names_them(weights):
    with pytest.raises(ConfigError, match="weights") as info:
        weighted_mean(np.ones((3, 2)), weights)
    assert repr([float(x) for x in weights]) in str(info.value)


def test_weighted_mean_rejects_non_finite_rows():
    v = np.ones((3, 2))
    v[1, 0] = np.nan
    with pytest.raises(ConfigError, match=r"rows \[1\]"):
        weighted_mean(v, [1, 1, 1])


def test_cosine_similarity_matches_scipy():
    rng = np.random.default_rng(2)
    for _ in range(20):
        a, b = rng.normal(size=(2, 9))
        assert cosine_similarity(a, b) == pytest.approx(1.0 - cosine(a, b), abs=1e-12)


def test_cosine_similarity_is_zero_for_a_zero_vector():
    assert cosine_similarity(np.zeros(3), [1.0, 2.0, 3.0]) == 0.0
    assert cosine_similarity([1.0, 2.0, 3.0], np.zeros(3)) == 0.0
    assert cosine_similarity(np.zeros(0), np.zeros(0)) == 0.0


def test_cosine_matrix_matches_scipy_cdist():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(5, 4)), rng.normal(size=(3, 4))
    assert_allclose(cosine_matrix(a, b), 1.0 - cdist(a, b, "cosine"), atol=1e-12)


def test_trust_scores_clip_negative_cosines_to_zero():
    ts = trust_scores([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [-1.0, -1.0]], [1.0, 1.0])
    assert_allclose(ts, [2**-0.5, 2**-0.5, 0.0, 0.0], rtol=1e-15)


def test_trust_weighted_delta_hand_computed():
    # scores 1/sqrt2, 1/sqrt2, 0; TS*n = .707, 2.121, 0 -> weights 1/4, 3/4, 0
    agg = trust_weighted_delta([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]], [1, 3, 5], [1.0, 1.0])
    assert agg.trusted
    assert_allclose(agg.weights, [0.25, 0.75, 0.0], rtol=1e-15)
    assert agg.delta is not None
    assert_allclose(agg.delta, [0.25, 0.75], rtol=1e-15)


def test_trust_is_invariant_to_the_scale_of_g_ref():
    rng = np.random.default_rng(4)
    u, n, g = rng.normal(size=(6, 5)), rng.uniform(1, 9, 6), rng.normal(size=5)
    a, b = trust_weighted_delta(u, n, g), trust_weighted_delta(u, n, 7.5 * g)
    assert_allclose(a.scores, b.scores, rtol=1e-14)
    if a.delta is not None:
        assert b.delta is not None
        assert_allclose(a.delta, b.delta, rtol=1e-14)


def test_all_zero_trust_is_an_explicit_no_trusted_update():
    agg = trust_weighted_delta([[-1.0, 0.0], [0.0, -2.0]], [10, 20], [1.0, 1.0])
    assert not agg.trusted
    assert agg.delta is None
    assert_array_equal(agg.scores, [0.0, 0.0])
    assert_array_equal(agg.weights, [0.0, 0.0])


def test_trust_weighted_delta_rejects_bad_num_examples():
    with pytest.raises(ConfigError, match=r"-1\.0"):
        trust_weighted_delta(np.ones((2, 2)), [1.0, -1.0], [1.0, 0.0])


def test_normalize_rescales_updates_to_the_reference_norm_like_fltrust():
    g = np.array([3.0, 4.0])  # norm 5
    u = np.array([[1.0, 0.0], [0.0, 1000.0], [-1.0, 0.0]])  # the second is boosted
    n = np.array([1.0, 1.0, 1.0])
    ts = np.array([0.6, 0.8, 0.0])  # cos with g
    plain = trust_weighted_delta(u, n, g)
    fltrust = trust_weighted_delta(u, n, g, normalize=True)
    assert_allclose(plain.scores, ts, rtol=1e-15)
    assert plain.delta is not None
    assert fltrust.delta is not None
    assert_allclose(plain.delta, (0.6 * u[0] + 0.8 * u[1]) / 1.4, rtol=1e-15)
    assert_allclose(
        fltrust.delta, (0.6 * np.array([5.0, 0.0]) + 0.8 * np.array([0.0, 5.0])) / 1.4, rtol=1e-15
    )
    assert np.linalg.norm(fltrust.delta) <= 5.0
