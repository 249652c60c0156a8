"""What one HierFedCEA server round did, per facility and for the fleet."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from hierfedcea.core.clustering import Move, SimilarityMatrix

__all__ = ["GLOBAL_UPDATE_STATUSES", "FacilityOutcome", "RoundReport"]

#: What happened to tier 1 in a round.
#:
#: ``aggregated``         the global tier moved by the (trust-)weighted mean update;
#: ``no-trusted-update``  every contributing update had trust score 0: previous tier kept;
#: ``no-contributors``    no accepted reply counted this round: previous tier kept;
#: ``no-global-tier``     the tier map has no global parameters;
#: ``no-reference``       trust is on but the reference update is unusable (not finite, or 0):
#:                        previous tier kept;
#: ``aggregation-failed`` the round's aggregation raised: the whole previous state was kept
#:                        (see :func:`hierfedcea.core.hierarchical.skip_round`).
GLOBAL_UPDATE_STATUSES = (
    "aggregated",
    "no-trusted-update",
    "no-contributors",
    "no-global-tier",
    "no-reference",
    "aggregation-failed",
)


@dataclass(frozen=True)
class FacilityOutcome:
    """The fate of one reply.

    Attributes
    ----------
    facility_id : str
        The reported id (or the reply's source when the id was unusable).
    accepted : bool
        Whether the reply passed validation.
    code, reason : str
        For a rejected reply: the code (see ``validation.REJECTION_CODES``) and the message.
    cluster : str
        Cluster the facility was in this round (before any refinement move).
    newcomer, contributing : bool
        Whether it joined after round 1, and whether its update counted.
    num_examples : float
        Reported number of local examples.
    trust_score : float or None
        ``max(0, cos(Δ_G, g_ref))`` for a contributing reply when trust is on, else None.
    global_weight, cluster_weight : float
        Its normalised weight in the tier-1 and in its cluster's tier-2 aggregate.
    norm_global, norm_cluster : float or None
        L2 norm of its tier-1 and tier-2 update before bounding (contributing replies).
    clipped : tuple of str
        What the bounds cut (:mod:`hierfedcea.core.bounds`): ``"global"``, ``"cluster"``
        (update rescaled to the round's bound), ``"num-examples"`` (lowered to its cap).
    reported_examples : float
        ``num-examples`` as reported (``num_examples`` is the value used, after bounding).
    """

    facility_id: str
    accepted: bool
    code: str = ""
    reason: str = ""
    cluster: str = ""
    newcomer: bool = False
    contributing: bool = False
    num_examples: float = 0.0
    trust_score: float | None = None
    global_weight: float = 0.0
    cluster_weight: float = 0.0
    norm_global: float | None = None
    norm_cluster: float | None = None
    clipped: tuple[str, ...] = ()
    reported_examples: float = 0.0


@dataclass(frozen=True)
class RoundReport:
    """Outcome of :func:`hierfedcea.core.aggregate_round`.

    Attributes
    ----------
    round : int
        The server round aggregated (1-based).
    outcomes : tuple of FacilityOutcome
        One per reply, in reply order.
    global_update : str
        One of :data:`GLOBAL_UPDATE_STATUSES`.
    cluster_sizes : mapping of str to int
        Members per cluster after the round (clusters without members are omitted).
    clusters_updated, clusters_created : tuple of str
        Clusters whose tier-2 model moved this round, and clusters created for newcomers.
    refined : bool
        Whether refinement ran this round.
    moves : tuple of Move
        Reassignments applied by refinement.
    similarity : SimilarityMatrix or None
        The refinement's similarity matrix, when it ran.
    flip_backs : tuple of Move
        The moves that return a facility to the cluster it last left.
    norm_bounds : mapping of str to float
        The round's update-norm bound per tier (``"global"``, ``"cluster"``; absent when no
        bound applied).
    error : str
        Why the aggregation failed (``global_update == "aggregation-failed"``), else "".
    """

    round: int
    outcomes: tuple[FacilityOutcome, ...]
    global_update: str
    cluster_sizes: Mapping[str, int]
    clusters_updated: tuple[str, ...] = ()
    clusters_created: tuple[str, ...] = ()
    refined: bool = False
    moves: tuple[Move, ...] = ()
    similarity: SimilarityMatrix | None = None
    flip_backs: tuple[Move, ...] = ()
    norm_bounds: Mapping[str, float] = field(default_factory=dict)
    error: str = ""

    @property
    def global_kept(self) -> bool:
        """Whether tier 1 stayed as it was (nothing usable to move it by)."""
        return self.global_update in (
            "no-trusted-update",
            "no-contributors",
            "no-reference",
            "aggregation-failed",
        )

    @property
    def accepted(self) -> tuple[str, ...]:
        """Ids of the accepted replies."""
        return tuple(o.facility_id for o in self.outcomes if o.accepted)

    @property
    def rejected(self) -> dict[str, str]:
        """``{facility id: rejection message}``."""
        return {o.facility_id: o.reason for o in self.outcomes if not o.accepted}

    def outcome(self, facility_id: str) -> FacilityOutcome:
        """The outcome of ``facility_id``'s reply (first one if it sent several)."""
        for o in self.outcomes:
            if o.facility_id == facility_id:
                return o
        raise KeyError(facility_id)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (for per-round metrics files)."""
        sim = self.similarity
        return {
            "round": self.round,
            "global_update": self.global_update,
            "outcomes": [asdict(o) for o in self.outcomes],
            "cluster_sizes": dict(self.cluster_sizes),
            "clusters_updated": list(self.clusters_updated),
            "clusters_created": list(self.clusters_created),
            "refined": self.refined,
            "moves": [asdict(m) for m in self.moves],
            "flip_backs": [asdict(m) for m in self.flip_backs],
            "norm_bounds": dict(self.norm_bounds),
            "error": self.error,
            "similarity": None
            if sim is None
            else {
                "facilities": list(sim.facilities),
                "clusters": list(sim.clusters),
                "values": sim.values.tolist(),
            },
        }
