"""A real deployment on loopback: SuperLink + 3 SuperNodes, TLS, SuperNode authentication.

The app runs on separate SuperNode processes (each given its facility by ``--node-config``,
with its own store and a warm ClientApp executor); one SuperNode is killed for good after
round 1 and the run still finishes every round with the other two, recording who is
missing; nothing of the deployment is left running afterwards.
"""

from __future__ import annotations

import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.deploy import LocalDeployment
from hierfedcea.processes import tagged_processes
from hierfedcea.results import read_final, read_rounds

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.timeout(1500),
]


def _kill_after_round(dep: LocalDeployment, out: Path, node: int, stop: threading.Event) -> None:
    while not stop.is_set():
        if read_rounds(out):
            dep.kill_node(node)
            return
        time.sleep(0.5)


def test_tls_deployment_with_node_auth_survives_a_lost_supernode(tmp_path):
    out = tmp_path / "out"
    cfg = with_overrides(
        RunConfig(),
        {
            "num-facilities": 3,
            "num-server-rounds": 3,
            "fleet.data-days": 1.0,
            "eval.round-hours": 0.5,
            "eval.final-days": 0.1,
            "output-dir": str(out),
            "engine.pull-interval": 0.2,
            "engine.round-timeout": 20.0,
            "engine.drain-timeout": 2.0,
            "engine.node-wait": 5.0,
        },
    )
    dep = LocalDeployment(tmp_path / "deployment", 3)
    stop = threading.Event()
    with dep:
        assert dep.online() == 3  # all three registered nodes were admitted over TLS
        intruder = dep.add_node(register=False)  # a key nobody registered: refused
        time.sleep(15)
        assert dep.online() == 3
        assert "SuperNode" in (intruder.directory / "supernode.log").read_text()
        dep.kill_node(intruder.index)
        # the SuperLink speaks TLS only: plain HTTP is cut off
        with pytest.raises((ConnectionError, urllib.error.URLError)):
            urllib.request.urlopen(f"http://127.0.0.1:{dep.port}/health", timeout=5)
        killer = threading.Thread(target=_kill_after_round, args=(dep, out, 2, stop))
        killer.start()
        try:
            code = dep.run(ROOT, to_run_config(cfg), log_path=tmp_path / "run.log", echo=False)
        finally:
            stop.set()
            killer.join()
    log = (tmp_path / "run.log").read_text()
    assert code == 0, log[-3000:]
    assert not tagged_processes(dep.tag), "every process of the deployment must be stopped"
    rounds = read_rounds(out)
    assert [r["round"] for r in rounds] == [1, 2, 3]
    assert sorted(rounds[0]["facilities"]) == ["F00", "F01", "F02"]
    for r in rounds[1:]:
        assert "F02" not in r["facilities"]
        faults = r["faults"]
        assert (
            "F02" in faults["timeouts"] or "F02" in faults["errors"] or "F02" in faults["missing"]
        )
        assert sorted(r["facilities"]) == ["F00", "F01"]
    final = read_final(out)
    assert sorted(final["facilities"]) == ["F00", "F01"]
    # each facility kept its state on its own node's disk, never on the server's
    for i in (0, 1):
        store = tmp_path / "deployment" / f"node-{i}" / "store" / f"F0{i}"
        assert list(store.glob("*/state-r*.json"))
    assert not (out / "facility-store").exists()
