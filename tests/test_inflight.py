"""PushSchedule: a window per node and a cap on messages in flight, alone and in the Exchanger."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from flwr.app import ConfigRecord, Message, RecordDict

from hierfedcea.exchange import Exchanger
from hierfedcea.inflight import PushSchedule
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.strategies.records import arrays_to_record

from .test_engine import echo_client


def _schedule(per_node: dict[int, int], window: int, limit: int) -> PushSchedule[tuple[int, int]]:
    messages = [(node, k) for node, count in per_node.items() for k in range(count)]
    return PushSchedule(messages, lambda m: m[0], window=window, limit=limit)


def _drive(
    schedule: PushSchedule[tuple[int, int]], answer_first: int
) -> list[list[tuple[int, int]]]:
    """Take, then release the ``answer_first`` oldest outstanding, until all are done."""
    batches, outstanding = [], []
    while True:
        batch = schedule.take()
        batches.append(batch)
        outstanding.extend(batch)
        if not outstanding:
            return batches
        done, outstanding = outstanding[:answer_first], outstanding[answer_first:]
        for node, _ in done:
            schedule.release(node)


def test_no_cap_pushes_one_message_per_node_then_the_next_when_answered():
    schedule = _schedule({1: 3, 2: 1, 3: 2}, window=1, limit=0)
    assert schedule.take() == [(1, 0), (2, 0), (3, 0)]
    assert schedule.take() == []  # every node has its window full
    schedule.release(3)
    assert schedule.take() == [(3, 1)]
    assert (schedule.queued, schedule.in_flight) == (2, 3)


def test_the_cap_bounds_messages_in_flight_and_every_message_goes_out_once_in_order():
    per_node = {n: 1 + n % 3 for n in range(1, 41)}
    schedule = _schedule(per_node, window=2, limit=7)
    seen: list[tuple[int, int]] = []
    outstanding: Counter[int] = Counter()
    while True:
        batch = schedule.take()
        seen.extend(batch)
        outstanding.update(node for node, _ in batch)
        assert sum(outstanding.values()) <= 7
        assert all(c <= 2 for c in outstanding.values())
        assert schedule.in_flight == sum(outstanding.values())
        if not outstanding:
            break
        node = min(outstanding)  # answer one at a time, any order
        outstanding[node] -= 1
        outstanding += Counter()  # drop zeros
        schedule.release(node)
    assert sorted(seen) == sorted((n, k) for n, c in per_node.items() for k in range(c))
    for node in per_node:  # a node's own messages keep their order
        ks = [k for n, k in seen if n == node]
        assert ks == sorted(ks)
    assert schedule.queued == 0
    assert schedule.remaining() == []


def test_under_the_cap_nodes_are_served_round_robin():
    """With room for 2, nodes 1..4 (two messages each) go 1, 2 | 3, 4 | 1, 2 | 3, 4."""
    batches = _drive(_schedule({1: 2, 2: 2, 3: 2, 4: 2}, window=1, limit=2), answer_first=2)
    assert [[n for n, _ in b] for b in batches if b] == [[1, 2], [3, 4], [1, 2], [3, 4]]


def test_a_release_for_a_node_with_nothing_outstanding_changes_nothing():
    schedule = _schedule({1: 2}, window=1, limit=1)
    schedule.release(1)
    schedule.release(99)
    assert schedule.take() == [(1, 0)]
    assert schedule.take() == []
    assert schedule.remaining() == [(1, 1)]


@pytest.mark.parametrize(("window", "limit"), [(0, 0), (1, -1)])
def test_bad_window_or_cap_is_rejected(window, limit):
    with pytest.raises(ValueError, match=r"window|limit"):
        PushSchedule([], lambda m: 0, window=window, limit=limit)


class CountingGrid(InProcessGrid):
    """Records the most messages pushed and not yet pulled (in all, and per node)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.out: dict[str, int] = {}
        self.peak = self.peak_per_node = 0

    def push_messages(self, messages):
        messages = list(messages)
        ids = list(super().push_messages(messages))
        for m in messages:
            self.out[m.metadata.message_id] = m.metadata.dst_node_id
        self.peak = max(self.peak, len(self.out))
        self.peak_per_node = max(self.peak_per_node, *Counter(self.out.values()).values())
        return ids

    def pull_messages(self, message_ids):
        replies = list(super().pull_messages(message_ids))
        for r in replies:
            self.out.pop(r.metadata.reply_to_message_id, None)
        return replies


def _messages(nodes: range, per_node: int) -> list[Message]:
    return [
        Message(
            content=RecordDict(
                {
                    "config": ConfigRecord({"job-index": job, "server-round": 1}),
                    "arrays": arrays_to_record({"global/w": np.zeros(3, dtype=np.float32)}),
                }
            ),
            message_type="train",
            dst_node_id=n,
        )
        for job in range(per_node)
        for n in nodes
    ]


@pytest.mark.parametrize(("limit", "peak"), [(0, 12), (5, 5)])
def test_the_exchanger_keeps_at_most_max_in_flight_outstanding_and_gets_every_reply(limit, peak):
    grid = CountingGrid(echo_client, num_nodes=12)
    exchanger = Exchanger(grid, window=1, max_in_flight=limit, pull_interval=1e-4)
    messages = _messages(range(1, 13), per_node=3)
    result = exchanger.exchange(messages)
    assert len(result.replies) == 36
    assert not result.timed_out
    assert not result.refused
    assert grid.peak == peak
    assert grid.peak_per_node == 1
    assert set(result.replies) == {m.metadata.message_id for m in messages}


def test_the_exchanger_rejects_a_negative_cap():
    with pytest.raises(ValueError, match="max_in_flight"):
        Exchanger(CountingGrid(echo_client, num_nodes=1), max_in_flight=-1)
