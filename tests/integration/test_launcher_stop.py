"""The launcher stopped by SIGTERM mid-run ends everything it started, Ray's agents included."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hierfedcea.processes import TAG_VARIABLE, tagged_processes

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.timeout(600)]


def _tag_of_descendant(root: int) -> tuple[str | None, bool]:
    """The launch tag in the environment of ``root``'s descendants; whether Ray runs yet."""
    parent: dict[int, int] = {}
    names: dict[int, str] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
                names[int(entry.name)] = (entry / "cmdline").read_bytes().decode(errors="replace")
            except OSError:
                continue
            parent[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    family, changed = {root}, True
    while changed:
        grown = family | {p for p, pp in parent.items() if pp in family}
        changed, family = grown != family, grown
    tag = None
    for pid in family - {root}:
        try:
            environ = (Path("/proc") / str(pid) / "environ").read_bytes().split(b"\0")
        except OSError:
            continue
        for item in environ:
            if item.startswith(f"{TAG_VARIABLE}=".encode()):
                tag = item.split(b"=", 1)[1].decode()
    ray = any("raylet" in names.get(p, "") for p in family)
    return tag, ray


def test_sigterm_to_the_launcher_leaves_nothing_running(tmp_path):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    command = [
        sys.executable, "-m", "hierfedcea.launch", "flwr", "run", str(ROOT), "--stream",
        "--federation-config", "num-supernodes=3",
        "--run-config",
        f'num-facilities=3 num-server-rounds=50 fleet.data-days=0.5 output-dir="{tmp_path / "o"}"',
    ]  # fmt: skip
    launcher = subprocess.Popen(command, env=env, cwd=ROOT, stdout=subprocess.DEVNULL)
    tag, deadline = None, time.monotonic() + 400
    try:
        while time.monotonic() < deadline:
            tag, ray = _tag_of_descendant(launcher.pid)
            if tag and ray:
                break
            assert launcher.poll() is None, "the launcher ended before the run started"
            time.sleep(1.0)
        assert tag is not None
        assert tagged_processes(tag), "the run's processes carry the launch tag"
        launcher.send_signal(signal.SIGTERM)
        code = launcher.wait(timeout=120)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert code == 128 + signal.SIGTERM
    assert not tagged_processes(tag), "nothing the launcher started may be left running"
