"""The pure aggregation core of HierFedCEA: numpy only, no Flower, no torch.

The Flower strategy (:mod:`hierfedcea.strategies`) only moves records between Flower and these
functions:

- :mod:`~hierfedcea.core.aggregation`: weighted means, cosine similarities, FLTrust scores;
- :mod:`~hierfedcea.core.clustering`: crop-family clusters and their refinement.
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
from hierfedcea.core.clustering import (
    Move,
    Refinement,
    SimilarityMatrix,
    cluster_for_family,
    initial_assignment,
    refine,
    should_refine,
)

__all__ = [
    "Move",
    "Refinement",
    "SimilarityMatrix",
    "TrustAggregate",
    "cluster_for_family",
    "cosine_matrix",
    "cosine_similarity",
    "initial_assignment",
    "refine",
    "should_refine",
    "trust_scores",
    "trust_weighted_delta",
    "weighted_mean",
]
