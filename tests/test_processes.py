"""Stop signals: raised once, held back during a stop, and the experiments runner's stop.

The end-to-end version (a real ``hierfedcea-experiments`` with its ``flwr run`` and pooled
workers, SIGTERM, resume) is ``tests/integration/test_experiments_stop.py``.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from hierfedcea.experiments import runner
from hierfedcea.experiments.runner import RunnerOptions, execute, read_manifest
from hierfedcea.experiments.spec import plan_jobs, spec_from_mapping
from hierfedcea.processes import Stopped, signals_deferred, signals_raise


def _signal_self(signum: int = signal.SIGTERM) -> None:
    os.kill(os.getpid(), signum)
    time.sleep(1.0)  # the handler runs at the next bytecode; this is never slept out


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_raises_stopped_with_the_shells_exit_code(signum):
    with pytest.raises(Stopped) as caught, signals_raise():
        _signal_self(signum)
    assert caught.value.signum == signum
    assert caught.value.exit_code == 128 + signum


def _stop_twice(cleaned: list[bool]) -> None:
    with signals_raise():
        try:
            _signal_self()
        finally:
            _signal_self()  # ignored: the stop is under way
            cleaned.append(True)


def test_a_second_signal_does_not_cut_the_stop_short():
    cleaned: list[bool] = []
    with pytest.raises(Stopped):
        _stop_twice(cleaned)
    assert cleaned == [True]


def _deferred(done: list[str]) -> None:
    with signals_raise():
        with signals_deferred():
            _signal_self()
            done.append("inside")
        done.append("after")  # not reached: raised on leaving the block


def test_a_signal_during_a_deferred_block_is_raised_when_it_is_left():
    done: list[str] = []
    with pytest.raises(Stopped):
        _deferred(done)
    assert done == ["inside"]


def test_handlers_are_restored_afterwards():
    before = signal.getsignal(signal.SIGTERM)
    with signals_raise():
        assert signal.getsignal(signal.SIGTERM) is not before
    assert signal.getsignal(signal.SIGTERM) is before


def test_the_runner_records_jobs_in_flight_as_interrupted_and_ends_its_children(
    tmp_path, monkeypatch
):
    """SIGTERM during a run: the child it started is ended, the manifest says interrupted."""
    children: list[subprocess.Popen[bytes]] = []

    def stopped_run(cfg, root, *, echo):
        children.append(subprocess.Popen(["sleep", "60"]))
        _signal_self()

    monkeypatch.setattr(runner, "_run_inprocess", stopped_run)
    spec = spec_from_mapping(
        "table2",
        {"methods": ["fedavg", "hierfedcea"]},
        "tiny",
        {"seeds": [0], "overrides": {"num-facilities": 2, "num-server-rounds": 1}},
    )
    plan = plan_jobs([spec])
    options = RunnerOptions(engine="inprocess", echo=False, max_jobs_per_run=1)
    with pytest.raises(Stopped):
        execute(plan, tmp_path, profile="tiny", options=options)
    assert children[0].wait(timeout=10) == -signal.SIGTERM
    manifest = read_manifest(tmp_path)
    assert manifest["interrupted"]["signal"] == signal.SIGTERM
    first, second = (manifest["jobs"][j.name] for j in plan.jobs)
    assert first["status"] == "interrupted: stopped by signal 15"
    assert second["status"] == "pending"  # never started
    assert manifest["runs"] == {"flwr-00": manifest["runs"]["flwr-00"] | {"status": "interrupted"}}
    # the next invocation runs the interrupted job again, in a run of a new name
    monkeypatch.setattr(runner, "_run_inprocess", lambda cfg, root, *, echo: None)
    execute(plan, tmp_path, profile="tiny", options=options)
    runs = read_manifest(tmp_path)["runs"]
    assert list(runs) == ["flwr-00", "flwr-01", "flwr-02"]
    assert runs["flwr-01"]["jobs"] == [plan.jobs[0].name]
