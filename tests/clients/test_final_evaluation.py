"""Several jobs' final evaluations at a facility in one simulation equal each one alone."""

from __future__ import annotations

import numpy as np
import torch

from hierfedcea.clients.facility import evaluate_model, evaluate_models
from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.model import PIDMLP


def _model(seed: int) -> PIDMLP:
    torch.manual_seed(seed)
    return PIDMLP()


def test_evaluate_models_equals_evaluate_model_of_each_run_bit_for_bit() -> None:
    base = RunConfig()
    other = with_overrides(base, {"seed": 1})  # another job seed: other weather and noise
    integral = with_overrides(base, {"testbed.features": "integral-action"})
    runs = [
        (base, 2, _model(0)),
        (base, 2, _model(1)),
        (other, 2, _model(0)),
        (integral, 5, _model(2)),
        (base, 5, _model(3)),
    ]
    for final in (True, False):
        shared = evaluate_models(runs, days=0.3, start_day=12, final=final)
        alone = [
            evaluate_model(cfg, i, m, days=0.3, start_day=12, final=final) for cfg, i, m in runs
        ]
        np.testing.assert_equal(shared, alone)
    assert shared[0] != shared[1]
    assert shared[0] != shared[2]
    assert evaluate_models(runs, days=0.0, start_day=0, final=True) == [{}] * len(runs)
    assert evaluate_models([], days=1.0, start_day=0, final=True) == []
