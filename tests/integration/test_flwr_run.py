"""A real `flwr run` of the app through Flower's simulation engine (Ray), on a private SuperLink.

The SuperLink runs on free loopback ports under a temporary FLWR_HOME and is stopped by the
pid this test started; the test then checks that nothing of it is left running.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.launch import LocalSuperLink, console_script, flwr_run
from hierfedcea.processes import tagged_processes
from hierfedcea.results import read_final, read_rounds

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_flwr_run_simulation_end_to_end(tmp_path: Path):
    out = tmp_path / "out"
    cfg = with_overrides(
        RunConfig(),
        {
            "num-facilities": 3,
            "num-server-rounds": 3,
            "fleet.data-days": 1.0,
            "eval.round-hours": 1.0,
            "eval.final-days": 0.25,
            "output-dir": str(out),
        },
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
    config = json.loads((out / "config.json").read_text())
    assert config["run_config"]["num-facilities"] == 3
    assert listed.returncode == 0, listed.stderr
    runs = json.loads(listed.stdout)["runs"]
    assert len(runs) == 1
    assert "finished:completed" in json.dumps(runs[0]).lower()
