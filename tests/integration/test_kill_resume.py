"""A real ``flwr run`` killed mid-way (its SuperLink's process group, by pid) and resumed.

The resumed run continues into the same output directory from the last checkpoint: every
round is in ``rounds.jsonl`` once, the results equal an uninterrupted run's (the same
configuration run in process: facilities are deterministic and replies are aggregated in
facility order, so the engine does not matter), the facilities' state came back from their
stores (their cumulative steps go on), and their epsilon did not reset.
"""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from pathlib import Path

import pytest

from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.errors import HierFedCEAError
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.launch import LocalSuperLink, flwr_run
from hierfedcea.processes import end_tagged, tagged_processes
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(1500)]

SMALL = {
    "num-facilities": 3,
    "num-server-rounds": 4,
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.5,
    "eval.final-days": 0.1,
    "privacy.reproducible-noise": True,
    "engine.checkpoint-every": 1,
}
VOLATILE = {"client-seconds"}


def _plain(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith("privacy.") and k not in VOLATILE}


def _run_until_killed(link: LocalSuperLink, cfg: RunConfig, log: Path) -> tuple[int | None, str]:
    """Start the run; kill the SuperLink's whole process group once 2 rounds are recorded."""
    result: dict[str, object] = {}

    def target() -> None:
        try:
            result["code"] = flwr_run(
                ROOT, superlink=link, run_config=to_run_config(cfg), num_supernodes=3,
                log_path=log, echo=False,
            )  # fmt: skip
        except HierFedCEAError as err:  # its SuperLink is gone: the status cannot be read
            result["error"] = str(err)

    thread = threading.Thread(target=target)
    thread.start()
    out = Path(cfg.output_dir)
    deadline = time.monotonic() + 1200
    while len(read_rounds(out)) < 2 and thread.is_alive() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert link.process is not None
    os.killpg(link.process.pid, signal.SIGKILL)  # the run dies: SuperLink, ServerApp, Ray
    end_tagged(link.tag)  # what left the group (Ray's agents), as stop() does
    thread.join(timeout=300)
    return result.get("code"), str(result.get("error", ""))  # type: ignore[return-value]


def test_a_killed_flwr_run_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "out"
    cfg = with_overrides(RunConfig(), {**SMALL, "output-dir": str(out)})
    first = LocalSuperLink(tmp_path / "home-1").start()
    try:
        code, error = _run_until_killed(first, cfg, tmp_path / "run-1.log")
    finally:
        first.stop()
    assert code != 0 or error, "a killed run must not look like a success"
    assert not tagged_processes(first.tag)
    done_before = [r["round"] for r in read_rounds(out)]
    assert 2 <= len(done_before) < 4
    assert not (out / "final.json").exists()
    recorded = len(done_before)

    with LocalSuperLink(tmp_path / "home-2") as second:
        code = flwr_run(
            ROOT,
            superlink=second,
            run_config=to_run_config(with_overrides(cfg, {"resume": True})),
            num_supernodes=3,
            log_path=tmp_path / "run-2.log",
            echo=False,
        )
    log = (tmp_path / "run-2.log").read_text()
    assert code == 0, log[-3000:]
    # checkpoint-every 1: the last recorded round, or the one before if the kill came between
    # its record and its checkpoint (that round is then cut from rounds.jsonl and run again)
    resumed = re.search(r"resuming after round (\d+)", log)
    assert resumed is not None
    assert int(resumed.group(1)) in (recorded - 1, recorded)
    assert not tagged_processes(second.tag)

    reference = with_overrides(cfg, {"output-dir": str(tmp_path / "reference")})
    grid = InProcessGrid(client_app, 3, run_config=to_run_config(reference))
    run_jobs(grid, reference, echo=False)

    got, want = read_rounds(out), read_rounds(tmp_path / "reference")
    assert [r["round"] for r in got] == [1, 2, 3, 4]  # none lost, none twice
    for g, w in zip(got, want, strict=True):
        assert {f: _plain(m) for f, m in g["facilities"].items()} == {
            f: _plain(m) for f, m in w["facilities"].items()
        }, g["round"]
        for m in g["facilities"].values():  # the steps went on from the facility's store
            assert m["local-steps"] == 5.0 * g["round"]
    final, final_ref = read_final(out), read_final(tmp_path / "reference")
    for fid, m in final["facilities"].items():
        ref = final_ref["facilities"][fid]
        assert _plain(m) == _plain(ref), fid
        for key in (k for k in ref if "epsilon" in k):
            assert m[key] >= ref[key], (fid, key)  # epsilon never resets
