"""Input checks of the trainer: NaN/Inf refused, and the once-per-tensor memo stays honest."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hierfedcea.errors import ConfigError
from hierfedcea.training.data import as_matrix


def test_a_checked_tensor_changed_in_place_is_checked_again():
    t = torch.zeros(4, 3)
    as_matrix(t, torch.float32, "X")
    as_matrix(t, torch.float32, "X")  # memoised: no error, no re-scan needed
    t[2, 1] = float("inf")
    with pytest.raises(ConfigError, match="X contains NaN or Inf"):
        as_matrix(t, torch.float32, "X")


def test_arrays_and_shapes_are_checked():
    with pytest.raises(ConfigError, match="NaN"):
        as_matrix(np.array([[1.0, np.nan]]), torch.float32, "Y")
    with pytest.raises(ConfigError, match="2-D"):
        as_matrix(np.zeros(3), torch.float32, "X")
