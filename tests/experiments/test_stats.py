"""The report's statistics against scipy and hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from hierfedcea.errors import ConfigError
from hierfedcea.experiments.stats import (
    days_to_fraction,
    mean_ci,
    paired_wilcoxon,
    relative_change_pct,
    rounds_to_threshold,
)


def test_mean_ci_is_the_student_t_interval():
    values = [0.071, 0.068, 0.075, 0.066, 0.070]
    ci = mean_ci(values)
    a = np.asarray(values)
    half = st.t.ppf(0.975, df=4) * a.std(ddof=1) / math.sqrt(5)  # textbook formula
    assert ci.mean == pytest.approx(a.mean())
    assert ci.half_width == pytest.approx(half)
    assert (ci.low, ci.high) == pytest.approx((a.mean() - half, a.mean() + half))
    assert ci.n == 5


def test_mean_ci_edge_cases():
    one = mean_ci([0.07])
    assert one.mean == 0.07
    assert math.isnan(one.half_width)
    assert one.n == 1
    same = mean_ci([0.1, 0.1, 0.1])
    assert same.half_width == 0.0
    empty = mean_ci([math.nan])
    assert empty.n == 0
    assert math.isnan(empty.mean)
    assert mean_ci([1.0, 2.0, math.nan, 3.0]).n == 3  # non-finite values are dropped
    with pytest.raises(ConfigError, match="confidence"):
        mean_ci([1.0, 2.0], confidence=1.0)


def test_wilcoxon_matches_scipy_and_the_exact_null():
    rng = np.random.default_rng(3)
    a = rng.normal(0.07, 0.01, 40)
    b = a + rng.normal(0.002, 0.004, 40)
    res = paired_wilcoxon(a, b)
    ref = st.wilcoxon(a, b)
    assert res.pvalue == pytest.approx(ref.pvalue)
    assert res.statistic == pytest.approx(ref.statistic)
    assert res.n_pairs == 40
    assert res.median_difference == pytest.approx(np.median(a - b))
    # five positive differences: the exact two-sided p is 2 / 2^5
    exact = paired_wilcoxon([1.0, 2.0, 3.0, 4.0, 5.5], [0.0] * 5)
    assert exact.pvalue == pytest.approx(2 / 32)


def test_wilcoxon_drops_non_finite_pairs_and_zero_differences():
    res = paired_wilcoxon([1.0, 2.0, math.nan, 3.0, 5.0], [1.0, 1.0, 0.0, 1.0, 1.0])
    assert res.n_pairs == 4
    assert res.n_nonzero == 3
    none = paired_wilcoxon([1.0, 2.0], [1.0, 2.0])
    assert math.isnan(none.pvalue)
    assert none.n_nonzero == 0
    with pytest.raises(ConfigError, match="equal length"):
        paired_wilcoxon([1.0], [1.0, 2.0])


def test_rounds_to_threshold():
    rounds = [0, 1, 2, 3, 4]
    values = [0.14, 0.12, 0.10, 0.095, 0.09]
    assert rounds_to_threshold(rounds, values, 0.10) == 3  # strictly below
    assert rounds_to_threshold(rounds[::-1], values[::-1], 0.10) == 3  # order does not matter
    assert rounds_to_threshold(rounds, values, 0.05) is None
    assert rounds_to_threshold([0, 1], [math.nan, 0.01], 0.1) == 1
    with pytest.raises(ConfigError, match="one value per round"):
        rounds_to_threshold([0, 1], [0.1], 0.1)


def test_days_to_fraction():
    days = [0.0, 1.0, 2.0, 3.0]
    mine = [0.50, 0.70, 0.86, 0.90]
    fleet = [1.0, 1.0, 1.0, 1.0]
    assert days_to_fraction(days, mine, fleet, 0.85) == 2.0
    assert days_to_fraction(days, mine, fleet, 0.95) is None
    # the reference moves: 0.85 x 0.8 = 0.68 is reached on day 1
    assert days_to_fraction(days, mine, [0.8] * 4, 0.85) == 1.0
    with pytest.raises(ConfigError, match="fraction"):
        days_to_fraction(days, mine, fleet, 0.0)


def test_relative_change():
    assert relative_change_pct(0.11, 0.10) == pytest.approx(10.0)
    assert math.isnan(relative_change_pct(1.0, 0.0))


def test_busy_seconds_merges_overlapping_runs():
    from hierfedcea.experiments.summarize import busy_seconds

    runs = [
        {"started_at": 0.0, "wall_seconds": 100.0},  # a flwr run
        {"started_at": 10.0, "wall_seconds": 50.0},  # the pooled baselines beside it
        {"started_at": 1000.0, "wall_seconds": 20.0},  # a later invocation
    ]
    assert busy_seconds(runs) == 120.0
    assert busy_seconds([]) == 0.0


def test_rounds_to_gain():
    from hierfedcea.experiments.stats import rounds_to_gain

    # improvement 0.10 -> 0.05 (gain 0.05); 90 % of it is reached at 0.055
    rounds, values = [0, 1, 2, 3, 4], [0.10, 0.08, 0.054, 0.05, 0.051]
    assert rounds_to_gain(rounds, values, 0.9) == 2
    assert rounds_to_gain(rounds, values, 1.0) == 3
    assert rounds_to_gain([0, 1], [0.05, 0.06], 0.9) is None  # never better than round 0
