"""Secret noise by default, end to end through the ClientApp: what the server can reproduce."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from flwr.app import Message, MessageType, RecordDict

from hierfedcea.bundle import is_bundle, unpack
from hierfedcea.client_app import app as client_app
from hierfedcea.clients import bundled
from hierfedcea.clients.observations import is_public
from hierfedcea.config import to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.privacy.config import REPRODUCIBLE_NOISE_WARNING, SEND_METRICS_WARNING
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs
from hierfedcea.strategies.records import record_to_arrays
from tests.privacy._runs import Spy, run, small

pytestmark = pytest.mark.slow

REPRODUCIBLE = {"privacy.reproducible-noise": True}


def _train_arrays(spy: Spy) -> dict[tuple[int, int], dict[str, np.ndarray]]:
    return {(r.node, r.server_round): r.arrays for r in spy.of("train")}


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_identical_server_side_inputs_give_different_replies_by_default(tmp_path):
    """Same config, seed, model and rounds: the server cannot predict any noised reply."""
    first, second, seeded, seeded_again = Spy(), Spy(), Spy(), Spy()
    run(small(), tmp_path / "a", first)
    run(small(), tmp_path / "b", second)
    run(small(**REPRODUCIBLE), tmp_path / "c", seeded)
    run(small(**REPRODUCIBLE), tmp_path / "d", seeded_again)
    a, b = _train_arrays(first), _train_arrays(second)
    c, d = _train_arrays(seeded), _train_arrays(seeded_again)
    assert a.keys() == b.keys() == c.keys()
    assert len(a) == 3 * 2
    # round 1: every facility received the same round-0 model in all four runs
    for key in a:
        assert not _same(a[key], b[key]), key  # fresh secret noise every run
        assert not _same(a[key], c[key]), key  # not what a server that knows the seed replays
        assert _same(c[key], d[key]), key  # the opt-in is bit-reproducible
    notes = json.loads((tmp_path / "c" / "config.json").read_text())["privacy_notes"]
    assert REPRODUCIBLE_NOISE_WARNING in notes
    assert json.loads((tmp_path / "a" / "config.json").read_text())["privacy_notes"] == []
    final = read_final(tmp_path / "c")
    assert all(m["privacy.reproducible-noise"] == 1.0 for m in final["facilities"].values())


@pytest.mark.parametrize("secure", [True, False])
def test_both_secret_sources_run_end_to_end_through_the_client_app(tmp_path, secure):
    """secure-rng=true (every draw from the OS CSPRNG) and false (OS-seeded generator)."""
    spy = Spy()
    run(small(**{"privacy.secure-rng": secure}), tmp_path, spy)
    assert spy.replies, "no reply"
    assert not any(r.message.has_error() for r in spy.replies)
    train = spy.of("train")
    assert len(train) == 3 * 2
    for reply in train:
        eps = reply.metrics["privacy.epsilon-joint-rdp"]
        assert np.isfinite(eps)
        assert eps > 0
    final = read_final(tmp_path)
    assert final["missing_replies"] == 0
    assert all(np.isfinite(m["privacy.epsilon-joint-rdp"]) for m in final["facilities"].values())


def test_monitoring_metrics_stay_at_the_facility_but_reach_the_simulation_record(tmp_path):
    spy = Spy()
    run(small(), tmp_path, spy)
    for reply in spy.replies:
        keys = set(reply.metrics)
        if reply.kind != "query":  # the preparation queries carry no metrics at all
            assert keys, reply.kind
        assert all(is_public(k) for k in keys), sorted(k for k in keys if not is_public(k))
        assert "train-loss" not in keys
        assert "client-seconds" not in keys
        assert not any(k.startswith("eval.") or k.startswith("rmse") for k in keys)
    # the harness read them from the facilities' stores: the records look as before
    last = read_rounds(tmp_path)[-1]
    for metrics in last["facilities"].values():
        assert np.isfinite(metrics["train-loss"])
        assert np.isfinite(metrics["eval.rmse_vpd_kpa"])
        assert "client-seconds" in metrics
        assert "privacy.epsilon-joint-rdp" in metrics
    assert np.isfinite(last["fleet_eval"]["rmse_vpd_kpa.mean"])
    final = read_final(tmp_path)
    assert np.isfinite(final["fleet"]["rmse_vpd_kpa.mean"])
    assert len(final["facilities"]) == 3


def test_send_metrics_puts_them_in_the_replies_and_says_so(tmp_path):
    spy = Spy()
    run(small(**{"privacy.send-metrics": True}), tmp_path, spy)
    for reply in spy.of("train"):
        assert np.isfinite(reply.metrics["train-loss"])
        assert "eval.rmse_vpd_kpa" in reply.metrics
    for reply in spy.of("evaluate"):
        assert "rmse_vpd_kpa" in reply.metrics
    notes = json.loads((tmp_path / "config.json").read_text())["privacy_notes"]
    assert SEND_METRICS_WARNING in notes


#: Two DP jobs on the same facilities: with ``engine.bundle`` (the default) each facility gets
#: one message a round and trains both jobs in one batched call (``training.batched``).
TWO_JOBS = {"jobs": json.dumps([{"strategy": "hierfedcea"}, {"strategy": "hierfedcea", "seed": 1}])}


class BundleSpy:
    """Each bundled TRAIN reply's per-job content, as the server receives it."""

    def __init__(self) -> None:
        self.grid: InProcessGrid | None = None
        self.train: dict[tuple[int, int, int], RecordDict] = {}  # (node, round, job)
        self.metric_keys: set[str] = set()

    def __call__(self, node: int, reply: Message) -> Message:
        assert self.grid is not None
        sent = {m.metadata.message_id: m for m in self.grid.pushed}
        msg = sent[reply.metadata.reply_to_message_id]
        if msg.metadata.message_type == MessageType.QUERY:
            return reply
        assert is_bundle(reply.content), "two jobs at one facility must travel bundled"
        asked = unpack(msg.content)
        for job, content in unpack(reply.content).items():
            assert isinstance(content, RecordDict), content
            for record in content.metric_records.values():
                self.metric_keys.update(record)
            if msg.metadata.message_type == MessageType.TRAIN:
                config = asked[job]["config"]
                server_round = int(config["server-round"])  # type: ignore[index,arg-type]
                self.train[(node, server_round, job)] = content
        return reply


def _bundled_run(cfg_overrides: dict[str, object], out: Path) -> BundleSpy:
    spy = BundleSpy()
    cfg = with_overrides(small(**TWO_JOBS, **cfg_overrides), {"output-dir": str(out)})
    grid = InProcessGrid(
        client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg), tamper=spy
    )
    spy.grid = grid
    run_jobs(grid, cfg, echo=False)
    return spy


def _arrays(content: RecordDict) -> dict[str, np.ndarray]:
    return record_to_arrays(content.array_records["arrays"])


def test_bundled_and_batched_replies_are_secret_too(tmp_path, monkeypatch):
    """The bundled path and the batched trainer draw from the same secret as one job alone."""
    calls: list[int] = []
    train_batched = bundled.train_batched

    def counting(specs):  # type: ignore[no-untyped-def]
        calls.append(len(specs))
        return train_batched(specs)

    monkeypatch.setattr(bundled, "train_batched", counting)
    first = _bundled_run({}, tmp_path / "a")
    second = _bundled_run({}, tmp_path / "b")
    seeded = _bundled_run(REPRODUCIBLE, tmp_path / "c")
    seeded_again = _bundled_run(REPRODUCIBLE, tmp_path / "d")
    assert calls  # both jobs really trained batched
    assert all(n == 2 for n in calls)
    assert first.train.keys() == second.train.keys() == seeded.train.keys()
    assert len(first.train) == 3 * 2 * 2  # facilities x rounds x jobs
    for key in first.train:
        a, b = _arrays(first.train[key]), _arrays(second.train[key])
        c, d = _arrays(seeded.train[key]), _arrays(seeded_again.train[key])
        assert not _same(a, b), key
        assert not _same(a, c), key
        assert _same(c, d), key
    # and no monitoring metric in any bundled reply, client-seconds included
    assert first.metric_keys
    assert all(is_public(k) for k in first.metric_keys), sorted(first.metric_keys)
    jobs = [d for d in (tmp_path / "a").iterdir() if (d / "config.json").exists()]
    assert len(jobs) == 2
    for directory in jobs:  # while the harness still records them from the stores
        last = read_rounds(directory)[-1]
        assert all("client-seconds" in m for m in last["facilities"].values())
        assert all(np.isfinite(m["train-loss"]) for m in last["facilities"].values())
