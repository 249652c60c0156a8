"""A real ``flwr run`` killed mid-way, stopped, and resumed; exit codes along the way.

1. The launcher (``python -m hierfedcea.launch flwr run ...``) runs the app; once two rounds
   are recorded, its SuperLink's whole process group is killed by pid (SIGKILL: the
   SuperLink, the ServerApp, the simulation and Ray die). The launcher must exit non-zero
   and leave nothing running (Ray's agents, which leave the group, included).
2. Running again into the same output directory without ``resume`` is refused by the
   launcher before anything starts (exit 2).
3. The launcher resumes it (``resume=true``) and is stopped by SIGTERM one round later: it
   exits 128 + 15 and ends everything it started.
4. Through ``flwr_run`` directly (no launcher checks), a run into the directory without
   ``resume`` makes the ServerApp raise: the run's failure gives a non-zero code (``flwr
   run`` itself exits 0).
5. ``resume=true`` continues from the last checkpoint: every round is in ``rounds.jsonl``
   once; the results equal an uninterrupted run's (the same configuration run in process:
   facilities are deterministic and replies are aggregated in facility order); the
   facilities' state came back from their stores (their cumulative steps go on); their
   epsilon did not reset.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.launch import LocalSuperLink, flwr_run, toml_overrides
from hierfedcea.processes import TAG_VARIABLE, tagged_processes
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.timeout(1800),
]

ROUNDS = 30
#: Two facilities, one per Ray worker (client-resources-num-cpus=1 on 2 cores): every launch
#: prepares them in one parallel step; what is checked needs no more.
FACILITIES = 2
SMALL = {
    "num-facilities": FACILITIES,
    # rounds after the first take ~0.1-0.3 s, and a simulation outlives its killed SuperLink
    # by a few seconds: enough rounds that the kill still lands mid-way
    "num-server-rounds": ROUNDS,
    "fleet.data-days": 0.5,
    "eval.round-hours": 1.0,
    "eval.final-days": 0.1,
    "privacy.reproducible-noise": True,
    "engine.checkpoint-every": 1,
}
VOLATILE = {"client-seconds"}


def _plain(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith("privacy.") and k not in VOLATILE}


def _superlink_of(launcher: int) -> tuple[int, str] | None:
    """Pid and launch tag of the SuperLink the launcher started (a child of it)."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (entry / "cmdline").read_bytes()
            environ = (entry / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if ppid == launcher and b"flower-superlink" in cmdline:
            for item in environ:
                if item.startswith(f"{TAG_VARIABLE}=".encode()):
                    return int(entry.name), item.split(b"=", 1)[1].decode()
    return None


def _until(launcher: subprocess.Popen[bytes], rounds: int, out: Path) -> tuple[int, str]:
    """Wait for ``rounds`` recorded rounds; return the launcher's SuperLink pid and tag."""
    deadline = time.monotonic() + 1200
    found = None
    while found is None and launcher.poll() is None and time.monotonic() < deadline:
        found = _superlink_of(launcher.pid)
        time.sleep(0.1)
    assert found is not None
    while len(read_rounds(out)) < rounds and launcher.poll() is None:
        assert time.monotonic() < deadline, f"the run did not get to round {rounds}"
        time.sleep(0.05)
    assert launcher.poll() is None, "the run ended before it could be stopped"
    return found


def _launch(cfg: RunConfig, tmp_path: Path, name: str) -> subprocess.Popen[bytes]:
    overrides = toml_overrides(to_run_config(cfg), tmp_path / f"{name}.toml")
    command = [
        sys.executable, "-m", "hierfedcea.launch", "flwr", "run", str(ROOT), "--stream",
        "--federation-config", f"num-supernodes={FACILITIES} client-resources-num-cpus=1",
        "--run-config", str(overrides),
    ]  # fmt: skip
    log = (tmp_path / f"{name}.log").open("wb")
    return subprocess.Popen(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)


def test_a_killed_flwr_run_resumes_from_its_checkpoint(tmp_path):
    out = tmp_path / "out"
    cfg = with_overrides(RunConfig(), {**SMALL, "output-dir": str(out)})

    # 1. the run dies: its SuperLink's process group is killed by pid
    launcher = _launch(cfg, tmp_path, "run-1")
    try:
        pid, tag = _until(launcher, 2, out)
        os.killpg(pid, signal.SIGKILL)
        code = launcher.wait(timeout=300)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert code != 0, "a run that died must not exit 0"
    assert not tagged_processes(tag), "after a crash nothing of the run may be left running"
    assert 2 <= len(read_rounds(out)) < ROUNDS
    assert not (out / "final.json").exists()

    # 2. the same directory without resume: refused
    again = _launch(cfg, tmp_path, "run-2")
    assert again.wait(timeout=300) == 2
    assert "resume=true" in (tmp_path / "run-2.log").read_text()

    # 3. resumed by the launcher, which is stopped by SIGTERM one round later
    resuming = with_overrides(cfg, {"resume": True})
    launcher = _launch(resuming, tmp_path, "run-3")
    try:
        _, tag = _until(launcher, len(read_rounds(out)) + 1, out)
        launcher.send_signal(signal.SIGTERM)
        code = launcher.wait(timeout=300)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert code == 128 + signal.SIGTERM
    assert not tagged_processes(tag), "a stopped launcher leaves nothing running"
    recorded = len(read_rounds(out))
    assert recorded < ROUNDS

    # 4. and 5.
    with LocalSuperLink(tmp_path / "home") as link:
        refused = flwr_run(
            ROOT, superlink=link, run_config=to_run_config(cfg), num_supernodes=FACILITIES,
            log_path=tmp_path / "run-4.log", echo=False,
        )  # fmt: skip
        assert refused != 0, "a ServerApp that raised must not exit 0"
        assert "finished:failed" in (tmp_path / "run-4.log").read_text()
        code = flwr_run(
            ROOT,
            superlink=link,
            run_config=to_run_config(resuming),
            num_supernodes=FACILITIES,
            log_path=tmp_path / "run-5.log",
            echo=False,
        )
    log = (tmp_path / "run-5.log").read_text()
    assert code == 0, log[-3000:]
    # checkpoint-every 1: after the last recorded round, or the one before if the kill came
    # between its record and its checkpoint (that round is then cut and run again)
    resumed = re.search(r"resuming after round (\d+)", log)
    assert resumed is not None
    assert int(resumed.group(1)) in (recorded - 1, recorded)
    assert not tagged_processes(link.tag)

    reference = with_overrides(cfg, {"output-dir": str(tmp_path / "reference")})
    grid = InProcessGrid(client_app, FACILITIES, run_config=to_run_config(reference))
    run_jobs(grid, reference, echo=False)

    got, want = read_rounds(out), read_rounds(tmp_path / "reference")
    assert [r["round"] for r in got] == list(range(1, ROUNDS + 1))  # none lost, none twice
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
