"""``flwr run . --stream`` as a Flower user types it: runtime dependency installation on.

FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION is removed from the environment of the SuperLink
and of ``flwr run``, so Flower installs the app's dependencies for the run as it does for a
new user (``uv sync`` into a fresh environment under FLWR_HOME), and the default federation
(2 SuperNodes) is used. The SuperLink is the one ``flwr run`` would start (same command), but
started by the test on free ports under a private FLWR_HOME and stopped by its pid: other
runs share this machine, and on a loaded machine a SuperLink can miss the 15 s ``flwr run``
gives the one it starts itself.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from hierfedcea.launch import LocalSuperLink, console_script

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.timeout(900),
]

_DISABLE = "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION"


class _RuntimeInstallSuperLink(LocalSuperLink):
    """A private SuperLink that installs app dependencies per run (Flower's default)."""

    @property
    def env(self) -> dict[str, str]:
        env = super().env
        env.pop(_DISABLE, None)
        return env


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_plain_flwr_run_installs_nothing_and_stops_with_what_to_do(tmp_path):
    link = _RuntimeInstallSuperLink(tmp_path / "flwr-home")
    assert _DISABLE not in link.env
    with link:
        assert link.process is not None
        pid = link.process.pid
        proc = subprocess.run(
            [console_script("flwr"), "run", ".", "--stream"],
            cwd=ROOT,
            env=link.env,
            capture_output=True,
            text=True,
            timeout=800,
            check=False,
        )
    assert not _alive(pid)
    out = proc.stdout + proc.stderr
    # runtime dependency installation ran and installed nothing (tool.uv exclude-dependencies)
    assert "uv sync took" in out, out[-3000:]
    assert "No additional application dependencies needed installation." in out
    # Flower's default federation has 2 SuperNodes: the ServerApp says, once, what to type
    message = (
        "hierfedcea: num-facilities is 30 but the federation has 2 SuperNodes; "
        'run with --federation-config "num-supernodes=30"'
    )
    assert out.count(message) == 1, out[-3000:]
    assert "DEBUG" not in out
