"""Local training at a facility: E proximal SGD steps, plain, DP-SGD or facility-level DP."""

from __future__ import annotations

from hierfedcea.training.data import as_matrix, mse, predict, sgd_update
from hierfedcea.training.local import LocalTrainer, local_train
from hierfedcea.training.personalize import personalize_local_tier
from hierfedcea.training.result import LocalTrainResult

__all__ = [
    "LocalTrainResult",
    "LocalTrainer",
    "as_matrix",
    "local_train",
    "mse",
    "personalize_local_tier",
    "predict",
    "sgd_update",
]
