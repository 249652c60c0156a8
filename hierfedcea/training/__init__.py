"""Local training at a facility: E proximal SGD steps, plain, DP-SGD or facility-level DP."""

from __future__ import annotations

from hierfedcea.training.data import as_matrix, mse, predict
from hierfedcea.training.local import LocalTrainer, LocalTrainResult, local_train

__all__ = [
    "LocalTrainResult",
    "LocalTrainer",
    "as_matrix",
    "local_train",
    "mse",
    "predict",
]
