"""Shared statistical helpers for the privacy tests.

Every statistical test states its false-alarm rate: ALPHA is the probability that a
correct implementation fails it (for seeded draws the outcome is then fixed; for the
CSPRNG it is the per-run flake rate).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

#: False-alarm rate of each statistical check.
ALPHA = 1e-6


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
