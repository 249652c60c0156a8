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

The *smoothed* rule (ours, not the paper's; ``refinement="smoothed"``) addresses what
Algorithm 1 leaves to one round's DP-noised update: a :class:`SimilarityMemory` accumulates
``s_kj`` every round after the warm-up, and :func:`refine_smoothed` decides on the mean
since the last refinement (closer to eq. (3)'s gradient than one round's noisy update), with
the same candidate and size rules but a threshold ``tau + hysteresis`` for a facility that
has moved before, so a facility near the threshold does not flip back and forth.  (Movers
also re-fit their local tier to the new cluster model, on the facility side.)
:func:`flip_backs` counts moves that return a facility to the cluster it last left.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.core.aggregation import cosine_matrix
from hierfedcea.errors import ConfigError

__all__ = [
    "Move",
    "Refinement",
    "SimilarityMatrix",
    "SimilarityMemory",
    "cluster_for_family",
    "flip_backs",
    "initial_assignment",
    "refine",
    "refine_smoothed",
    "should_refine",
    "similarity_matrix",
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


def _check(tau: float, min_size: int) -> None:
    if not 0.0 <= tau <= 1.0:
        raise ConfigError(f"tau must be in [0, 1]. Found {tau!r}")
    if min_size < 1:
        raise ConfigError(f"min_size must be >= 1. Found {min_size!r}")


def similarity_matrix(
    assignment: Mapping[str, str], updates: Mapping[str, NDArray[np.floating]]
) -> SimilarityMatrix:
    """``cos(update of k, centroid of j)`` for the reporting facilities (rules 1-2 above)."""
    unknown = sorted(set(updates) - set(assignment))
    if unknown:
        raise ConfigError(f"updates from facilities without a cluster: {unknown!r}")
    facilities = tuple(sorted(updates))
    clusters = tuple(sorted({assignment[f] for f in facilities}))
    if not facilities:
        return SimilarityMatrix((), (), np.zeros((0, 0)))
    u = np.stack([np.asarray(updates[f], dtype=np.float64).ravel() for f in facilities])
    member_rows = [[i for i, f in enumerate(facilities) if assignment[f] == c] for c in clusters]
    centroids = np.stack([u[rows].mean(axis=0) for rows in member_rows])
    return SimilarityMatrix(facilities, clusters, cosine_matrix(u, centroids))


def _select_moves(
    assignment: Mapping[str, str],
    sim: SimilarityMatrix,
    thresholds: Mapping[str, float],
    min_size: int,
) -> tuple[dict[str, str], tuple[Move, ...]]:
    """Rules 2-3 above with a threshold per facility; returns (new assignment, moves)."""
    new = dict(assignment)
    col = {c: j for j, c in enumerate(sim.clusters)}
    s = sim.values
    candidates: list[Move] = []
    for i, f in enumerate(sim.facilities):
        cur = col[assignment[f]]
        best = cur
        for j in range(len(sim.clusters)):
            if s[i, j] > s[i, best]:
                best = j
        gain = float(s[i, best] - s[i, cur])
        if best != cur and gain > thresholds[f]:
            candidates.append(Move(f, sim.clusters[cur], sim.clusters[best], gain))

    sizes = Counter(new.values())
    moves: list[Move] = []
    for mv in sorted(candidates, key=lambda m: (-m.gain, m.facility)):
        if sizes[mv.target] >= min_size:
            new[mv.facility] = mv.target
            sizes[mv.source] -= 1
            sizes[mv.target] += 1
            moves.append(mv)
    return new, tuple(moves)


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
    sim = similarity_matrix(assignment, updates)
    _check(tau, min_size)
    new, moves = _select_moves(assignment, sim, dict.fromkeys(sim.facilities, tau), min_size)
    return Refinement(new, moves, sim)


@dataclass(frozen=True)
class SimilarityMemory:
    """Similarities accumulated since the last refinement, for :func:`refine_smoothed`.

    Attributes
    ----------
    sums : mapping of (facility, cluster) to float
        Sum of the rounds' ``s_kj``.
    counts : mapping of (facility, cluster) to int
        Rounds in which the pair was observed.
    left : mapping of str to str
        ``{facility: the cluster it last left}`` for every facility that has moved.
    """

    sums: Mapping[tuple[str, str], float] = field(default_factory=dict)
    counts: Mapping[tuple[str, str], int] = field(default_factory=dict)
    left: Mapping[str, str] = field(default_factory=dict)

    def observe(
        self, assignment: Mapping[str, str], updates: Mapping[str, NDArray[np.floating]]
    ) -> SimilarityMemory:
        """The memory with this round's similarity matrix added."""
        sim = similarity_matrix(assignment, updates)
        sums, counts = dict(self.sums), dict(self.counts)
        for i, f in enumerate(sim.facilities):
            for j, c in enumerate(sim.clusters):
                sums[(f, c)] = sums.get((f, c), 0.0) + float(sim.values[i, j])
                counts[(f, c)] = counts.get((f, c), 0) + 1
        return SimilarityMemory(sums, counts, self.left)

    def mean(self) -> SimilarityMatrix:
        """Mean similarity per observed pair; a pair never observed is -1 (never a target)."""
        facilities = tuple(sorted({f for f, _ in self.counts}))
        clusters = tuple(sorted({c for _, c in self.counts}))
        values = np.full((len(facilities), len(clusters)), -1.0)
        for i, f in enumerate(facilities):
            for j, c in enumerate(clusters):
                n = self.counts.get((f, c), 0)
                if n:
                    values[i, j] = self.sums[(f, c)] / n
        return SimilarityMatrix(facilities, clusters, values)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (pairs as ``[facility, cluster, sum, count]``)."""
        pairs = [[f, c, self.sums[(f, c)], self.counts[(f, c)]] for f, c in sorted(self.counts)]
        return {"pairs": pairs, "left": dict(sorted(self.left.items()))}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SimilarityMemory:
        """Inverse of :meth:`to_dict`."""
        sums = {(str(f), str(c)): float(v) for f, c, v, _ in data.get("pairs", ())}
        counts = {(str(f), str(c)): int(n) for f, c, _, n in data.get("pairs", ())}
        return cls(sums, counts, {str(k): str(v) for k, v in dict(data.get("left", {})).items()})


def refine_smoothed(
    assignment: Mapping[str, str],
    memory: SimilarityMemory,
    tau: float,
    min_size: int,
    hysteresis: float,
) -> tuple[Refinement, SimilarityMemory]:
    """The smoothed rule: decide on the memory's mean similarity, with hysteresis.

    A facility that has moved before needs a gain above ``tau + hysteresis``; the other
    rules are :func:`refine`'s.  Returns the refinement and the memory to carry on with
    (emptied, remembering who moved from where).
    """
    _check(tau, min_size)
    if not 0.0 <= hysteresis <= 1.0:
        raise ConfigError(f"hysteresis must be in [0, 1]. Found {hysteresis!r}")
    unknown = sorted({f for f, _ in memory.counts} - set(assignment))
    if unknown:
        raise ConfigError(f"similarities of facilities without a cluster: {unknown!r}")
    sim = memory.mean()
    current = [c for f, c in assignment.items() if f in set(sim.facilities)]
    missing = sorted(set(current) - set(sim.clusters))
    if missing:
        raise ConfigError(f"the memory never observed the current clusters {missing!r}")
    thresholds = {f: tau + (hysteresis if f in memory.left else 0.0) for f in sim.facilities}
    new, moves = _select_moves(assignment, sim, thresholds, min_size)
    left = dict(memory.left)
    left.update({m.facility: m.source for m in moves})
    return Refinement(new, moves, sim), SimilarityMemory(left=left)


def flip_backs(previous: Iterable[Move], moves: Iterable[Move]) -> tuple[Move, ...]:
    """The ``moves`` that return a facility to the cluster its last earlier move left."""
    last: dict[str, Move] = {}
    for m in previous:
        last[m.facility] = m
    return tuple(m for m in moves if m.facility in last and last[m.facility].source == m.target)
