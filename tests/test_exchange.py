"""Fault injection at the exchange: slow, cold, failing and lost facilities (fake clock).

Replies become available after a per-node, per-round delay on a fake clock (``time.sleep``
advances it), so timeouts of minutes are tested in milliseconds.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from flwr.app import Context, Message
from flwr.serverapp.strategy import FedAvg

from hierfedcea.engine import Job, MultiplexRunner
from hierfedcea.exchange import Exchanger, Fleet, RoundGrid
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import JobRecorder, read_final, read_rounds
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays

from .test_engine import echo_client


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def monotonic(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += max(seconds, 1e-3)


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    c = Clock()
    monkeypatch.setattr("hierfedcea.exchange.time.monotonic", c.monotonic)
    monkeypatch.setattr("hierfedcea.exchange.time.sleep", c.sleep)
    return c


Delay = Callable[[int, int, str], float]  # (node, round, message type) -> seconds


class LaggyGrid(InProcessGrid):
    """Replies come ``delay(node, round, type)`` fake seconds after the push (inf: never)."""

    def __init__(self, *args, clock: Clock, delay: Delay, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.clock = clock
        self.delay = delay
        self.ready: dict[str, float] = {}
        self.connected: set[int] | None = None  # None: every node

    def get_node_ids(self):
        nodes = list(super().get_node_ids())
        return nodes if self.connected is None else [n for n in nodes if n in self.connected]

    def push_messages(self, messages):
        messages = list(messages)
        ids = list(super().push_messages(messages))
        for m in messages:
            config = m.content["config"]
            rnd = int(config["server-round"]) if "server-round" in config else 0
            lag = self.delay(m.metadata.dst_node_id, rnd, m.metadata.message_type)
            self.ready[m.metadata.message_id] = self.clock.now + lag
        return ids

    def pull_messages(self, message_ids):
        due = [i for i in message_ids if self.ready.get(i, np.inf) <= self.clock.now]
        return super().pull_messages(due)


def _job(tmp_path, rounds: int = 3) -> Job:
    return Job(
        name="a",
        index=0,
        strategy=FedAvg(min_available_nodes=1, min_train_nodes=1, min_evaluate_nodes=1),
        initial_arrays=arrays_to_record({"global/w": np.zeros(3, dtype=np.float32)}),
        num_rounds=rounds,
        recorder=JobRecorder(tmp_path / "a"),
    )


def test_a_cold_start_longer_than_the_round_timeout_is_waited_for_once(tmp_path, clock):
    """Node 1's first message takes 120 s (cold start), later ones 1 s; the timeout is 10 s."""
    grid = LaggyGrid(
        echo_client,
        num_nodes=3,
        clock=clock,
        delay=lambda n, r, t: 120.0 if r == 1 and n == 1 else 1.0,
    )
    job = _job(tmp_path)
    MultiplexRunner(grid, [job], round_timeout=10.0, first_reply_timeout=300.0).run()
    rounds = read_rounds(tmp_path / "a")
    assert [r["replies"] for r in rounds] == [3, 3, 3]
    assert all(not r["faults"]["timeouts"] for r in rounds)


def test_a_node_that_never_answers_costs_the_cold_start_allowance_once(tmp_path, clock):
    grid = LaggyGrid(
        echo_client, num_nodes=3, clock=clock, delay=lambda n, r, t: np.inf if n == 3 else 1.0
    )
    job = _job(tmp_path)
    t0 = clock.now
    MultiplexRunner(
        grid, [job], round_timeout=10.0, first_reply_timeout=300.0, drain_timeout=5.0
    ).run()
    rounds = read_rounds(tmp_path / "a")
    assert [r["faults"]["timeouts"] for r in rounds] == [["node-3"]] * 3
    assert [r["replies"] for r in rounds] == [2, 2, 2]
    # 300 s once, then 10 s per round (+ drains of 5 s), not 300 s every round
    assert clock.now - t0 < 300 + 4 * (10 + 5 + 2) + 20


def test_late_replies_are_drained_recorded_and_not_aggregated(tmp_path, clock):
    """Node 2 answers round 1 after 30 s, beyond the 10-s timeout: its reply is late."""
    grid = LaggyGrid(
        echo_client,
        num_nodes=3,
        clock=clock,
        delay=lambda n, r, t: 30.0 if (n, r) == (2, 1) else 1.0,
    )
    job = _job(tmp_path)
    MultiplexRunner(grid, [job], round_timeout=10.0, drain_timeout=60.0).run()
    rounds = read_rounds(tmp_path / "a")
    # a node is known by its facility id once it has replied: in round 1 it had not
    assert rounds[0]["faults"]["timeouts"] == ["node-2"]
    assert rounds[0]["replies"] == 2
    assert rounds[1]["faults"]["late"] == {"F02": 1}
    assert rounds[1]["replies"] == 3
    # FedAvg of (+1 per round) over the replies it got: the late one moved nothing
    np.testing.assert_allclose(record_to_arrays(job.arrays)["global/w"], [3.0] * 3)


def test_error_replies_are_recorded_with_their_reason(tmp_path):
    def flaky(msg: Message, context: Context) -> Message:
        if context.node_id == 2 and int(msg.content["config"]["server-round"]) == 2:
            raise RuntimeError("sensor bus down")
        return echo_client(msg, context)

    job = _job(tmp_path)
    MultiplexRunner(InProcessGrid(flaky, num_nodes=3), [job]).run()
    rounds = read_rounds(tmp_path / "a")
    assert "sensor bus down" in rounds[1]["faults"]["errors"]["F02"]
    assert rounds[1]["replies"] == 3  # the error reply is counted, not aggregated
    assert len(rounds[1]["facilities"]) == 2
    assert not rounds[2]["faults"]["errors"]


def test_a_lost_node_is_waited_for_a_bounded_time_then_recorded_as_missing(tmp_path, clock):
    grid = LaggyGrid(echo_client, num_nodes=4, clock=clock, delay=lambda n, r, t: 1.0)
    job = _job(tmp_path, rounds=4)
    lost_after = 2

    def progress(r, m, jobs, s):
        if r == lost_after:
            grid.connected = {1, 2, 3}  # node 4's SuperNode is gone for good

    t0 = clock.now
    MultiplexRunner(grid, [job], node_wait=60.0, progress=progress).run()
    rounds = read_rounds(tmp_path / "a")
    assert [r["round"] for r in rounds] == [1, 2, 3, 4]
    assert [r["messages_sent"] for r in rounds] == [4, 4, 3, 3]
    assert [r["faults"]["missing"] for r in rounds] == [[], [], ["F04"], ["F04"]]
    assert read_final(tmp_path / "a")["faults"]["missing"] == ["F04"]
    assert clock.now - t0 < 60.0 + 30.0  # waited once, not every round


def test_fleet_goes_on_at_once_when_the_shortfall_was_already_waited_out(clock):
    grid = LaggyGrid(echo_client, num_nodes=3, clock=clock, delay=lambda n, r, t: 1.0)
    grid.connected = {1, 2}
    fleet = Fleet(grid, expected=3, node_wait=30.0)
    assert fleet.connected() == [1, 2]
    waited = clock.now
    assert waited >= 30.0
    assert fleet.connected() == [1, 2]
    assert clock.now == waited
    grid.connected = {1}  # a second loss is waited for again
    fleet.connected()
    assert clock.now >= waited + 30.0


def test_identity_queries_go_through_the_exchanger_with_its_cold_start_allowance(clock):
    """A query to a cold node is answered even if it takes longer than the caller's timeout."""
    grid = LaggyGrid(echo_client, num_nodes=2, clock=clock, delay=lambda n, r, t: 90.0)
    exchanger = Exchanger(grid, round_timeout=5.0, first_reply_timeout=120.0)
    view = RoundGrid(grid, exchanger, [1, 2])
    queries = [
        Message(content=echo_query_content(), message_type="query", dst_node_id=n) for n in (1, 2)
    ]
    replies = list(view.send_and_receive(queries, timeout=1.0))
    assert len(replies) == 2
    assert list(view.get_node_ids()) == [1, 2]


def echo_query_content():
    from flwr.app import ConfigRecord, RecordDict

    return RecordDict(
        {
            "config": ConfigRecord({"job-index": 0, "server-round": 0}),
            "arrays": arrays_to_record({"global/w": np.zeros(3, dtype=np.float32)}),
        }
    )
