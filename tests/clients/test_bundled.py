"""engine.bundle: one message per facility per round, the jobs trained in one batched call.

The bundled run must give what the one-message-per-job run gives: every job's per-round
metrics, final evaluation, privacy spend and facility state.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierfedcea.client_app import app as client_app
from hierfedcea.clients import algorithms, bundled
from hierfedcea.clients.durable import durable_state
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs

#: Seeded noise and sampling (the switch that makes DP runs repeatable, where it exists).
REPRODUCIBLE = (
    {"privacy.reproducible-noise": True}
    if "privacy.reproducible-noise" in to_run_config(RunConfig())
    else {}
)

SMALL = {
    "num-facilities": 3,
    "num-server-rounds": 3,
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.5,
    "eval.final-days": 0.1,
    "engine.checkpoint-every": 0,
    "privacy.noise-global": 1.1,  # explicit multipliers: no calibration needed
    "privacy.noise-cluster": 1.3,
    **REPRODUCIBLE,
}

_PLAIN = {"privacy.mode": "none"}
#: Methods of every facility algorithm (tiered, SCAFFOLD, Per-FedAvg), DP and not, two seeds.
JOBS = [
    {"strategy": "hierfedcea"},
    {"strategy": "hierfedcea", "seed": 1},
    {"strategy": "fedavg", **_PLAIN},
    {"strategy": "fedprox", "seed": 1, "training.lr": 0.05, **_PLAIN},
    {"strategy": "fedper", **_PLAIN},
    {"strategy": "local", **_PLAIN},
    {"strategy": "scaffold", **_PLAIN},
    {"strategy": "perfedavg", **_PLAIN},
]


def _run(tmp_path, bundle: bool, jobs=JOBS) -> InProcessGrid:  # type: ignore[no-untyped-def]
    cfg = with_overrides(
        RunConfig(),
        {**SMALL, "jobs": json.dumps(jobs), "engine.bundle": bundle, "output-dir": str(tmp_path)},
    )
    grid = InProcessGrid(client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg))
    run_jobs(grid, cfg, echo=False)
    return grid


def _close(a: object, b: object, where: str) -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict)
        assert a.keys() == b.keys(), where
        for key in a:
            if "client-seconds" not in key and key not in ("round_seconds", "timing", "ended_at"):
                _close(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, float):
        assert b == pytest.approx(a, rel=1e-4, abs=1e-6), where
    else:
        assert a == b, where


def _job_dirs(tmp_path) -> list:  # type: ignore[no-untyped-def]
    # the job directories (the facilities' stores are a directory there too)
    return sorted(p for p in tmp_path.iterdir() if (p / "config.json").is_file())


@pytest.mark.slow
def test_bundled_run_equals_one_message_per_job(tmp_path, no_run_figures) -> None:  # type: ignore[no-untyped-def]
    plain = _run(tmp_path / "plain", bundle=False)
    bundled_grid = _run(tmp_path / "bundled", bundle=True)

    # one message per facility per round (and for the final evaluation), not one per job
    # (the preparation queries before round 1 are one per facility either way)
    def work(grid):  # type: ignore[no-untyped-def]
        return [m for m in grid.pushed if m.metadata.message_type != "query"]

    assert len(work(bundled_grid)) == 3 * (3 + 1)
    assert len(work(plain)) == 3 * (3 + 1) * len(JOBS)
    dirs = _job_dirs(tmp_path / "plain")
    assert len(dirs) == len(JOBS)
    for directory in dirs:
        other = tmp_path / "bundled" / directory.name
        rounds_a, rounds_b = read_rounds(directory), read_rounds(other)
        assert len(rounds_a) == len(rounds_b) == 3
        for ra, rb in zip(rounds_a, rounds_b, strict=True):
            _close(ra["facilities"], rb["facilities"], f"{directory.name} round {ra['round']}")
            assert ra["replies"] == rb["replies"] == 3
        _close(read_final(directory), read_final(other), f"{directory.name} final")
    # the facility state of every job (its durable store): local tier, steps, ledger
    for fid in ("F00", "F01", "F02"):
        for directory in dirs:
            stores = [
                durable_state({}, str(tmp_path / kind), 1, fid, directory.name)
                for kind in ("plain", "bundled")
            ]
            assert stores[0] is not None
            assert stores[1] is not None
            a, b = (store.load(3) for store in stores)
            assert a is not None
            assert b is not None
            assert a.local_steps == b.local_steps == 15
            assert a.ledger == b.ledger
            for name, value in a.local.items():
                np.testing.assert_allclose(b.local[name], value, rtol=1e-5, atol=1e-6)


def test_one_jobs_fault_at_a_facility_stays_that_jobs(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    original = algorithms.TieredClient.finish_train

    def flaky(self, begun, *args, **kwargs):  # type: ignore[no-untyped-def]
        if begun.call.job == 1 and begun.call.server_round == 2:
            raise RuntimeError("disk full")
        return original(self, begun, *args, **kwargs)

    monkeypatch.setattr(algorithms.TieredClient, "finish_train", flaky)
    jobs = [*JOBS[2:4], {"strategy": "fedavg", "privacy.mode": "none", "seed": 2}]
    _run(tmp_path, bundle=True, jobs=jobs)
    dirs = _job_dirs(tmp_path)
    trained = {  # facilities whose reply carried a trained model, per round
        d.name: [sum("num-examples" in m for m in r["facilities"].values()) for r in read_rounds(d)]
        for d in dirs
    }
    faulty = [name for name, counts in trained.items() if counts[1] < 3]
    assert len(faulty) == 1
    assert trained[faulty[0]] == [3, 0, 3]  # its round 2 failed at every facility, it went on
    assert all(counts == [3, 3, 3] for name, counts in trained.items() if name != faulty[0])


def test_a_failing_batched_call_falls_back_to_each_jobs_own_round(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    jobs = JOBS[2:4]
    _run(tmp_path / "plain", bundle=False, jobs=jobs)

    def broken(specs):  # type: ignore[no-untyped-def]
        raise RuntimeError("no batching today")

    monkeypatch.setattr(bundled, "train_batched", broken)
    _run(tmp_path / "bundled", bundle=True, jobs=jobs)
    for directory in _job_dirs(tmp_path / "plain"):
        other = tmp_path / "bundled" / directory.name
        _close(read_final(directory), read_final(other), directory.name)


def test_a_job_whose_trainer_cannot_be_built_fails_alone(tmp_path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    original = algorithms.TieredClient.trainer

    def broken(self, call):  # type: ignore[no-untyped-def]
        if call.job == 0:
            raise RuntimeError("no plan")
        return original(self, call)

    monkeypatch.setattr(algorithms.TieredClient, "trainer", broken)
    jobs = [*JOBS[2:4]]
    _run(tmp_path, bundle=True, jobs=jobs)
    trained = {
        d.name: [sum("num-examples" in m for m in r["facilities"].values()) for r in read_rounds(d)]
        for d in _job_dirs(tmp_path)
    }
    assert sorted(trained.values()) == [[0, 0, 0], [3, 3, 3]]


@pytest.mark.parametrize("final", [True, False])  # the final or the per-round evaluations
def test_a_failing_shared_evaluation_falls_back_to_each_jobs(tmp_path, monkeypatch, final) -> None:  # type: ignore[no-untyped-def]
    jobs = JOBS[2:4]
    _run(tmp_path / "plain", bundle=False, jobs=jobs)
    shared = []
    original = bundled.evaluate_models

    def broken(runs, **kwargs):  # type: ignore[no-untyped-def]
        if kwargs["final"] != final:
            return original(runs, **kwargs)
        shared.append(len(runs))
        raise RuntimeError("no sharing today")

    monkeypatch.setattr(bundled, "evaluate_models", broken)
    _run(tmp_path / "bundled", bundle=True, jobs=jobs)
    # one shared call per facility (and round) was tried, of every job
    assert shared == [len(jobs)] * 3 * (1 if final else 3)
    for directory in _job_dirs(tmp_path / "plain"):
        other = tmp_path / "bundled" / directory.name
        _close(read_final(directory), read_final(other), directory.name)
        for ra, rb in zip(read_rounds(directory), read_rounds(other), strict=True):
            _close(ra["facilities"], rb["facilities"], f"{directory.name} round {ra['round']}")
