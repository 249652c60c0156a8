"""The vectorisable exp, sigmoid and tanh against numpy's libm-backed ufuncs."""

from __future__ import annotations

import numpy as np

from hierfedcea.sim.psychro import _es_kpa
from hierfedcea.sim.vecmath import bits_f64, exp, f64_bits, sigmoid, tanh


def test_exp_is_within_two_ulp_of_numpy_over_its_range() -> None:
    x = np.linspace(-708.0, 709.0, 400_001)
    rel = np.abs(exp(x) / np.exp(x) - 1.0)
    assert rel.max() <= 2.0 * np.finfo(np.float64).eps


def test_exp_clamps_instead_of_overflowing_or_going_subnormal() -> None:
    out = exp(np.array([-1e4, -745.0, 710.0, 1e4]))
    assert np.all(np.isfinite(out))
    assert out[0] == out[1] == exp(np.array([-708.0]))[0] > np.finfo(np.float64).tiny
    assert out[2] == out[3] == exp(np.array([709.0]))[0]


def test_sigmoid_and_tanh_match_their_definitions() -> None:
    a = np.linspace(-40.0, 40.0, 8001)
    np.testing.assert_allclose(sigmoid(a), 1.0 / (1.0 + np.exp(-a)), rtol=1e-15, atol=1e-300)
    np.testing.assert_allclose(tanh(a), np.tanh(a), rtol=0, atol=4e-16)


def test_bit_casts_round_trip() -> None:
    x = np.array([0.0, -0.0, 1.0, np.pi, 1e-300, -2.5e300])
    np.testing.assert_array_equal(bits_f64(f64_bits(x)), x)
    assert int(f64_bits(np.array([1.0]))[0]) == 0x3FF0000000000000


def test_numba_compiles_the_same_arithmetic() -> None:
    """The numba build (LLVM bitcasts, fast-math without reassociation) gives numpy's values."""
    import numba

    @numba.njit(fastmath={"nnan", "ninf", "nsz", "arcp", "contract", "afn"}, error_model="numpy")
    def run(x, out):  # type: ignore[no-untyped-def]
        for i in range(x.size):
            out[0, i] = exp(x[i])
            out[1, i] = sigmoid(x[i])
            out[2, i] = tanh(x[i])
            out[3, i] = _es_kpa(x[i])

    x = np.linspace(-50.0, 60.0, 10_001)
    out = np.empty((4, x.size))
    run(x, out)
    np.testing.assert_allclose(out[0], exp(x), rtol=4e-16)
    np.testing.assert_allclose(out[1], sigmoid(x), rtol=4e-16, atol=1e-300)
    np.testing.assert_allclose(out[2], tanh(x), rtol=0, atol=4e-16)
    np.testing.assert_allclose(out[3], _es_kpa(x), rtol=2e-15)  # FMA in the exponent
