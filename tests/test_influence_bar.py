"""The issue's bars for bounded influence, on the real facilities (in process, tiny fleet).

* one facility sending x1e6 finite updates from round 2: the run finishes every round and
  the global model stays within 10x the clean run's norm (without the bounds it does not);
* 30 % of the facilities sending arbitrary finite garbage (up to 1e6, and claiming 1000x
  their data): the honest facilities' final RMSE of VPD is at most 10 % worse than clean.

``benchmarks/influence_bounds.py`` measures the same on a larger fleet.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierfedcea.checkpoint import checkpoint_arrays
from hierfedcea.client_app import app as client_app
from hierfedcea.clients.algorithms import attackers
from hierfedcea.clients.facility import facility_of
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs
from hierfedcea.strategies.records import record_to_arrays

pytestmark = pytest.mark.slow

N = 6
BOOST = {"attack.kind": "scale", "attack.factor": 1e6, "attack.fraction": 1 / N}
GARBAGE = {
    "attack.kind": "garbage",
    "attack.factor": 1e6,
    "attack.fraction": 0.3,
    "attack.num-examples-factor": 1e3,
}
JOBS = [
    {"name": "clean"},
    {"name": "boost", **BOOST, "attack.start-round": 2},
    {"name": "boost-off", **BOOST, "attack.start-round": 2, "bounds.mode": "off"},
    {"name": "garbage", **GARBAGE, "attack.start-round": 2},
]


def _global_norm(directory) -> float:
    found = checkpoint_arrays(directory / "checkpoint")
    assert found is not None
    arrays = record_to_arrays(found[1])
    return float(
        np.linalg.norm(
            np.concatenate([a.ravel() for k, a in arrays.items() if k.startswith("global/")])
        )
    )


def test_one_boosted_facility_and_thirty_percent_garbage_are_bounded(tmp_path, no_run_figures):
    cfg = with_overrides(
        RunConfig(),
        {
            "num-facilities": N,
            "num-server-rounds": 5,
            "fleet.data-days": 1.0,
            "eval.round-hours": 0.0,
            "eval.final-days": 0.5,
            "output-dir": str(tmp_path),
            "jobs": json.dumps(JOBS),
        },
    )
    grid = InProcessGrid(client_app, N, run_config=to_run_config(cfg))
    run_jobs(grid, cfg, echo=False)  # raises if any job failed
    jobs = {name: c for name, c in cfg.job_entries()}
    for name in jobs:
        assert [r["round"] for r in read_rounds(tmp_path / str(name))] == [1, 2, 3, 4, 5]
    clean = _global_norm(tmp_path / "clean")
    assert _global_norm(tmp_path / "boost") <= 10 * clean
    # what the bounds prevent: without them the x1e6 update blows the global tier up by
    # orders of magnitude (852x on this fleet at the time of writing)
    assert _global_norm(tmp_path / "boost-off") > 1e2 * clean
    clipped = [
        o
        for r in read_rounds(tmp_path / "boost")[1:]
        for o in r["strategy"]["outcomes"]
        if o["clipped"]
    ]
    assert clipped, "the boosted updates were clipped onto the round's bound"

    bad = attackers(jobs["garbage"])
    assert len(bad) == round(0.3 * N)
    honest = [facility_of(jobs["clean"], i).facility_id for i in range(N) if i not in bad]

    def honest_rmse(name: str) -> float:
        final = read_final(tmp_path / name)["facilities"]
        return float(np.mean([final[f]["rmse_vpd_kpa"] for f in honest]))

    assert honest_rmse("garbage") <= 1.10 * honest_rmse("clean")
