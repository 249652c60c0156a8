"""Crop-family clusters: initial assignment and cosine-similarity refinement (paper IV-B).

Phase 1 assigns each facility to the cluster named after its declared crop family.  Phase 2
(:func:`refine`) moves facilities whose tier-2 updates point towards another cluster.

The paper's eq. (3) compares tier-2 *gradients* with cluster-centroid gradients.  The server
never sees gradients, only updates ``Δ_k = θ_k - θ^(t)``, which after E local steps are
``-lr Σ_e g_k,e`` (plus DP noise).  Cosine similarity is invariant to positive scaling, and the
common factor ``-lr`` flips every vector alike, so comparing updates with update centroids is
eq. (3) with the sum of the round's gradients in place of one gradient.

Resolution of simultaneous moves (all facilities are evaluated in one pass):

1. Centroids ``ḡ_j`` are the unweighted means of the updates of the *reporting* members of
   cluster j at the start of the refinement (a facility's own update counts in its own
   cluster's centroid, as in eq. (3)).  A cluster without reporting members has no centroid
   and cannot be a target.
2. ``s_kj = cos(Δ_k, ḡ_j)`` for every reporting facility k and cluster j; the candidate is
   ``argmax_j s_kj`` (ties go to the current cluster, then to the first cluster in sorted
   order) and the gain is ``s_k,candidate - s_k,current``.
3. Candidate moves with gain > tau are applied in decreasing gain (ties by facility id).
   Each is applied only if the target cluster, at that moment (after the moves already
   applied, not counting the mover), has at least ``min_size`` members.  Members are all
   facilities assigned to the cluster, reporting or not.  Similarities are *not*
   recomputed between moves.
4. The source cluster may shrink below ``min_size`` or empty; an emptied cluster keeps its
   model (the state never drops a cluster model): a newcomer of that family still gets it.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from hierfedcea.core.aggregation import cosine_matrix
from hierfedcea.errors import ConfigError

__all__ = [
    "Move",
    "Refinement",
    "SimilarityMatrix",
    "cluster_for_family",
    "initial_assignment",
    "refine",
    "should_refine",
]


def cluster_for_family(crop_family: str) -> str:
    """Id of the initial cluster of ``crop_family``: the family name itself."""
    if not isinstance(crop_family, str) or not crop_family:
        raise ConfigError(f"crop family must be a non-empty string. Found {crop_family!r}")
    return crop_family


def initial_assignment(families: Mapping[str, str]) -> dict[str, str]:
    """Phase 1: ``{facility_id: crop family}`` -> ``{facility_id: cluster id}``."""
    return {fid: cluster_for_family(family) for fid, family in families.items()}


def should_refine(server_round: int, t_warm: int, refine_every: int) -> bool:
    """Whether to refine after ``server_round``: ``t > t_warm and t % refine_every == 0``.

    Rounds are Flower's server rounds (1-based); with the paper's ``t_warm=20`` and
    ``refine_every=10`` refinement runs after rounds 30, 40, 50, ...
    """
    if refine_every < 1:
        raise ConfigError(f"refine_every must be >= 1. Found {refine_every!r}")
    return server_round > t_warm and server_round % refine_every == 0


@dataclass(frozen=True)
class Move:
    """One reassignment: ``facility`` left ``source`` for ``target`` with similarity ``gain``."""

    facility: str
    source: str
    target: str
    gain: float


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class SimilarityMatrix:
    """``values[i, j] = cos(update of facilities[i], centroid of clusters[j])``."""

    facilities: tuple[str, ...]
    clusters: tuple[str, ...]
    values: NDArray[np.float64]

    def get(self, facility: str, cluster: str) -> float:
        """Similarity of ``facility``'s update with ``cluster``'s centroid."""
        return float(self.values[self.facilities.index(facility), self.clusters.index(cluster)])


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class Refinement:
    """Outcome of :func:`refine`."""

    assignment: dict[str, str]
    moves: tuple[Move, ...]
    similarity: SimilarityMatrix


def refine(
    assignment: Mapping[str, str],
    updates: Mapping[str, NDArray[np.floating]],
    tau: float,
    min_size: int,
) -> Refinement:
    """Phase 2: move facilities towards the cluster whose centroid their update matches.

    See the module docstring for the exact rule and how simultaneous moves are resolved.

    Parameters
    ----------
    assignment : mapping of str to str
        ``{facility_id: cluster id}`` of every known facility.
    updates : mapping of str to ndarray, shape (d,)
        Tier-2 updates of the facilities that reported (a subset of ``assignment``).
    tau : float
        Minimum similarity gain for a move (paper: 0.15), in [0, 1].
    min_size : int
        Minimum number of members the target must have (paper: 3), >= 1.

    Returns
    -------
    Refinement
        The new assignment (a new dict), the applied moves and the similarity matrix.
    """
    unknown = sorted(set(updates) - set(assignment))
    if unknown:
        raise ConfigError(f"updates from facilities without a cluster: {unknown!r}")
    if not 0.0 <= tau <= 1.0:
        raise ConfigError(f"tau must be in [0, 1]. Found {tau!r}")
    if min_size < 1:
        raise ConfigError(f"min_size must be >= 1. Found {min_size!r}")
    new = dict(assignment)
    facilities = tuple(sorted(updates))
    clusters = tuple(sorted({assignment[f] for f in facilities}))
    if not facilities:
        empty = SimilarityMatrix((), (), np.zeros((0, 0)))
        return Refinement(new, (), empty)
    u = np.stack([np.asarray(updates[f], dtype=np.float64).ravel() for f in facilities])
    col = {c: j for j, c in enumerate(clusters)}
    member_rows = [[i for i, f in enumerate(facilities) if assignment[f] == c] for c in clusters]
    centroids = np.stack([u[rows].mean(axis=0) for rows in member_rows])
    s = cosine_matrix(u, centroids)

    candidates: list[Move] = []
    for i, f in enumerate(facilities):
        cur = col[assignment[f]]
        best = cur
        for j in range(len(clusters)):
            if s[i, j] > s[i, best]:
                best = j
        gain = float(s[i, best] - s[i, cur])
        if best != cur and gain > tau:
            candidates.append(Move(f, clusters[cur], clusters[best], gain))

    sizes = Counter(new.values())
    moves: list[Move] = []
    for mv in sorted(candidates, key=lambda m: (-m.gain, m.facility)):
        if sizes[mv.target] >= min_size:
            new[mv.facility] = mv.target
            sizes[mv.source] -= 1
            sizes[mv.target] += 1
            moves.append(mv)
    return Refinement(new, tuple(moves), SimilarityMatrix(facilities, clusters, s))
