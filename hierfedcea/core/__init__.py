"""The pure aggregation core of HierFedCEA: numpy only, no Flower, no torch.

The Flower strategy (:mod:`hierfedcea.strategies`) only moves records between Flower and these
functions:

- :mod:`~hierfedcea.core.aggregation`: weighted means, cosine similarities, FLTrust scores;
- :mod:`~hierfedcea.core.clustering`: crop-family clusters and their refinement;
- :mod:`~hierfedcea.core.cohort`: the facility registry and the cold-start protocol;
- :mod:`~hierfedcea.core.validation`: checks on replies and configuration values;
- :mod:`~hierfedcea.core.bounds`: bounded influence of one reply (norms, num-examples);
- :mod:`~hierfedcea.core.params`: the validated parameters of a round;
- :mod:`~hierfedcea.core.state`: the immutable server state with lossless save / load;
- :mod:`~hierfedcea.core.hierarchical`: one server round of Algorithm 1;
- :mod:`~hierfedcea.core.report`: what a round did;
- :mod:`~hierfedcea.core.attacks`: Byzantine corruptions of updates, for experiments.
"""

from __future__ import annotations

from hierfedcea.core.aggregation import (
    TrustAggregate,
    cosine_matrix,
    cosine_similarity,
    trust_scores,
    trust_weighted_delta,
    weighted_mean,
)
from hierfedcea.core.attacks import (
    ATTACK_TIERS,
    ATTACKS,
    AttackConfig,
    corrupt_parameters,
    gaussian_noise,
    scale,
    sign_flip,
)
from hierfedcea.core.bounds import BOUND_MODES, InfluenceBounds, NormBound
from hierfedcea.core.clustering import (
    Move,
    Refinement,
    SimilarityMatrix,
    cluster_for_family,
    initial_assignment,
    refine,
    should_refine,
)
from hierfedcea.core.cohort import FOUNDING_ROUND, FacilityRecord, Registry, new_cluster_tier
from hierfedcea.core.hierarchical import aggregate_round, arrays_for, skip_round
from hierfedcea.core.params import NEW_CLUSTER_INITS, HierFedCEAParams
from hierfedcea.core.report import GLOBAL_UPDATE_STATUSES, FacilityOutcome, RoundReport
from hierfedcea.core.state import HistoryEntry, StrategyState
from hierfedcea.core.validation import (
    CROP_FAMILY,
    FACILITY_ID,
    LOCAL_STEPS,
    NUM_EXAMPLES,
    REJECTION_CODES,
    InvalidReplyError,
    Reply,
    ValidReply,
    validate_reply,
)

__all__ = [
    "ATTACKS",
    "ATTACK_TIERS",
    "BOUND_MODES",
    "CROP_FAMILY",
    "FACILITY_ID",
    "FOUNDING_ROUND",
    "GLOBAL_UPDATE_STATUSES",
    "LOCAL_STEPS",
    "NEW_CLUSTER_INITS",
    "NUM_EXAMPLES",
    "REJECTION_CODES",
    "AttackConfig",
    "FacilityOutcome",
    "FacilityRecord",
    "HierFedCEAParams",
    "HistoryEntry",
    "InfluenceBounds",
    "InvalidReplyError",
    "Move",
    "NormBound",
    "Refinement",
    "Registry",
    "Reply",
    "RoundReport",
    "SimilarityMatrix",
    "StrategyState",
    "TrustAggregate",
    "ValidReply",
    "aggregate_round",
    "arrays_for",
    "cluster_for_family",
    "corrupt_parameters",
    "cosine_matrix",
    "cosine_similarity",
    "gaussian_noise",
    "initial_assignment",
    "new_cluster_tier",
    "refine",
    "scale",
    "should_refine",
    "sign_flip",
    "skip_round",
    "trust_scores",
    "trust_weighted_delta",
    "validate_reply",
    "weighted_mean",
]
