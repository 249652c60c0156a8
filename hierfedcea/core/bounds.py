"""Bounded influence: how far one facility's reply can move a tier, and how much it can weigh.

Validation (:mod:`~hierfedcea.core.validation`) rejects replies that are malformed (NaN, Inf,
wrong shapes, missing keys); a reply can still be well-formed and absurd: an update a
million times the honest size, or ``num-examples = 1e12``.  Trust weighting does not stop
either: a cosine is blind to the norm, and a weight ``TS_k n_k`` grows with ``n_k``.  This
module bounds both, per round and per tier, before anything is averaged:

Update norms
    For each shared tier, the bound of the round is
    ``B = min(median_factor * median_k ||Δ_k||, max_norm)`` over the round's contributing
    updates of that tier (``median_factor = 0`` or ``max_norm = 0`` drops that term).  The
    median is the fleet's own scale: it follows the honest updates while fewer than half of
    the contributors are faulty, whatever the faulty ones send.  In ``"clip"`` mode an
    update longer than ``B`` is rescaled to ``B`` (its direction, hence its trust score and
    its refinement similarity, is kept); in ``"reject"`` mode the reply is rejected.

Numbers of examples
    ``n_k`` is capped by ``max_num_examples``, by ``num_examples_growth`` times what the
    same facility reported (after bounding) in its previous accepted reply, and by
    ``num_examples_factor`` times the round's median ``n``.  ``"clip"`` lowers ``n_k`` to
    the cap; ``"reject"`` rejects the reply.

``mode = "off"`` disables every bound (the paper's Algorithm 1 as written).  Everything here
is numpy on flat float64 vectors.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.core.validation import require_choice, require_real

__all__ = [
    "BOUND_MODES",
    "InfluenceBounds",
    "NormBound",
    "bound_num_examples",
    "bound_updates",
    "exceeded_ids",
    "norm_bound",
]

#: ``"clip"`` rescales / lowers to the bound, ``"reject"`` drops the reply, ``"off"`` no bounds.
BOUND_MODES: tuple[str, ...] = ("clip", "reject", "off")


@dataclass(frozen=True)
class InfluenceBounds:
    """Validated bounds on one reply's influence (see the module docstring).

    Parameters
    ----------
    mode : str
        One of :data:`BOUND_MODES`.
    median_factor : float
        Update-norm bound as a multiple of the round's median norm of the tier, >= 0
        (0: no relative bound).
    max_norm_global, max_norm_cluster : float
        Absolute update-norm bound of the global and the cluster tier, in parameter units,
        >= 0 (0: none).
    max_num_examples : float
        Cap on ``num-examples``, >= 0 (0: none).
    num_examples_growth : float
        A facility's ``num-examples`` may be at most this multiple of its previous one,
        0 or >= 1 (0: no check).
    num_examples_factor : float
        ``num-examples`` may be at most this multiple of the round's median, 0 or >= 1
        (0: no check).
    """

    mode: str = "clip"
    median_factor: float = 3.0
    max_norm_global: float = 0.0
    max_norm_cluster: float = 0.0
    max_num_examples: float = 1e6
    num_examples_growth: float = 2.0
    num_examples_factor: float = 10.0

    def __post_init__(self) -> None:
        require_choice("mode", self.mode, BOUND_MODES)
        require_real("median_factor", self.median_factor, 0.0)
        require_real("max_norm_global", self.max_norm_global, 0.0)
        require_real("max_norm_cluster", self.max_norm_cluster, 0.0)
        require_real("max_num_examples", self.max_num_examples, 0.0)
        for name in ("num_examples_growth", "num_examples_factor"):
            value = require_real(name, getattr(self, name), 0.0)
            if 0.0 < value < 1.0:
                require_real(name, value, 1.0)  # raises, naming the allowed range

    @property
    def active(self) -> bool:
        """Whether any bound applies."""
        return self.mode != "off"

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly copy of the fields."""
        return asdict(self)


@dataclass(frozen=True)
class NormBound:
    """The norm bound of one tier in one round.

    Attributes
    ----------
    bound : float
        ``B`` (``inf`` when no bound applies).
    median : float
        Median norm of the round's contributing updates of the tier (0 without any).
    norms : tuple of float
        Each update's norm before bounding, in input order.
    exceeded : tuple of bool
        Whether each update was longer than ``B``.
    """

    bound: float
    median: float
    norms: tuple[float, ...]
    exceeded: tuple[bool, ...]


def norm_bound(norms: ArrayLike, median_factor: float, max_norm: float) -> tuple[float, float]:
    """``(B, median)`` for update norms ``norms`` (see the module docstring).

    Parameters
    ----------
    norms : array_like, shape (k,)
        L2 norms of the round's updates of one tier (finite, >= 0).
    median_factor, max_norm : float
        As in :class:`InfluenceBounds`; 0 drops the term.

    Returns
    -------
    (float, float)
        The bound (``inf`` if neither term applies) and the median (0 for no norms).
    """
    n = np.asarray(norms, dtype=np.float64)
    median = float(np.median(n)) if n.size else 0.0
    bound = math.inf
    if median_factor > 0 and n.size:
        bound = median_factor * median
    if max_norm > 0:
        bound = min(bound, max_norm)
    return bound, median


def bound_updates(
    updates: ArrayLike, bounds: InfluenceBounds, max_norm: float
) -> tuple[NDArray[np.float64], NormBound]:
    """Bound the norms of one tier's updates (rows); return the clipped rows and the bound.

    In ``"clip"`` mode rows longer than the bound are rescaled onto it; otherwise the rows
    come back unchanged (``"reject"``: the caller drops the rows flagged in ``exceeded``).
    A bound of 0 (every honest update 0, say) leaves zero rows as they are and sets the
    others to 0 in ``"clip"`` mode.
    """
    m = np.array(updates, dtype=np.float64, ndmin=2)
    norms = np.linalg.norm(m, axis=1) if m.size else np.zeros(m.shape[0])
    if not bounds.active:
        nb = NormBound(math.inf, 0.0, tuple(norms.tolist()), (False,) * len(norms))
        return m, nb
    bound, median = norm_bound(norms, bounds.median_factor, max_norm)
    exceeded = norms > bound
    if bounds.mode == "clip" and exceeded.any():
        scale = np.divide(bound, norms, out=np.zeros_like(norms), where=norms > 0)
        m[exceeded] *= scale[exceeded, None]
    return m, NormBound(bound, median, tuple(norms.tolist()), tuple(exceeded.tolist()))


def bound_num_examples(
    reported: Mapping[str, float],
    previous: Mapping[str, float],
    bounds: InfluenceBounds,
) -> tuple[dict[str, float], dict[str, str]]:
    """Bound each facility's ``num-examples``.

    Parameters
    ----------
    reported : mapping of str to float
        ``{facility id: reported n}`` of the round (finite, > 0).
    previous : mapping of str to float
        ``{facility id: n}`` of each facility's previous accepted reply (after bounding);
        facilities without one are missing or map to 0.
    bounds : InfluenceBounds

    Returns
    -------
    (dict, dict)
        ``{facility id: bounded n}`` and ``{facility id: why it exceeded}`` for the
        facilities whose reported value was over a cap (in ``"reject"`` mode the caller
        rejects those; in ``"clip"`` mode their n is the cap).
    """
    if not bounds.active or not reported:
        return dict(reported), {}
    median = float(np.median(list(reported.values())))
    out: dict[str, float] = {}
    over: dict[str, str] = {}
    for fid, n in reported.items():
        caps: list[tuple[float, str]] = []
        if bounds.max_num_examples > 0:
            caps.append((bounds.max_num_examples, "max-num-examples"))
        prev = previous.get(fid, 0.0)
        if bounds.num_examples_growth > 0 and prev > 0:
            caps.append((bounds.num_examples_growth * prev, f"growth over previous {prev:g}"))
        if bounds.num_examples_factor > 0:
            caps.append((bounds.num_examples_factor * median, f"round median {median:g}"))
        cap, why = min(caps, default=(math.inf, ""))
        out[fid] = min(n, cap)
        if n > cap:
            over[fid] = f"num-examples {n:g} > {cap:g} ({why})"
    return out, over


def exceeded_ids(ids: Sequence[str], nb: NormBound) -> list[str]:
    """Ids of the rows of ``nb`` whose norm exceeded its bound."""
    return [f for f, e in zip(ids, nb.exceeded, strict=True) if e]
