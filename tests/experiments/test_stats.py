"""The report's statistics against scipy and hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from hierfedcea.errors import ConfigError
from hierfedcea.experiments.stats import (
    NO_DIFFERENCE,
    days_to_fraction,
    difference_verdict,
    kendalls_w,
    mean_ci,
    paired_difference,
    paired_wilcoxon,
    relative_change_pct,
    rounds_to_relative,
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


def test_wilcoxon_with_ties_is_the_normal_approximation():
    # 12 identical differences (ties): the normal approximation with scipy's tie
    # correction, not a permutation test over 2^12 sign flips
    d = np.full(12, 0.001)
    res = paired_wilcoxon(0.07 + d, np.full(12, 0.07))
    ref = st.wilcoxon(0.07 + d, np.full(12, 0.07), method="approx")
    assert res.pvalue == pytest.approx(ref.pvalue)
    n = 12  # all ranks tied at 6.5: T+ = 78, sd = sqrt(n(n+1)(2n+1)/24 - sum(t^3 - t)/48)
    z = (78 - n * (n + 1) / 4) / math.sqrt(n * (n + 1) * (2 * n + 1) / 24 - (n**3 - n) / 48)
    assert res.pvalue == pytest.approx(2 * st.norm.sf(z))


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


def test_kendalls_w_hand_computed_without_ties():
    # 3 raters rank 4 objects: rank sums 4, 6, 8, 12 around m (n + 1) / 2 = 7.5, so
    # S = 12.25 + 2.25 + 0.25 + 20.25 = 35 and W = 12 S / (m^2 (n^3 - n)) = 420 / 540 = 7/9
    w = kendalls_w([[1, 2, 3, 4], [1, 3, 2, 4], [2, 1, 3, 4]])
    assert w.w == pytest.approx(7 / 9)
    assert w.chi2 == pytest.approx(7.0)  # m (n - 1) W
    assert w.df == 3
    assert w.pvalue == pytest.approx(st.chi2.sf(7.0, 3))
    assert (w.raters, w.objects) == (3, 4)
    # scores, not ranks: any monotone transform of a rater's scores, and reversing every
    # rater's direction, leave W unchanged
    scores = [[0.07, 0.08, 0.09, 0.2], [0.01, 0.5, 0.3, 0.9], [0.6, 0.5, 0.7, 0.8]]
    assert kendalls_w(scores).w == pytest.approx(7 / 9)
    assert kendalls_w(-np.asarray(scores)).w == pytest.approx(7 / 9)
    assert kendalls_w([[1, 2, 3], [1, 2, 3]]).w == pytest.approx(1.0)  # perfect agreement
    assert kendalls_w([[1, 2], [2, 1]]).w == pytest.approx(0.0)  # opposite rankings


def test_kendalls_w_with_ties_hand_computed():
    # rater 1 ties objects 1 and 2: ranks 1.5, 1.5, 3; rater 2: 1, 2, 3. Rank sums 2.5, 3.5, 6
    # around 4: S = 6.5. Tie term T = 2^3 - 2 = 6. W = 12 S / (m^2 (n^3 - n) - m T)
    # = 78 / (96 - 12) = 13/14 (78 / 96 without the correction)
    w = kendalls_w([[0.1, 0.1, 0.2], [1.0, 2.0, 3.0]])
    assert w.w == pytest.approx(13 / 14)
    assert w.chi2 == pytest.approx(2 * 2 * 13 / 14)


def test_kendalls_w_is_friedmans_chi_square_scaled():
    rng = np.random.default_rng(3)
    for m, n, ties in [(5, 9, False), (4, 6, True), (10, 3, True)]:
        x = rng.normal(size=(m, n)) + np.arange(n) * 0.3
        if ties:
            x = np.round(x, 0)  # many ties
        w = kendalls_w(x)
        # scipy's Friedman test takes one sample per object (column), blocks = raters
        chi2, p = st.friedmanchisquare(*x.T)
        assert w.chi2 == pytest.approx(chi2)
        assert w.w == pytest.approx(chi2 / (m * (n - 1)))
        assert w.pvalue == pytest.approx(p)
        assert 0.0 <= w.w <= 1.0


def test_kendalls_w_edge_cases():
    one = kendalls_w([[1.0, 2.0, 3.0]])
    assert math.isnan(one.w)
    assert one.raters == 1
    # a rater with a missing value is dropped, not imputed
    dropped = kendalls_w([[1, 2, 3], [1, 2, math.nan], [1, 2, 3]])
    assert dropped.raters == 2
    assert dropped.w == pytest.approx(1.0)
    assert math.isnan(kendalls_w([[1, 1], [2, 2]]).w)  # every rater ties everything
    with pytest.raises(ConfigError, match="2-D"):
        kendalls_w([1.0, 2.0])


def test_paired_difference_is_the_t_interval_of_the_differences():
    a = [0.070, 0.068, 0.080, 0.066, 0.071]
    b = [0.072, 0.071, 0.079, 0.070, 0.075]
    d = paired_difference(a, b)
    diffs = np.subtract(a, b)
    low, high = st.t.interval(0.95, 4, loc=diffs.mean(), scale=st.sem(diffs))
    assert d.mean == pytest.approx(diffs.mean())
    assert (d.low, d.high) == pytest.approx((low, high))
    assert d.n == 5
    # scipy's paired t-test agrees: p < 0.05 exactly when the 95 % interval excludes 0
    p = st.ttest_rel(a, b).pvalue
    assert (p < 0.05) == (d.high < 0 or d.low > 0)
    assert d.verdict == ("lower" if d.high < 0 else NO_DIFFERENCE)


def test_the_verdict_rule_never_calls_an_interval_spanning_zero_a_win():
    assert difference_verdict(-0.03, -0.01) == "lower"
    assert difference_verdict(0.01, 0.02) == "higher"
    assert difference_verdict(-0.01, 0.02) == NO_DIFFERENCE
    assert difference_verdict(0.0, 0.02) == NO_DIFFERENCE  # touching zero is not excluding it
    assert difference_verdict(math.nan, math.nan) == NO_DIFFERENCE
    one = paired_difference([0.05], [0.07])  # one seed: a difference, no interval
    assert one.mean == pytest.approx(-0.02)
    assert one.verdict == NO_DIFFERENCE
    wide = paired_difference([0.05, 0.09], [0.07, 0.06])
    assert wide.verdict == NO_DIFFERENCE
    same = paired_difference([0.05, 0.06], [0.06, 0.07])  # identical differences
    assert (same.low, same.high) == pytest.approx((-0.01, -0.01))
    assert same.verdict == "lower"
    dropped = paired_difference([0.05, math.nan, 0.06], [0.06, 0.07, 0.07])
    assert dropped.n == 2
    with pytest.raises(ConfigError, match="equal length"):
        paired_difference([1.0], [1.0, 2.0])


def test_rounds_to_relative_uses_the_round0_model():
    rounds = [3, 0, 1, 2]  # any order
    values = [0.08, 0.10, 0.095, 0.089]
    assert rounds_to_relative(rounds, values, 0.9) == 2  # 0.089 < 0.09
    assert rounds_to_relative(rounds, values, 0.5) is None
    assert rounds_to_relative([0, 1], [math.nan, 0.1], 0.9) is None  # round 1 is the first
    assert rounds_to_relative([], [], 0.9) is None
    with pytest.raises(ConfigError, match="fraction"):
        rounds_to_relative([0], [0.1], 0.0)
