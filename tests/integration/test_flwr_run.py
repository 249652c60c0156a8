"""A real `flwr run` of the app through Flower's simulation engine (Ray), on a private SuperLink.

The SuperLink runs on free loopback ports under a temporary FLWR_HOME and is stopped by the
pid this test started; the test then checks that nothing of it is left running.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from hierfedcea.checkpoint import checkpoint_arrays
from hierfedcea.config import to_run_config
from hierfedcea.core import StrategyState
from hierfedcea.launch import LocalSuperLink, console_script, flwr_run
from hierfedcea.model import PAPER_TIER_MAP, state_arrays
from hierfedcea.processes import tagged_processes
from hierfedcea.results import read_final, read_rounds
from hierfedcea.strategies.registry import initial_model
from tests.runconfig import small_config

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.timeout(600),
]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


#: Metrics that are legitimately missing (NaN, written as null): no VPD-target step fell
#: inside a short evaluation window, so there is no overshoot to measure.
MAY_BE_MISSING = {"eval.overshoot_pct", "overshoot_pct"}


def _assert_finite(per_facility: dict[str, dict[str, object]]) -> None:
    for fid, metrics in per_facility.items():
        for key, value in metrics.items():
            if value is None and key in MAY_BE_MISSING:
                continue
            assert isinstance(value, int | float), (fid, key, value)
            assert np.isfinite(value), (fid, key, value)


def test_flwr_run_simulation_end_to_end(tmp_path: Path):
    out = tmp_path / "out"
    cfg = small_config(
        {
            "num-facilities": 3,
            "num-server-rounds": 3,
            "fleet.data-days": 1.0,
            "eval.round-hours": 1.0,
            "eval.final-days": 0.25,
            "output-dir": str(out),
        }
    )
    link = LocalSuperLink(tmp_path / "flwr-home")
    with link:
        assert link.process is not None
        pid = link.process.pid
        code = flwr_run(
            ROOT,
            superlink=link,
            run_config=to_run_config(cfg),
            num_supernodes=3,
            log_path=tmp_path / "flwr.log",
            echo=False,
        )
        log = (tmp_path / "flwr.log").read_text()
        assert code == 0, log[-3000:]
        listed = subprocess.run(
            [console_script("flwr"), "ls", "--format", "json"],
            env=link.env,
            capture_output=True,
            text=True,
            check=False,
            cwd=ROOT,
        )
    assert not _alive(pid), "the SuperLink we started must be stopped"
    assert not tagged_processes(link.tag), "nor anything it started (Ray's agents included)"
    # one progress line per round in the streamed log
    assert sum("round " in line and "/3 |" in line for line in log.splitlines()) == 3
    rounds = read_rounds(out)
    assert [r["round"] for r in rounds] == [1, 2, 3]
    assert len(rounds[-1]["facilities"]) == 3
    assert rounds[-1]["strategy"]["outcomes"]
    final = read_final(out)
    assert len(final["facilities"]) == 3
    # monitoring metrics stay out of the replies, yet the harness read them from the
    # facilities' stores, written by the simulation engine's workers
    for metrics in rounds[-1]["facilities"].values():
        assert "eval.rmse_vpd_kpa" in metrics
        assert "train-loss" in metrics
    assert all("rmse_vpd_kpa" in m for m in final["facilities"].values())
    config = json.loads((out / "config.json").read_text())
    assert config["run_config"]["num-facilities"] == 3
    assert listed.returncode == 0, listed.stderr
    runs = json.loads(listed.stdout)["runs"]
    assert len(runs) == 1
    assert "finished:completed" in json.dumps(runs[0]).lower()
    # what the run did, not only its shape
    for r in rounds:
        _assert_finite(r["facilities"])
        assert r["aggregated"]["accepted"] == 3, r["strategy"]["outcomes"]
        assert r["aggregated"]["rejected"] == 0
        assert all(o["accepted"] for o in r["strategy"]["outcomes"])
        assert r["replies"] == r["messages_sent"] == 3
    _assert_finite(final["facilities"])
    assert final["missing_replies"] == 0
    assert rounds[-1]["facilities"]["F00"]["local-steps"] == 3 * cfg.training.local_steps

    def fleet_loss(r: dict) -> float:
        return float(np.mean([m["train-loss"] for m in r["facilities"].values()]))

    assert fleet_loss(rounds[-1]) < fleet_loss(rounds[0])
    # the global tier the server ends with moved away from the round-0 model
    found = checkpoint_arrays(out / "checkpoint")
    assert found is not None
    assert found[0] == 3
    state = StrategyState.load(found[2] / "strategy" / "hierfedcea-state.npz")
    assert state.round == 3
    start = state_arrays(initial_model(cfg))
    assert set(state.global_tier) == set(PAPER_TIER_MAP.names("global"))
    moved = max(float(np.abs(state.global_tier[n] - start[n]).max()) for n in state.global_tier)
    assert moved > 1e-4
