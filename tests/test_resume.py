"""Crash resume in process: a run killed mid-round continues from its checkpoint exactly.

The server checkpoints every 2 rounds; the crash comes in round 4, after the first job's
facilities have trained it (and written their state for it) but before the server
aggregated it: the facilities are two rounds ahead of the checkpoint (round 2) and must roll
back their own state (local tier, SCAFFOLD variate, step count) but not their privacy
ledger, and round 3, already in ``rounds.jsonl``, is run again and recorded once.
"""

from __future__ import annotations

import json

import pytest

from hierfedcea.client_app import app as client_app
from hierfedcea.clients.durable import durable_state
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.errors import ConfigError
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs

pytestmark = pytest.mark.slow

JOBS = json.dumps([{"strategy": "hierfedcea"}, {"strategy": "scaffold"}])
SMALL = {
    "num-facilities": 3,
    "num-server-rounds": 5,
    "engine.checkpoint-every": 2,
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.5,
    "eval.final-days": 0.1,
    "privacy.reproducible-noise": True,
    # one message per job (the crash below is timed by one job's messages; a bundle would
    # carry both jobs' round-4 messages at once)
    "engine.bundle": False,
    "jobs": JOBS,
}
#: What differs between two identical runs: wall times and timestamps.
VOLATILE = {"round_seconds", "timing", "ended_at", "client-seconds"}


class Crash(BaseException):
    """The process dies (not an Exception: nothing of ours may catch it)."""


class CrashingGrid(InProcessGrid):
    """Dies when the server first pulls replies of round ``crash_round`` (all trained)."""

    def __init__(self, *args, crash_round: int, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.crash_round = crash_round

    def pull_messages(self, message_ids):
        ids = list(message_ids)
        for m in self.pushed:
            config = m.content.config_records.get("config")
            if (
                m.metadata.message_id in ids
                and config is not None
                and m.metadata.message_type == "train"
                and int(config["server-round"]) == self.crash_round
            ):
                raise Crash
        return super().pull_messages(ids)


def _run(cfg: RunConfig, grid_cls=InProcessGrid, **grid_kwargs) -> None:
    grid = grid_cls(
        client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg), **grid_kwargs
    )
    run_jobs(grid, cfg, echo=False)


def _strip(value):
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in VOLATILE}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def _plain(record: dict) -> dict:
    """Per-facility metrics of a round record, without the privacy ones."""
    return {
        f: {k: v for k, v in m.items() if not k.startswith("privacy.")}
        for f, m in record["facilities"].items()
    }


def _privacy(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k.startswith("privacy.")}


def test_a_killed_run_resumes_exactly_and_epsilon_never_resets(tmp_path, no_run_figures):
    straight = with_overrides(RunConfig(), {**SMALL, "output-dir": str(tmp_path / "a")})
    _run(straight)
    killed = with_overrides(RunConfig(), {**SMALL, "output-dir": str(tmp_path / "b")})
    with pytest.raises(Crash):
        _run(killed, CrashingGrid, crash_round=4)
    versions = {}  # (job, facility) -> rounds of the states in its store
    for job in ("hierfedcea-full-seed0", "scaffold-full-seed0"):
        assert [r["round"] for r in read_rounds(tmp_path / "b" / job)] == [1, 2, 3]
        for fid in ("F00", "F01", "F02"):
            store = durable_state({}, str(tmp_path / "b"), 1, fid, job)
            assert store is not None
            versions[job, fid] = store.versions()
    # with one message per facility in flight, the first job's round-4 messages went out
    # (and were trained) before the crash; the second job's were still queued. Each store
    # keeps its newest state and the one of the server's checkpoint (round 2).
    for fid in ("F00", "F01", "F02"):
        assert versions["hierfedcea-full-seed0", fid] == [2, 4]
        assert versions["scaffold-full-seed0", fid] == [2, 3]
    # without resume the directory is refused (appending would duplicate rounds)
    with pytest.raises(ConfigError, match="resume=true"):
        _run(killed)
    _run(with_overrides(killed, {"resume": True}))
    for job in ("hierfedcea-full-seed0", "scaffold-full-seed0"):
        a, b = read_rounds(tmp_path / "a" / job), read_rounds(tmp_path / "b" / job)
        assert [r["round"] for r in b] == [1, 2, 3, 4, 5]  # none lost, none twice
        for ra, rb in zip(a, b, strict=True):
            # rounds 3 and 4 are re-run; their privacy metrics count the lost releases too
            assert _strip(_plain(ra)) == _strip(_plain(rb)), (job, ra["round"])
            assert _strip(ra["strategy"]) == _strip(rb["strategy"]), (job, ra["round"])
        final_a, final_b = read_final(tmp_path / "a" / job), read_final(tmp_path / "b" / job)
        for fid, ma in final_a["facilities"].items():
            mb = final_b["facilities"][fid]
            plain = {k for k in ma if not k.startswith("privacy.") and k not in VOLATILE}
            assert {k: ma[k] for k in plain} == {k: mb[k] for k in plain}, (job, fid)
            # the releases of the lost rounds left the facility: they stay counted
            eps_a, eps_b = _privacy(ma), _privacy(mb)
            assert eps_a.keys() == eps_b.keys()
            assert eps_a, "DP runs report their epsilon"
            for key in (k for k in eps_a if "epsilon" in k):
                assert eps_b[key] > eps_a[key], (job, fid, key)
