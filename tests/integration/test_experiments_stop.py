"""``hierfedcea-experiments`` stopped by SIGTERM ends everything it started, and resumes.

A tiny plan (one federated job in one ``flwr run`` and the two pooled baselines on 3
facilities) runs in a subprocess.  Once its ``flwr run`` is up (the SuperLink, the
simulation with its Ray cluster) and the two pooled workers are running, it gets SIGTERM.  It
must exit 128 + 15, leave none of the processes it started alive (every descendant seen while
it ran, and whatever carries its SuperLink's launch tag), and record the jobs in flight as
interrupted.  Run again with the same arguments, it finishes them.

The pooled baselines start at once and may be done before the ``flwr run``'s Ray cluster is
up (a minute or two on a loaded machine): so once seen, their workers are paused (SIGSTOP)
until the signal, which also makes them workers that do not answer SIGTERM.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from hierfedcea.experiments.runner import read_manifest
from hierfedcea.processes import TAG_VARIABLE, tagged_processes

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.timeout(1200),
]

TINY = [
    "experiment=table2",
    "profile=quick",
    "summarize=false",
    "experiments.table2.methods=[centralized,current-tl,fedavg]",
    "~experiments.table2.variants.clip-only",
    "+profiles.quick.select_protocols=[paper]",
    "profiles.quick.overrides={num-facilities:3,num-server-rounds:10,eval.round-hours:1.0,"
    "eval.final-days:0.05,eval.final-start-day:1}",
    "+experiments.table2.overrides={fleet.data-days:1.0}",
]
JOBS = {"paper-centralized-seed0", "paper-current-tl-seed0", "paper-fedavg-seed0"}


def _experiments(out: Path, log: Path) -> subprocess.Popen[bytes]:
    command = [
        str(Path(sys.executable).with_name("hierfedcea-experiments")),
        *TINY,
        f"output_dir={out}",
    ]
    env = os.environ | {"FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION": "1"}
    return subprocess.Popen(
        command, env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT, cwd=out.parent
    )


def _name(p: psutil.Process) -> str:
    try:
        return " ".join(p.cmdline())[:300]
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return ""


def _tag(p: psutil.Process) -> str | None:
    try:
        return p.environ().get(TAG_VARIABLE)
    except (psutil.NoSuchProcess, psutil.AccessDenied):
        return None


def _alive(seen: dict[int, tuple[float, str]]) -> list[str]:
    """The processes of ``seen`` (pid -> create time, name) still running."""
    left = []
    for pid, (created, name) in seen.items():
        try:
            p = psutil.Process(pid)
            if p.create_time() == created and p.status() != psutil.STATUS_ZOMBIE:
                left.append(f"{pid} {name}")
        except psutil.NoSuchProcess:
            continue
    return left


def _end(seen: dict[int, tuple[float, str]]) -> None:
    """SIGKILL whatever of ``seen`` (processes this test started) is left after a failure."""
    for entry in _alive(seen):
        with contextlib.suppress(ProcessLookupError):
            os.kill(int(entry.split()[0]), signal.SIGKILL)


def test_sigterm_stops_the_whole_tree_and_resume_finishes(tmp_path):
    seen: dict[int, tuple[float, str]] = {}
    try:
        _stop_and_resume(tmp_path, seen)
    finally:
        _end(seen)


def _stop_and_resume(tmp_path: Path, seen: dict[int, tuple[float, str]]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    proc = _experiments(out, tmp_path / "run-1.log")
    root = psutil.Process(proc.pid)
    tags: set[str] = set()
    paused: set[int] = set()
    try:
        deadline = time.monotonic() + 600
        while True:
            assert proc.poll() is None, (tmp_path / "run-1.log").read_text()[-3000:]
            assert time.monotonic() < deadline, "the flwr run and pooled workers never were up"
            children = root.children(recursive=True)
            for p in children:
                with_name = _name(p)
                if with_name:
                    seen.setdefault(p.pid, (p.create_time(), with_name))
                tag = _tag(p)
                if tag:
                    tags.add(tag)
            names = {p.pid: _name(p) for p in children}
            for pid, name in names.items():
                if "multiprocessing.spawn" in name and pid not in paused:
                    os.kill(pid, signal.SIGSTOP)  # a pooled worker: held until the stop
                    paused.add(pid)
            simulation = any("flwr-simulation" in n for n in names.values())
            ray = any("ClientAppActor" in n for n in names.values())
            if len(paused) >= 2 and simulation and ray:
                break
            assert not (out / "runs" / "flwr-01" / "run.json").exists(), "it ended too soon"
            time.sleep(0.2)
        time.sleep(1.0)  # let the last processes of the start appear, then record them
        for p in root.children(recursive=True):
            if _name(p):
                seen.setdefault(p.pid, (p.create_time(), _name(p)))
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 128 + signal.SIGTERM, (tmp_path / "run-1.log").read_text()[-3000:]
    assert any("flower-superlink" in n for _, n in seen.values())
    assert any(" run " in f" {n} " and "flwr" in n for _, n in seen.values())
    # the SIGKILLed are reaped by init; multiprocessing's resource tracker ends on its own
    # when its pipe closes
    deadline = time.monotonic() + 10
    while _alive(seen) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not _alive(seen), f"left running: {_alive(seen)}"
    assert tags, "the SuperLink's launch tag was not seen"
    for tag in tags:
        assert not tagged_processes(tag), "a process carrying the launch's tag is left"

    manifest = read_manifest(out)
    assert manifest["interrupted"]["signal"] == signal.SIGTERM
    assert set(manifest["jobs"]) == JOBS
    for name, entry in manifest["jobs"].items():
        assert entry["status"].startswith("interrupted"), (name, entry)
    assert {r["status"] for r in manifest["runs"].values()} == {"interrupted"}

    # the same command again: resume finishes the interrupted jobs, in runs of new names
    again = _experiments(out, tmp_path / "run-2.log")
    assert again.wait(timeout=900) == 0, (tmp_path / "run-2.log").read_text()[-3000:]
    manifest = read_manifest(out)
    assert {e["status"] for e in manifest["jobs"].values()} == {"done"}
    assert not any(e.get("reused") for e in manifest["jobs"].values())
    statuses = {name: r["status"] for name, r in manifest["runs"].items()}
    assert statuses == {
        "pooled-00": "interrupted",
        "flwr-01": "interrupted",
        "pooled-02": "finished",
        "flwr-03": "finished",
    }
    assert {e["run"] for e in manifest["jobs"].values()} == {"pooled-02", "flwr-03"}
