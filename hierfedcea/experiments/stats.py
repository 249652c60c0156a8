"""The statistics of the results report: confidence intervals, paired tests, time to a level.

Pure functions of numbers (no run outputs, no flwr): the report code gathers the numbers,
these functions do the maths, with scipy where scipy has it.

* :func:`mean_ci` — mean and two-sided Student-t confidence interval over seeds
  (``scipy.stats.t.interval`` on ``scipy.stats.sem``);
* :func:`paired_wilcoxon` — the Wilcoxon signed-rank test of paired observations
  (``scipy.stats.wilcoxon``, two-sided, zero differences dropped as in Wilcoxon's
  original method);
* :func:`paired_difference` — the mean paired difference ``a - b`` with its Student-t
  interval, and the verdict rule of every pairwise claim (:func:`difference_verdict`): an
  interval that spans zero is "no difference measured", never a win or a loss;
* :func:`kendalls_w` — Kendall's coefficient of concordance W of several rankings (e.g. the
  methods ranked by each seed), tie-corrected, with its chi-square p-value;
* :func:`rounds_to_threshold` — the first model round whose metric is below a level;
  :func:`rounds_to_relative` — below a fraction of the round-0 model's value;
* :func:`days_to_fraction` — the first day a performance reaches a fraction of a reference.

Why a t interval over seeds and not a bootstrap: the unit of replication of an experiment is
the seed (it draws the fleet, the initial model, the data and the noise; facilities of one
seed share one model, so they are not independent replicates).  With 2-5 seeds a bootstrap
of the seed differences has far less than its nominal coverage (with 5 values a percentile
bootstrap interval is too short), while the Student-t interval is exact when the per-seed
differences are normal and widens honestly with few seeds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats as st

from hierfedcea.errors import ConfigError

__all__ = [
    "HIGHER",
    "LOWER",
    "NO_DIFFERENCE",
    "KendallW",
    "MeanCI",
    "PairedDifference",
    "WilcoxonResult",
    "days_to_fraction",
    "difference_verdict",
    "kendalls_w",
    "mean_ci",
    "paired_difference",
    "paired_wilcoxon",
    "relative_change_pct",
    "rounds_to_gain",
    "rounds_to_relative",
    "rounds_to_threshold",
]

#: Verdicts of a paired difference ``a - b`` (see :func:`difference_verdict`).
LOWER, HIGHER, NO_DIFFERENCE = "lower", "higher", "no difference measured"


@dataclass(frozen=True)
class MeanCI:
    """A mean with its two-sided confidence interval.

    Attributes
    ----------
    mean : float
        Sample mean (NaN if no value).
    half_width : float
        Half-width of the interval (NaN with fewer than 2 values).
    n : int
        Number of finite values used.
    confidence : float
        Confidence level, e.g. 0.95.
    """

    mean: float
    half_width: float
    n: int
    confidence: float

    @property
    def low(self) -> float:
        """Lower end of the interval."""
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        """Upper end of the interval."""
        return self.mean + self.half_width


def _finite(values: Sequence[float] | np.ndarray) -> NDArray[np.float64]:
    a: NDArray[np.float64] = np.asarray(values, dtype=np.float64).ravel()
    return a[np.isfinite(a)]


def mean_ci(values: Sequence[float] | np.ndarray, confidence: float = 0.95) -> MeanCI:
    """Mean and Student-t confidence interval of the finite ``values``.

    The interval is ``mean +- t_{(1+c)/2, n-1} * s / sqrt(n)`` (``scipy.stats.t.interval``);
    with one value its half-width is NaN, with identical values 0.

    Raises
    ------
    ConfigError
        If ``confidence`` is not in (0, 1).
    """
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1). Found {confidence!r}")
    a = _finite(values)
    if a.size == 0:
        return MeanCI(math.nan, math.nan, 0, confidence)
    mean = float(a.mean())
    if a.size < 2:
        return MeanCI(mean, math.nan, 1, confidence)
    if np.ptp(a) == 0.0:  # identical values: no spread (sem would be rounding noise)
        return MeanCI(mean, 0.0, int(a.size), confidence)
    sem = float(st.sem(a))
    low, _ = st.t.interval(confidence, df=a.size - 1, loc=mean, scale=sem)
    return MeanCI(mean, mean - float(low), int(a.size), confidence)


@dataclass(frozen=True)
class WilcoxonResult:
    """A two-sided Wilcoxon signed-rank test of paired samples ``a`` and ``b``.

    Attributes
    ----------
    statistic : float
        scipy's statistic (the smaller of the signed-rank sums); NaN if not computable.
    pvalue : float
        Two-sided p-value; NaN if there are no non-zero differences.
    n_pairs : int
        Pairs with both values finite.
    n_nonzero : int
        Pairs with a non-zero difference (the ones the test ranks).
    median_difference : float
        Median of ``a - b`` over the finite pairs.
    """

    statistic: float
    pvalue: float
    n_pairs: int
    n_nonzero: int
    median_difference: float


def paired_wilcoxon(
    a: Sequence[float] | np.ndarray, b: Sequence[float] | np.ndarray
) -> WilcoxonResult:
    """Wilcoxon signed-rank test of ``a`` against ``b`` (same length, paired by position).

    Pairs where either value is not finite are dropped; zero differences are dropped before
    ranking (``zero_method="wilcox"``).  The null distribution is the exact one for at most
    50 non-zero differences without ties, the normal approximation (with scipy's tie
    correction) otherwise.  Chosen here, not left to scipy: scipy >= 1.15 answers small
    samples with ties by a permutation test over ``2^n`` sign flips, which takes seconds to
    minutes per call for the 20-50 pairs of a few seeds' facilities.

    Raises
    ------
    ConfigError
        If ``a`` and ``b`` differ in length.
    """
    x = np.asarray(a, dtype=float).ravel()
    y = np.asarray(b, dtype=float).ravel()
    if x.shape != y.shape:
        raise ConfigError(f"paired samples must have equal length. Found {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    d = x[keep] - y[keep]
    n_pairs = int(d.size)
    nonzero = int(np.count_nonzero(d))
    median = float(np.median(d)) if n_pairs else math.nan
    if nonzero == 0:
        return WilcoxonResult(math.nan, math.nan, n_pairs, 0, median)
    nz = np.abs(d[d != 0.0])
    exact = nonzero <= 50 and np.unique(nz).size == nz.size and nonzero == n_pairs
    res = st.wilcoxon(
        x[keep],
        y[keep],
        zero_method="wilcox",
        alternative="two-sided",
        method="exact" if exact else "approx",
    )
    return WilcoxonResult(float(res.statistic), float(res.pvalue), n_pairs, nonzero, median)


@dataclass(frozen=True)
class PairedDifference:
    """The mean of paired differences ``a - b`` with its two-sided Student-t interval.

    Attributes
    ----------
    mean : float
        Mean difference (NaN without pairs).
    low, high : float
        Ends of the interval (NaN with fewer than 2 pairs).
    n : int
        Pairs with both values finite.
    confidence : float
        Confidence level of the interval.
    """

    mean: float
    low: float
    high: float
    n: int
    confidence: float

    @property
    def verdict(self) -> str:
        """:data:`LOWER`, :data:`HIGHER` or :data:`NO_DIFFERENCE` (:func:`difference_verdict`)."""
        return difference_verdict(self.low, self.high)


def difference_verdict(low: float, high: float) -> str:
    """The verdict rule of a pairwise claim from the interval ``[low, high]`` of ``a - b``.

    :data:`LOWER` if the whole interval is below zero, :data:`HIGHER` if it is above zero,
    :data:`NO_DIFFERENCE` ("no difference measured") if it contains zero or is unknown (one
    pair, no pairs): an interval that spans zero is never reported as a win or a loss.
    """
    if not (math.isfinite(low) and math.isfinite(high)):
        return NO_DIFFERENCE
    if high < 0.0:
        return LOWER
    if low > 0.0:
        return HIGHER
    return NO_DIFFERENCE


def paired_difference(
    a: Sequence[float] | np.ndarray,
    b: Sequence[float] | np.ndarray,
    confidence: float = 0.95,
) -> PairedDifference:
    """Mean and Student-t interval of ``a - b``, paired by position.

    Pairs where either value is not finite are dropped.  The interval is :func:`mean_ci` of
    the differences (``t_{(1+c)/2, n-1} s_d / sqrt(n)``); identical differences give a
    zero-width interval.

    Raises
    ------
    ConfigError
        If ``a`` and ``b`` differ in length or ``confidence`` is not in (0, 1).
    """
    x = np.asarray(a, dtype=float).ravel()
    y = np.asarray(b, dtype=float).ravel()
    if x.shape != y.shape:
        raise ConfigError(f"paired samples must have equal length. Found {x.size} and {y.size}")
    keep = np.isfinite(x) & np.isfinite(y)
    ci = mean_ci(x[keep] - y[keep], confidence)
    return PairedDifference(ci.mean, ci.low, ci.high, ci.n, confidence)


@dataclass(frozen=True)
class KendallW:
    """Kendall's coefficient of concordance of ``raters`` rankings of ``objects`` objects.

    Attributes
    ----------
    w : float
        W in [0, 1], tie-corrected (1: every rater ranks alike; 0: no agreement); NaN when
        undefined (fewer than 2 raters or objects, or every rater ties everything).
    chi2 : float
        ``raters (objects - 1) W``, Friedman's tie-corrected chi-square.
    df : int
        ``objects - 1``.
    pvalue : float
        Upper tail of chi-square(df) at ``chi2`` (the large-sample test of W = 0).
    raters, objects : int
        Complete rankings used (rows with a missing value are dropped) and objects ranked.
    """

    w: float
    chi2: float
    df: int
    pvalue: float
    raters: int
    objects: int


def kendalls_w(scores: Sequence[Sequence[float]] | np.ndarray) -> KendallW:
    """Kendall's W of the rankings in the rows of ``scores`` (raters x objects).

    Each row (a rater, e.g. a seed) is ranked with average ranks for ties
    (``scipy.stats.rankdata``); a row with a non-finite value is dropped.  With ``R_j`` the
    rank sum of object j, ``S = sum_j (R_j - m (n + 1) / 2)^2`` and ``T_i = sum (t^3 - t)``
    over the tie groups of rater i::

        W = 12 S / (m^2 (n^3 - n) - m sum_i T_i)

    (Kendall and Babington Smith 1939; the tie correction of Kendall 1948), and
    ``chi2 = m (n - 1) W`` is Friedman's tie-corrected statistic
    (``scipy.stats.friedmanchisquare``), chi-square with ``n - 1`` degrees of freedom under
    the null of no agreement.  The direction of the scores does not matter.

    Raises
    ------
    ConfigError
        If ``scores`` is not two-dimensional.
    """
    x = np.asarray(scores, dtype=float)
    if x.ndim != 2:
        raise ConfigError(f"scores must be raters x objects (2-D). Found shape {x.shape}")
    x = x[np.all(np.isfinite(x), axis=1)]
    m, n = x.shape
    nan = KendallW(math.nan, math.nan, max(n - 1, 0), math.nan, int(m), int(n))
    if m < 2 or n < 2:
        return nan
    ranks = st.rankdata(x, axis=1, method="average")
    sums = ranks.sum(axis=0)
    s = float(np.sum((sums - m * (n + 1) / 2.0) ** 2))
    ties = 0.0
    for row in x:
        _, counts = np.unique(row, return_counts=True)
        ties += float(np.sum(counts.astype(float) ** 3 - counts))
    denominator = m * m * (n**3 - n) - m * ties
    if denominator <= 0.0:
        return nan
    w = 12.0 * s / denominator
    chi2 = m * (n - 1) * w
    return KendallW(w, chi2, n - 1, float(st.chi2.sf(chi2, n - 1)), int(m), int(n))


def rounds_to_threshold(
    model_rounds: Sequence[int], values: Sequence[float], threshold: float
) -> int | None:
    """The first model round whose value is strictly below ``threshold`` (None if never).

    Parameters
    ----------
    model_rounds : sequence of int
        Round of the model each value measures (0 = the initial model, r = the model after
        r aggregations), in any order.
    values : sequence of float
        The metric of that model (e.g. the fleet-mean RMSE of VPD, kPa); NaN never counts.
    threshold : float
        The level, same unit as ``values``.
    """
    if len(model_rounds) != len(values):
        raise ConfigError(
            f"need one value per round. Found {len(model_rounds)} rounds, {len(values)} values"
        )
    below = [
        int(r)
        for r, v in zip(model_rounds, values, strict=True)
        if math.isfinite(v) and v < threshold
    ]
    return min(below) if below else None


def rounds_to_relative(
    model_rounds: Sequence[int], values: Sequence[float], fraction: float = 0.9
) -> int | None:
    """The first model round whose value is below ``fraction`` x the first model round's.

    A threshold relative to the run's own round-0 model (the first model round evaluated):
    e.g. ``fraction = 0.9`` is "10 % better than where the run started".  None if never (or
    no finite value).
    """
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"fraction must be in (0, 1]. Found {fraction!r}")
    pairs = sorted(
        (int(r), float(v)) for r, v in zip(model_rounds, values, strict=True) if math.isfinite(v)
    )
    if not pairs:
        return None
    xs, ys = zip(*pairs, strict=True)
    return rounds_to_threshold(list(xs), list(ys), fraction * ys[0])


def rounds_to_gain(
    model_rounds: Sequence[int], values: Sequence[float], fraction: float = 0.9
) -> int | None:
    """The first model round that achieves ``fraction`` of the run's best improvement.

    With ``v0`` the value of the first model round and ``best`` the smallest value of the
    run, the first round with ``v0 - v >= fraction (v0 - best)``; None if the run never
    improves on its first model.  A convergence measure that needs no absolute target.
    """
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"fraction must be in (0, 1]. Found {fraction!r}")
    pairs = sorted(
        (int(r), float(v)) for r, v in zip(model_rounds, values, strict=True) if math.isfinite(v)
    )
    if not pairs:
        return None
    first = pairs[0][1]
    best = min(v for _, v in pairs)
    if best >= first:
        return None
    return next(r for r, v in pairs if first - v >= fraction * (first - best))


def days_to_fraction(
    days: Sequence[float],
    performance: Sequence[float],
    reference: Sequence[float],
    fraction: float = 0.85,
) -> float | None:
    """The first day on which ``performance >= fraction * reference`` (None if never).

    Parameters
    ----------
    days : sequence of float
        Day of each observation (e.g. days since the facility joined), in any order.
    performance, reference : sequence of float
        The newcomer's performance and the reference performance (e.g. the fleet average)
        at the same observations; larger is better.  NaN never counts.
    fraction : float
        Required share of the reference, in (0, 1] (paper: 0.85).
    """
    if not 0.0 < fraction <= 1.0:
        raise ConfigError(f"fraction must be in (0, 1]. Found {fraction!r}")
    if not len(days) == len(performance) == len(reference):
        raise ConfigError(
            "days, performance and reference must have equal length. Found "
            f"{len(days)}, {len(performance)}, {len(reference)}"
        )
    hits = [
        float(d)
        for d, p, ref in zip(days, performance, reference, strict=True)
        if math.isfinite(p) and math.isfinite(ref) and p >= fraction * ref
    ]
    return min(hits) if hits else None


def relative_change_pct(value: float, reference: float) -> float:
    """``100 * (value - reference) / reference`` (NaN if the reference is 0 or not finite)."""
    if not (math.isfinite(value) and math.isfinite(reference)) or reference == 0.0:
        return math.nan
    return 100.0 * (value - reference) / reference
