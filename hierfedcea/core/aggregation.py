"""Weighted means, cosine similarities and FLTrust-style trust weighting of updates.

Every function here works on flat float64 vectors (one row per facility); the tier layout
(:class:`hierfedcea.tiers.TierLayout`) turns named parameter arrays into such rows.

The trust-weighted tier-1 aggregate of the paper, eq. (5)::

    TS_k  = max(0, cos(Δ_k, g_ref))
    Δ     = Σ_k TS_k n_k Δ_k / Σ_i TS_i n_i

follows FLTrust (Cao et al., NDSS 2021) with data-size weights.  ``g_ref`` must point in the
direction of an honest *update* (a parameter change, i.e. ``-lr`` times a reference gradient,
as in FLTrust's server update): the paper calls it a "reference gradient", but an honest update
is anti-aligned with the gradient, so a literal gradient would give every honest facility a
score of 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError

__all__ = [
    "TrustAggregate",
    "cosine_matrix",
    "cosine_similarity",
    "trust_scores",
    "trust_weighted_delta",
    "weighted_mean",
]

FloatArray = NDArray[np.float64]


def _as_matrix(vectors: ArrayLike, what: str) -> FloatArray:
    """Return ``vectors`` as a finite float64 (k, d) matrix or raise :class:`ConfigError`."""
    m = np.asarray(vectors, dtype=np.float64)
    if m.ndim != 2:
        raise ConfigError(f"{what} must be a 2-D array (k, d). Found shape {m.shape}")
    bad = np.flatnonzero(~np.isfinite(m).all(axis=1))
    if bad.size:
        raise ConfigError(f"{what} must be finite; rows {bad.tolist()} are not")
    return m


def _check_weights(weights: ArrayLike, k: int) -> FloatArray:
    """Return ``weights`` as a float64 (k,) vector, finite, >= 0 and with a positive sum."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (k,):
        raise ConfigError(f"weights must have shape ({k},). Found shape {w.shape}: {w.tolist()!r}")
    if not np.isfinite(w).all() or (w < 0).any():
        raise ConfigError(f"weights must be finite and >= 0. Found {w.tolist()!r}")
    if not w.sum() > 0:
        raise ConfigError(f"weights must have a positive sum. Found {w.tolist()!r}")
    return w


def weighted_mean(vectors: ArrayLike, weights: ArrayLike) -> FloatArray:
    """Weighted mean of the rows of ``vectors``: ``Σ_k w_k v_k / Σ_k w_k``.

    Parameters
    ----------
    vectors : array_like, shape (k, d)
        One row per facility; must be finite.
    weights : array_like, shape (k,)
        Finite, non-negative, with a positive sum (e.g. numbers of examples).

    Returns
    -------
    ndarray of float64, shape (d,)

    Raises
    ------
    ConfigError
        If the weights are negative, not finite, sum to 0 or do not match the rows (the
        message lists the weights), or a row of ``vectors`` is not finite.
    """
    m = _as_matrix(vectors, "vectors")
    w = _check_weights(weights, m.shape[0])
    return np.asarray(w @ m / w.sum(), dtype=np.float64)


def cosine_matrix(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Cosine similarities of every row of ``a`` with every row of ``b``.

    Parameters
    ----------
    a : array_like, shape (k, d)
    b : array_like, shape (m, d)

    Returns
    -------
    ndarray of float64, shape (k, m)
        ``cos(a_i, b_j)`` clipped to [-1, 1]; 0 where either row has norm 0.
    """
    a2 = _as_matrix(a, "a")
    b2 = _as_matrix(b, "b")
    if a2.shape[1] != b2.shape[1]:
        raise ConfigError(
            f"vectors must have the same length. Found {a2.shape[1]} and {b2.shape[1]}"
        )
    na = np.linalg.norm(a2, axis=1)
    nb = np.linalg.norm(b2, axis=1)
    denom = np.outer(na, nb)
    dots = a2 @ b2.T
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.where(denom > 0, dots / np.where(denom > 0, denom, 1.0), 0.0)
    return np.clip(cos, -1.0, 1.0)


def cosine_similarity(a: ArrayLike, b: ArrayLike) -> float:
    """Cosine similarity of two vectors; 0 when either has norm 0.

    Parameters
    ----------
    a, b : array_like, shape (d,)
    """
    a1 = np.asarray(a, dtype=np.float64)
    b1 = np.asarray(b, dtype=np.float64)
    if a1.ndim != 1 or b1.ndim != 1:
        raise ConfigError(f"vectors must be 1-D. Found shapes {a1.shape} and {b1.shape}")
    return float(cosine_matrix(a1[None, :], b1[None, :])[0, 0])


def trust_scores(updates: ArrayLike, g_ref: ArrayLike) -> FloatArray:
    """FLTrust trust scores ``TS_k = max(0, cos(update_k, g_ref))``.

    Parameters
    ----------
    updates : array_like, shape (k, d)
        One update (parameter change) per facility.
    g_ref : array_like, shape (d,)
        Reference update direction (see the module docstring).

    Returns
    -------
    ndarray of float64, shape (k,), values in [0, 1]
    """
    ref = np.asarray(g_ref, dtype=np.float64)
    if ref.ndim != 1:
        raise ConfigError(f"g_ref must be 1-D. Found shape {ref.shape}")
    return np.maximum(cosine_matrix(updates, ref[None, :])[:, 0], 0.0)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class TrustAggregate:
    """Outcome of :func:`trust_weighted_delta`.

    Attributes
    ----------
    delta : ndarray of float64, shape (d,), or None
        ``Σ_k TS_k n_k Δ_k / Σ_i TS_i n_i``; ``None`` when every trust score is 0 (no trusted
        update: the caller keeps the previous global tier).
    scores : ndarray of float64, shape (k,)
        Trust scores ``TS_k`` in [0, 1].
    weights : ndarray of float64, shape (k,)
        Normalised aggregation weights ``TS_k n_k / Σ_i TS_i n_i`` (all 0 without a trusted
        update).
    """

    delta: FloatArray | None
    scores: FloatArray
    weights: FloatArray

    @property
    def trusted(self) -> bool:
        """Whether at least one update had a positive trust score."""
        return self.delta is not None


def trust_weighted_delta(
    updates: ArrayLike,
    num_examples: ArrayLike | Sequence[float],
    g_ref: ArrayLike,
    *,
    normalize: bool = False,
) -> TrustAggregate:
    """Trust- and data-weighted mean update (paper eq. (5), FLTrust style).

    Parameters
    ----------
    updates : array_like, shape (k, d)
        Tier updates Δ_k (returned minus sent parameters).
    num_examples : array_like, shape (k,)
        Numbers of local examples n_k (finite, >= 0).
    g_ref : array_like, shape (d,)
        Reference update direction.
    normalize : bool
        Rescale every update to the norm of ``g_ref`` before averaging, as FLTrust does
        (``Δ_k ||g_ref|| / ||Δ_k||``), so that a facility cannot gain influence by inflating
        a well-aligned update.  The paper's eq. (5) does not (default False).

    Returns
    -------
    TrustAggregate
        With ``delta is None`` when every trust score is 0.
    """
    m = _as_matrix(updates, "updates")
    n = np.asarray(num_examples, dtype=np.float64)
    if n.shape != (m.shape[0],) or not np.isfinite(n).all() or (n < 0).any():
        raise ConfigError(
            f"num_examples must be {m.shape[0]} finite values >= 0. Found {n.tolist()!r}"
        )
    scores = trust_scores(m, g_ref)
    raw = scores * n
    total = raw.sum()
    if not total > 0:
        return TrustAggregate(delta=None, scores=scores, weights=np.zeros_like(raw))
    if normalize:
        norms = np.linalg.norm(m, axis=1)
        ref_norm = float(np.linalg.norm(np.asarray(g_ref, dtype=np.float64)))
        # a zero update has score 0, so its (arbitrary) factor 0 never matters
        factor = np.divide(ref_norm, norms, out=np.zeros_like(norms), where=norms > 0)
        m = m * factor[:, None]
    return TrustAggregate(delta=weighted_mean(m, raw), scores=scores, weights=raw / total)
