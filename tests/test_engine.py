"""The multiplexed runner: several jobs in lockstep over one Grid, faults kept local."""

from __future__ import annotations

import copy
from collections.abc import Iterable

import numpy as np
import pytest
from flwr.app import ArrayRecord, ConfigRecord, Context, Message, MetricRecord, RecordDict
from flwr.serverapp.strategy import FedAvg

from hierfedcea.clients.protocol import facility_record
from hierfedcea.engine import Job, MultiplexRunner
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import JobRecorder, read_final, read_rounds
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays


def echo_client(msg: Message, context: Context) -> Message:
    """Adds (job index + 1) to every array; reports an 'eval.rmse_vpd_kpa' that falls."""
    config = msg.content["config"]
    job = int(config["job-index"])
    rnd = int(config["server-round"])
    arrays = {k: v + (job + 1) for k, v in record_to_arrays(msg.content["arrays"]).items()}
    content = RecordDict(
        {
            "arrays": arrays_to_record(arrays),
            "metrics": MetricRecord(
                {"num-examples": 10.0, "eval.rmse_vpd_kpa": 1.0 / rnd + 0.01 * context.node_id}
            ),
            "facility": facility_record(f"F{context.node_id:02d}", "leafy greens"),
        }
    )
    return Message(content, reply_to=msg)


class Exploding(FedAvg):
    """Raises in the given rounds' aggregation (every round if none given)."""

    def __init__(self, *args, rounds: tuple[int, ...] = (), **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.rounds = rounds

    def aggregate_train(
        self, server_round: int, replies: Iterable[Message]
    ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        if not self.rounds or server_round in self.rounds:
            raise RuntimeError("boom")
        return super().aggregate_train(server_round, replies)


def make_job(tmp_path, name: str, index: int, strategy: FedAvg, rounds: int) -> Job:
    return Job(
        name=name,
        index=index,
        strategy=strategy,
        initial_arrays=arrays_to_record({"global/w": np.zeros(3, dtype=np.float32)}),
        num_rounds=rounds,
        recorder=JobRecorder(tmp_path / name),
    )


def test_jobs_run_in_lockstep_and_write_their_outputs(tmp_path):
    grid = InProcessGrid(echo_client, num_nodes=4)
    jobs = [
        make_job(tmp_path, "a", 0, FedAvg(min_available_nodes=4), rounds=3),
        make_job(tmp_path, "b", 1, FedAvg(min_available_nodes=4), rounds=2),
    ]
    seen: list[tuple[int, int]] = []
    MultiplexRunner(grid, jobs, progress=lambda r, m, js, s: seen.append((r, m))).run()
    assert seen == [(1, 3), (2, 3), (3, 3)]
    # each job's model moved by its own increment only: (index + 1) per round
    np.testing.assert_allclose(record_to_arrays(jobs[0].arrays)["global/w"], [3.0, 3.0, 3.0])
    np.testing.assert_allclose(record_to_arrays(jobs[1].arrays)["global/w"], [4.0, 4.0, 4.0])
    rounds = read_rounds(tmp_path / "a")
    assert [r["round"] for r in rounds] == [1, 2, 3]
    assert rounds[0]["eval_model_round"] == 0
    assert set(rounds[0]["facilities"]) == {"F01", "F02", "F03", "F04"}
    fleet = rounds[2]["fleet_eval"]
    values = [1.0 / 3 + 0.01 * n for n in (1, 2, 3, 4)]
    assert fleet["rmse_vpd_kpa.mean"] == pytest.approx(np.mean(values))
    assert fleet["rmse_vpd_kpa.max"] == pytest.approx(max(values))
    assert all(b > 0 for b in rounds[0]["bytes_up"].values())
    assert len(read_rounds(tmp_path / "b")) == 2
    final = read_final(tmp_path / "a")
    assert set(final["facilities"]) == {"F01", "F02", "F03", "F04"}
    # one exchange per round carries both jobs' messages
    per_round = [m for m in grid.pushed if m.metadata.message_type == "train"]
    assert len(per_round) == 4 * 3 + 4 * 2


def test_a_failed_aggregation_keeps_the_state_and_the_job_goes_on(tmp_path):
    grid = InProcessGrid(echo_client, num_nodes=3)
    jobs = [
        make_job(tmp_path, "ok", 0, FedAvg(min_available_nodes=3), rounds=3),
        make_job(tmp_path, "bad", 1, Exploding(min_available_nodes=3, rounds=(2,)), rounds=3),
    ]
    MultiplexRunner(grid, jobs).run()
    assert jobs[0].failed is None
    assert jobs[1].failed is None
    rounds = read_rounds(tmp_path / "bad")
    assert [r["round"] for r in rounds] == [1, 2, 3]
    assert [r["aggregation_error"] for r in rounds] == [None, "RuntimeError: boom", None]
    # round 2 moved nothing: +2 per aggregated round (job index 1), two of three aggregated
    np.testing.assert_allclose(record_to_arrays(jobs[1].arrays)["global/w"], [4.0] * 3)
    np.testing.assert_allclose(record_to_arrays(jobs[0].arrays)["global/w"], [3.0] * 3)
    assert "failed" not in read_final(tmp_path / "bad")


def test_a_job_whose_aggregation_always_fails_is_failed_and_the_others_finish(tmp_path):
    grid = InProcessGrid(echo_client, num_nodes=3)
    jobs = [
        make_job(tmp_path, "ok", 0, FedAvg(min_available_nodes=3), rounds=4),
        make_job(tmp_path, "bad", 1, Exploding(min_available_nodes=3), rounds=4),
    ]
    MultiplexRunner(grid, jobs, max_failed_rounds=2).run()
    assert jobs[1].failed is not None
    assert "2 rounds in a row" in jobs[1].failed
    assert jobs[0].failed is None
    assert len(read_rounds(tmp_path / "ok")) == 4
    assert "failed" in read_final(tmp_path / "bad")
    assert len(read_rounds(tmp_path / "bad")) == 2


def test_replies_lost_in_transit_do_not_stall_the_round(tmp_path, monkeypatch):
    # A fake clock that only sleeping advances: on the real one, a 0.2-s timeout also expires
    # when the loaded CI machine stalls the process for 0.2 s between the push and the first
    # pull, and then the three replies that were ready count as missing too.
    clock = [0.0]
    monkeypatch.setattr("hierfedcea.exchange.time.monotonic", lambda: clock[0])
    monkeypatch.setattr(
        "hierfedcea.exchange.time.sleep", lambda s: clock.__setitem__(0, clock[0] + s)
    )
    grid = InProcessGrid(echo_client, num_nodes=4, tamper=lambda n, r: None if n == 2 else r)
    job = make_job(tmp_path, "a", 0, FedAvg(min_available_nodes=4), rounds=2)
    MultiplexRunner(grid, [job], round_timeout=0.2, pull_interval=0.01).run()
    rounds = read_rounds(tmp_path / "a")
    assert [r["replies"] for r in rounds] == [3, 3]
    assert [r["messages_sent"] for r in rounds] == [4, 4]


def test_inactive_nodes_get_no_messages(tmp_path):
    grid = InProcessGrid(echo_client, num_nodes=4)
    job = make_job(tmp_path, "a", 0, FedAvg(min_available_nodes=4, min_train_nodes=1), rounds=3)
    job.active_nodes = lambda r: {1, 2, 3} if r < 3 else None
    MultiplexRunner(grid, [job]).run()
    rounds = read_rounds(tmp_path / "a")
    assert next(sorted(r["facilities"]) for r in rounds) == ["F01", "F02", "F03"]
    assert sorted(rounds[2]["facilities"]) == ["F01", "F02", "F03", "F04"]


def test_job_names_must_be_unique(tmp_path):
    grid = InProcessGrid(echo_client, num_nodes=2)
    jobs = [make_job(tmp_path, "a", 0, FedAvg(), 1), make_job(tmp_path, "a", 1, FedAvg(), 1)]
    with pytest.raises(ValueError, match="unique"):
        MultiplexRunner(grid, jobs)


def test_config_record_carries_the_job():
    job = Job("n", 3, FedAvg(), ArrayRecord(), 1, recorder=None)  # type: ignore[arg-type]
    record = job.config_record(5, {"x": 1})
    assert dict(record) == {"job-index": 3, "job-name": "n", "server-round": 5, "x": 1}
    assert isinstance(record, ConfigRecord)
    job.checkpoint_round = 4  # once checkpointed, facilities are told which round it is of
    assert job.config_record(5, {})["checkpoint-round"] == 4


class CountingGrid(InProcessGrid):
    """Records, at every push, how many messages each node has outstanding (not yet pulled)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.outstanding: dict[int, int] = {}
        self.peak = 0

    def push_messages(self, messages):
        messages = list(messages)
        for m in messages:
            n = m.metadata.dst_node_id
            self.outstanding[n] = self.outstanding.get(n, 0) + 1
            self.peak = max(self.peak, self.outstanding[n])
        return super().push_messages(messages)

    def pull_messages(self, message_ids):
        replies = list(super().pull_messages(message_ids))
        for r in replies:
            self.outstanding[r.metadata.src_node_id] -= 1
        return replies


@pytest.mark.parametrize("window", [1, 2, 5])
def test_messages_go_out_in_a_window_per_node_and_results_do_not_depend_on_it(tmp_path, window):
    grid = CountingGrid(echo_client, num_nodes=3)
    jobs = [
        make_job(tmp_path / str(window), f"j{i}", i, FedAvg(min_available_nodes=3), rounds=2)
        for i in range(4)
    ]
    MultiplexRunner(grid, jobs, window=window).run()
    assert grid.peak == min(window, 4)
    for i, job in enumerate(jobs):
        np.testing.assert_allclose(record_to_arrays(job.arrays)["global/w"], [2.0 * (i + 1)] * 3)


class TrickleGrid(InProcessGrid):
    """Hands back at most one reply per pull while a fake clock advances 1 s per pull."""

    def __init__(self, *args, clock: list[float], **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.clock = clock

    def pull_messages(self, message_ids):
        self.clock[0] += 1.0
        return list(super().pull_messages(list(message_ids)[:1]))


def test_a_long_batch_is_waited_for_while_replies_keep_coming(tmp_path, monkeypatch):
    """12 replies 1 s apart with a 3-s timeout: the timeout is for silence, not the batch."""
    clock = [0.0]
    monkeypatch.setattr("hierfedcea.engine.time.monotonic", lambda: clock[0])
    monkeypatch.setattr("hierfedcea.engine.time.sleep", lambda s: None)
    grid = TrickleGrid(echo_client, num_nodes=3, clock=clock)
    jobs = [
        make_job(tmp_path, f"j{i}", i, FedAvg(min_available_nodes=3), rounds=1) for i in range(4)
    ]
    MultiplexRunner(grid, jobs, round_timeout=3.0, window=1).run()
    assert clock[0] > 3.0 * 4  # longer than the timeout, in every round and the final one
    for job in jobs:
        assert read_final(tmp_path / job.name)["missing_replies"] == 0
        assert [r["replies"] for r in read_rounds(tmp_path / job.name)] == [3]


class SnapshotGrid(InProcessGrid):
    """Flower's simulation engine in miniature: each outstanding message of a node runs on a
    *copy* of the node's context taken when it was dispatched, and the node keeps the context
    that comes back last (here: all outstanding messages of a node are dispatched together
    and come back in push order)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.inbox: list[Message] = []

    def push_messages(self, messages):
        ids = []
        for m in messages:
            m.metadata.__dict__["_message_id"] = f"m{len(self.pushed) + len(self.inbox)}"
            self.inbox.append(m)
            ids.append(m.metadata.message_id)
        return ids

    def pull_messages(self, message_ids):
        batch, self.inbox = self.inbox, []
        snapshots = {}
        for m in batch:  # dispatch: every message gets the context as it is now
            node = m.metadata.dst_node_id
            snapshots[m.metadata.message_id] = copy.deepcopy(self.contexts[node])
        for m in batch:
            context = snapshots[m.metadata.message_id]
            self.pushed.append(m)
            self._replies[m.metadata.message_id] = self.client(m, context)
            self.contexts[m.metadata.dst_node_id] = context  # last writer wins
        return super().pull_messages(message_ids)


def counting_client(msg: Message, context: Context) -> Message:
    """Counts, per job, the rounds this node has trained in, in ``context.state``."""
    key = f"job{int(msg.content['config']['job-index'])}"
    record = context.state.config_records.get(key)
    count = int(record["rounds"]) + 1 if record is not None else 1
    context.state[key] = ConfigRecord({"rounds": count})
    reply = echo_client(msg, context)
    reply.content["metrics"]["rounds-seen"] = float(count)
    return reply


@pytest.mark.parametrize("window", [1, 2])
def test_one_message_per_node_in_flight_keeps_every_state_update(tmp_path, window):
    grid = SnapshotGrid(counting_client, num_nodes=3)
    jobs = [
        make_job(tmp_path / str(window), f"j{i}", i, FedAvg(min_available_nodes=3), rounds=3)
        for i in range(2)
    ]
    MultiplexRunner(grid, jobs, window=window).run()
    seen = [
        m["rounds-seen"]
        for job in jobs
        for m in read_rounds(tmp_path / str(window) / job.name)[-1]["facilities"].values()
    ]
    if window == 1:  # the default: nothing lost
        assert seen == [3.0] * 6
    else:  # the hazard the default avoids: one job's update overwritten by the other's
        assert min(seen) < 3.0


def test_the_default_window_is_one_message_per_node():
    from hierfedcea.config import RunConfig

    assert RunConfig().engine.window == 1
    assert MultiplexRunner(InProcessGrid(echo_client, num_nodes=1), []).window == 1
