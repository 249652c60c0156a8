"""Parameters of the HierFedCEA server step (paper section IV, Algorithm 1)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

from hierfedcea.core.bounds import InfluenceBounds
from hierfedcea.core.validation import require_bool, require_choice, require_int, require_real
from hierfedcea.errors import ConfigError

__all__ = ["NEW_CLUSTER_INITS", "REFINEMENT_RULES", "HierFedCEAParams"]

#: Cluster-refinement rules: the paper's (one round's tier-2 updates, a move when the gain
#: exceeds tau) or ours, ``"smoothed"`` (:mod:`hierfedcea.core.clustering`): similarities
#: averaged over the rounds since the last refinement, a hysteresis margin against moving
#: back, and a handoff for movers.
REFINEMENT_RULES: tuple[str, ...] = ("paper", "smoothed")

#: How the model of a cluster created for a newcomer's unknown crop family starts:
#: ``"fleet-mean"`` the member-count-weighted mean of the existing cluster models (fleet
#: knowledge; the initial model while no cluster has members), ``"initial"`` the round-0 model.
NEW_CLUSTER_INITS: tuple[str, ...] = ("fleet-mean", "initial")


@dataclass(frozen=True)
class HierFedCEAParams:
    """Validated parameters of :func:`hierfedcea.core.aggregate_round`.

    Parameters
    ----------
    tau : float
        Cluster-refinement threshold on the cosine-similarity gain, in [0, 1] (paper 0.15).
    min_cluster_size : int
        A facility moves only into a cluster with at least this many members, >= 1 (paper 3).
    refine_every : int
        Refinement cadence in rounds, >= 1 (paper 10).
    t_warm : int
        Rounds before the first refinement, >= 0 (paper 20): refine after round t iff
        ``t > t_warm and t % refine_every == 0``.
    t_warm_steps : int
        Cumulative local training steps a newcomer must report before its updates count,
        >= 0.  The paper reuses the symbol T_warm (= 20) for this; the default is 20 steps.
    trust : bool
        Weight tier 1 by FLTrust scores ``TS_k n_k`` (True) or by ``n_k`` alone (False).
    trust_normalize : bool
        With trust on, rescale each tier-1 update to the norm of ``g_ref`` before averaging
        (FLTrust's magnitude normalisation; defends against boosted updates).  Not in the
        paper's eq. (5), so off by default.
    refine : bool
        Whether phase-2 cluster refinement runs at all.
    proximal_mu : float
        FedProx weight sent to the facilities, >= 0 (paper 0.01); not used by the server step.
    new_cluster_init : str
        One of :data:`NEW_CLUSTER_INITS`.
    refinement : str
        One of :data:`REFINEMENT_RULES` (default the paper's).
    hysteresis : float
        ``"smoothed"`` only: a facility that moved needs a gain above ``tau + hysteresis``
        to move again, in [0, 1].
    bounds : InfluenceBounds
        How far one reply can move a tier and how much it can weigh
        (:mod:`hierfedcea.core.bounds`); ``InfluenceBounds(mode="off")`` is the paper's
        Algorithm 1 as written.
    """

    tau: float = 0.15
    min_cluster_size: int = 3
    refine_every: int = 10
    t_warm: int = 20
    t_warm_steps: int = 20
    trust: bool = True
    trust_normalize: bool = False
    refine: bool = True
    proximal_mu: float = 0.01
    new_cluster_init: str = "fleet-mean"
    refinement: str = "paper"
    hysteresis: float = 0.1
    bounds: InfluenceBounds = field(default_factory=InfluenceBounds)

    def __post_init__(self) -> None:
        require_real("tau", self.tau, 0.0, 1.0)
        require_int("min_cluster_size", self.min_cluster_size, 1)
        require_int("refine_every", self.refine_every, 1)
        require_int("t_warm", self.t_warm, 0)
        require_int("t_warm_steps", self.t_warm_steps, 0)
        require_bool("trust", self.trust)
        require_bool("trust_normalize", self.trust_normalize)
        require_bool("refine", self.refine)
        require_real("proximal_mu", self.proximal_mu, 0.0)
        require_choice("new_cluster_init", self.new_cluster_init, NEW_CLUSTER_INITS)
        require_choice("refinement", self.refinement, REFINEMENT_RULES)
        require_real("hysteresis", self.hysteresis, 0.0, 1.0)
        if isinstance(self.bounds, Mapping):  # from to_dict()
            object.__setattr__(self, "bounds", InfluenceBounds(**self.bounds))
        if not isinstance(self.bounds, InfluenceBounds):
            raise ConfigError(f"bounds must be an InfluenceBounds. Found {self.bounds!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly copy of the fields."""
        return asdict(self)
