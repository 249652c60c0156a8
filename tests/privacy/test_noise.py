"""Random sources and Poisson sampling: distributions checked statistically (rate ALPHA)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from scipy import stats

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.noise import (
    SecureRandom,
    TorchRandom,
    make_random_source,
    poisson_indices,
)
from tests.privacy._stats import ALPHA, assert_normal, assert_std


def test_torch_source_is_reproducible_and_secure_is_not_seedable() -> None:
    a = TorchRandom(torch.Generator().manual_seed(3))
    b = TorchRandom(torch.Generator().manual_seed(3))
    torch.testing.assert_close(a.normal(5), b.normal(5), rtol=0, atol=0)
    assert not a.secure
    src = make_random_source(secure=True, generator=None)
    assert isinstance(src, SecureRandom)
    assert src.secure
    with pytest.raises(ConfigError, match="cannot be seeded"):
        make_random_source(secure=True, generator=torch.Generator())
    with pytest.raises(ConfigError, match=re.escape("torch.Generator")):
        TorchRandom(np.random.default_rng(0))  # type: ignore[arg-type]


@pytest.mark.parametrize("source", [SecureRandom(), TorchRandom(torch.Generator().manual_seed(0))])
def test_normal_draws_are_standard_normal(source: SecureRandom | TorchRandom) -> None:
    x = source.normal(200_000).numpy()
    assert x.dtype == np.float32
    assert abs(x.mean()) < stats.norm.ppf(1 - ALPHA / 2) / np.sqrt(x.size)
    assert_std(x, 1.0)
    assert_normal(x, 1.0)


def test_secure_uniforms_are_uniform_on_unit_interval() -> None:
    u = SecureRandom().uniform(100_000).numpy()
    assert u.dtype == np.float64
    assert u.min() >= 0.0
    assert u.max() < 1.0
    assert stats.kstest(u, "uniform").pvalue > ALPHA
    # 53-bit fractions: all multiples of 2^-53
    assert np.all(np.floor(u * 2.0**53) == u * 2.0**53)


@pytest.mark.parametrize("source", [SecureRandom(), TorchRandom(torch.Generator().manual_seed(1))])
def test_poisson_sample_is_independent_bernoulli(source: SecureRandom | TorchRandom) -> None:
    n, q, draws = 500, 0.03, 4000
    counts = np.zeros(n)
    sizes = np.zeros(draws)
    adjacent = 0
    for k in range(draws):
        idx = poisson_indices(source, n, q).numpy()
        assert np.all(np.diff(idx) > 0)
        assert idx.min(initial=0) >= 0
        assert idx.max(initial=0) < n
        mask = np.zeros(n, dtype=bool)
        mask[idx] = True
        counts += mask
        sizes[k] = idx.size
        adjacent += int(np.sum(mask[1:] & mask[:-1]))
    # Every check below has false-alarm rate ALPHA for a correct sampler (the SecureRandom
    # case is a flake rate per CI run; see tests/privacy/_stats.py).
    # each record's inclusion count ~ Binomial(draws, q): chi-square over records (counts of
    # different records are independent; their excess kurtosis, 0.007, moves the 1e-9 tail
    # by a factor ~1.1)
    expected = draws * q
    chi = float(np.sum((counts - expected) ** 2 / (expected * (1 - q))))
    assert chi < stats.chi2.ppf(1 - ALPHA, df=n)
    # batch size ~ Binomial(n, q): its mean and variance
    assert abs(sizes.mean() - n * q) < stats.norm.ppf(1 - ALPHA / 2) * np.sqrt(
        n * q * (1 - q) / draws
    )
    # (draws - 1) s^2 / sigma^2 is chi2(draws - 1) only for normal data; the binomial's
    # excess kurtosis kappa inflates Var(s^2) by c = 1 + kappa / 2 (2.8 % here, which made
    # the plain chi-square's two-sided 1e-6 test fail at ~1.4e-6). Matching mean and
    # variance (Satterthwaite): stat / c ~ chi2((draws - 1) / c). It still flags a batch-size
    # variance off by 15 % (a fixed-size batch has none; correlated inclusions change it).
    kappa = (1 - 6 * q * (1 - q)) / (n * q * (1 - q))
    c = 1 + kappa * (draws - 1) / (2 * draws)
    stat = (draws - 1) * sizes.var(ddof=1) / (n * q * (1 - q)) / c
    df = (draws - 1) / c
    assert stats.chi2.ppf(ALPHA / 2, df) < stat < stats.chi2.ppf(1 - ALPHA / 2, df)
    # neighbours included together at rate q^2 (independence along the gaps). The pairs
    # (i, i+1) and (i+1, i+2) share a record: Var = (n-1) q^2 (1-q^2) + 2 (n-2) (q^3 - q^4)
    # per draw (5.8 % above the independent-pairs variance). A count of mean ~1,800 is
    # right-skewed: at 6.1 sd its upper tail is ~2.3x the normal one (as a Poisson of that
    # mean), ~1.3e-9 two-sided.
    # Still caught: a neighbour-pair rate off by 15 % (gaps that never let neighbours in give
    # 0); the old bound, twice the 1e-6 z for a variance 'at most ~4x', needed 23 %.
    pairs = draws * (n - 1)
    var = draws * ((n - 1) * q**2 * (1 - q**2) + 2 * (n - 2) * (q**3 - q**4))
    z = (adjacent - pairs * q**2) / np.sqrt(var)
    assert abs(z) < stats.norm.ppf(1 - ALPHA / 2)


def test_poisson_edge_cases() -> None:
    src = TorchRandom(torch.Generator().manual_seed(0))
    torch.testing.assert_close(poisson_indices(src, 7, 1.0), torch.arange(7))
    assert poisson_indices(src, 0, 0.5).numel() == 0
    with pytest.raises(ConfigError, match=re.escape("0.0")):
        poisson_indices(src, 10, 0.0)
    with pytest.raises(ConfigError, match=re.escape("1.5")):
        poisson_indices(src, 10, 1.5)
