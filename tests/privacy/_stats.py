"""Shared statistical helpers for the privacy tests.

Every statistical test states its false-alarm rate: ALPHA is the probability that a
correct implementation fails one check.  For seeded draws the outcome is then fixed (a
test that passes keeps passing); for draws from OS entropy (``SecureRandom``, a secret
generator) it is a flake rate per CI run, so it must be tiny for the whole suite, not for
one check: ``tests/privacy/test_noise.py`` makes 8 checks on CSPRNG draws, so at 1e-9 the
suite's chance of a false failure is about 1e-8 per run (1e-6 per check gave ~1e-5).

At 1e-9 the checks keep their power: e.g. ``assert_std`` on n = 200,000 draws accepts a
standard deviation within +-1.0 % of ``sigma`` (n = 27,000: +-2.6 %); the wrong
multipliers these tests target (z C instead of z C / B, a tier's sigma swapped with
another's, a half-sum of 3 instead of 4 normals: -13 %) are far outside that.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

#: False-alarm rate of each statistical check.
ALPHA = 1e-9


def assert_std(samples: np.ndarray, sigma: float, alpha: float = ALPHA) -> None:
    """Two-sided chi-square test that zero-mean ``samples`` have standard deviation ``sigma``.

    sum(x^2) / sigma^2 ~ chi2(n) for n i.i.d. N(0, sigma^2) draws.
    """
    x = np.asarray(samples, dtype=np.float64).ravel()
    stat = float(np.sum(x**2) / sigma**2)
    lo, hi = stats.chi2.ppf([alpha / 2, 1 - alpha / 2], df=x.size)
    assert lo <= stat <= hi, f"std {np.sqrt(stat / x.size) * sigma:.6g} vs {sigma:.6g}"


def assert_normal(samples: np.ndarray, sigma: float, alpha: float = ALPHA) -> None:
    """Kolmogorov-Smirnov test of ``samples`` against N(0, sigma^2)."""
    x = np.asarray(samples, dtype=np.float64).ravel()
    p = stats.kstest(x / sigma, "norm").pvalue
    assert p > alpha, f"KS p-value {p:.3g}"
