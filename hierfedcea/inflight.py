"""Which queued messages to push next: a window per node and a cap on all in flight.

Flower 1.42's simulation engine hands pushed messages to its workers on a 0.1-s tick, and
on every tick its in-memory link (``InMemoryLinkState.get_message_ins``, called once per
node) walks *every* stored message, checking each one's expiry and federation, for *every*
node: a tick costs (nodes x messages stored) checks, ~4 us of CPU each on the (loaded)
reference machine (docs/performance.md, "Fleet scaling").  A message stays stored from its
push until the ServerApp pulls its reply, so pushing a whole round at once (one message per
facility) costs N^2 checks on every tick of the round: ~0.4 s of CPU per tick at 300
facilities, ~4 s at 1,000, on the same process and GIL as the ServerApp and the engine's
dispatch threads.  With at most ``limit`` messages in
flight a tick costs N x ``limit`` checks and each message lives about one tick; a node gets
at most one message per tick, so a round needs at least N / ``limit`` ticks.

:class:`PushSchedule` decides what to push: at most ``window`` messages outstanding per node
(one under Flower's simulation engine, see :class:`hierfedcea.exchange.Exchanger`) and
at most ``limit`` in all, nodes served round-robin in the order their first message came.
It is pure bookkeeping (no Flower import): the caller pushes what :meth:`take` returns and
calls :meth:`release` for every message that is answered, refused or given up.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Generic, TypeVar

__all__ = ["PushSchedule"]

T = TypeVar("T")


class PushSchedule(Generic[T]):
    """Queue of messages to push, per node, under a per-node window and an overall cap.

    Parameters
    ----------
    messages : iterable
        The messages, in the order they should go out for each node.
    node_of : callable
        ``node_of(message) -> destination node id``.
    window : int
        Messages outstanding per node at a time (>= 1).
    limit : int
        Messages outstanding in all at a time; 0: no cap (only the per-node window).
    """

    def __init__(
        self, messages: Iterable[T], node_of: Callable[[T], int], *, window: int, limit: int = 0
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1. Found {window!r}")
        if limit < 0:
            raise ValueError(f"limit must be >= 0 (0: no cap). Found {limit!r}")
        self.window, self.limit = window, limit
        self._queues: dict[int, deque[T]] = {}
        self.queued = 0  # messages not handed out yet
        for m in messages:
            self._queues.setdefault(node_of(m), deque()).append(m)
            self.queued += 1
        self._ready: deque[int] = deque(self._queues)  # nodes with a message and a free slot
        self._outstanding: dict[int, int] = dict.fromkeys(self._queues, 0)
        self.in_flight = 0  # handed out and not released

    def take(self) -> list[T]:
        """Messages to push now (each counted outstanding until :meth:`release`)."""
        out: list[T] = []
        while self._ready and not (self.limit and self.in_flight >= self.limit):
            node = self._ready.popleft()
            queue = self._queues[node]
            out.append(queue.popleft())
            self._outstanding[node] += 1
            self.in_flight += 1
            self.queued -= 1
            if queue and self._outstanding[node] < self.window:
                self._ready.append(node)  # round-robin: its next message after the others'
        return out

    def remaining(self) -> list[T]:
        """The messages not handed out yet, node by node (e.g. those never sent)."""
        return [m for queue in self._queues.values() for m in queue]

    def release(self, node: int) -> None:
        """A message to ``node`` is done (answered, refused or given up): free its slot."""
        if self._outstanding.get(node, 0) <= 0:
            return
        was_full = self._outstanding[node] >= self.window  # then it is not in the ready ring
        self._outstanding[node] -= 1
        self.in_flight -= 1
        if was_full and self._queues[node]:
            self._ready.append(node)
