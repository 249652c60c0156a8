"""Sending a round's messages and collecting replies without letting one facility stall it.

:class:`Exchanger` pushes messages in a window per node, at most ``max_in_flight`` in all
(:mod:`hierfedcea.inflight`), and pulls replies until every one is in or none has come for a
timeout (an *inactivity* timeout, so a long batch is waited for as long as replies keep
coming).  It remembers, for the whole run:

* which nodes have replied at least once (*warm*): while a node that has never replied is
  pending, the wait is ``first_reply_timeout`` instead of ``round_timeout``, because its
  first message pays the cold start (a worker process, caches being filled); a node gets
  that allowance once (a node that never answers does not cost it every round);
* which messages timed out (*stale*): they are still queued at, or being worked on by,
  their node.  :meth:`Exchanger.drain` pulls their replies before the next round (they are
  *late*: recorded, never aggregated), so that a new message does not queue behind them;
  it waits at most ``drain_timeout`` and then gives the rest up (*lost*);
* which facility each node is (from the ``facility`` record of its replies), so that faults
  are recorded by facility.

:class:`RoundGrid` is the Grid a strategy sees during a round: the round's nodes, and
``send_and_receive`` through the exchanger (so an identity query
obeys the same timeouts and is not queued behind a stale message).  :class:`Fleet` waits, a
bounded time, for nodes that are no longer connected (a lost SuperNode), then lets the round
go on with the nodes it has and says who is missing: Flower's own ``sample_nodes`` would
wait forever.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from logging import INFO, WARNING

from flwr.app import Message, RecordDict
from flwr.serverapp import Grid
from flwr.supercore import log
from flwr.supercore.run import Run

from hierfedcea.inflight import PushSchedule
from hierfedcea.strategies.records import FACILITY_RECORD, config_str

__all__ = ["ExchangeResult", "Exchanger", "Fleet", "LateReply", "RoundGrid", "facility_of_reply"]


def facility_of_reply(reply: Message) -> str | None:
    """The ``facility-id`` a reply states, if any."""
    if not reply.has_content():
        return None
    return config_str(reply.content.config_records.get(FACILITY_RECORD), "facility-id")


@dataclass
class ExchangeResult:
    """What one exchange got back.

    Attributes
    ----------
    replies : dict
        ``{sent message id: reply}`` (error replies included).
    timed_out : list of Message
        Sent messages without a reply when the exchange gave up (now stale).
    refused : list of Message
        Messages the link did not accept (e.g. to an unknown node).
    """

    replies: dict[str, Message] = field(default_factory=dict)
    timed_out: list[Message] = field(default_factory=list)
    refused: list[Message] = field(default_factory=list)


@dataclass(frozen=True)
class LateReply:
    """A reply that came after its exchange gave up on it (``reply`` None: given up)."""

    message: Message
    reply: Message | None


class Exchanger:
    """Push messages in a window per node; pull replies with inactivity timeouts.

    Parameters
    ----------
    grid : Grid
        The ServerApp's grid.
    round_timeout : float
        Seconds without any reply after which an exchange gives up on the missing ones.
    first_reply_timeout : float
        The same while some pending node has never replied in this run (cold start).
    drain_timeout : float
        Longest wait of :meth:`drain` for stale messages' replies.
    pull_interval : float
        Seconds between polls.
    window : int
        Messages outstanding per node at a time.
    max_in_flight : int
        Messages outstanding in all at a time (0: no cap): Flower's simulation engine scans
        every stored message for every node on every tick (:mod:`hierfedcea.inflight`).
    """

    def __init__(
        self,
        grid: Grid,
        *,
        round_timeout: float = 600.0,
        first_reply_timeout: float = 1800.0,
        drain_timeout: float = 60.0,
        pull_interval: float = 0.01,
        window: int = 1,
        max_in_flight: int = 0,
    ) -> None:
        if window < 1:
            raise ValueError(f"window must be >= 1. Found {window!r}")
        if max_in_flight < 0:
            raise ValueError(f"max_in_flight must be >= 0 (0: no cap). Found {max_in_flight!r}")
        self.grid = grid
        self.round_timeout = round_timeout
        self.first_reply_timeout = first_reply_timeout
        self.drain_timeout = drain_timeout
        self.pull_interval = pull_interval
        self.window = window
        self.max_in_flight = max_in_flight
        self.warm: set[int] = set()
        self.tried: set[int] = set()  # nodes that used up their cold-start allowance
        self.stale: dict[str, Message] = {}
        self.node_facility: dict[int, str] = {}

    def facility(self, node: int) -> str:
        """The facility id of ``node`` (``node-<id>`` while it has not said)."""
        return self.node_facility.get(node, f"node-{node}")

    def _note(self, reply: Message) -> None:
        node = reply.metadata.src_node_id
        self.warm.add(node)
        fid = facility_of_reply(reply)
        if fid is not None:
            self.node_facility[node] = fid

    def _timeout(self, pending: Iterable[int]) -> float:
        cold = any(n not in self.warm and n not in self.tried for n in pending)
        return self.first_reply_timeout if cold else self.round_timeout

    def exchange(
        self,
        messages: Sequence[Message],
        progress: Callable[[int, int], None] | None = None,
    ) -> ExchangeResult:
        """Push ``messages`` and pull their replies (see the module docstring).

        Pushing sets each message's ``metadata.message_id``.  Messages still unanswered at
        the end become stale (see :meth:`drain`).  ``progress(received, expected)`` is
        called after every poll (a progress display).
        """
        schedule = PushSchedule(
            messages, lambda m: m.metadata.dst_node_id, window=self.window, limit=self.max_in_flight
        )
        pending: dict[str, Message] = {}
        result = ExchangeResult()

        def push(batch: list[Message]) -> None:
            if not batch:
                return
            accepted = set(self.grid.push_messages(batch))
            for m in batch:
                if m.metadata.message_id in accepted:
                    pending[m.metadata.message_id] = m
                else:
                    result.refused.append(m)
                    schedule.release(m.metadata.dst_node_id)

        push(schedule.take())
        last = time.monotonic()
        while pending or schedule.queued:
            if not pending:  # every outstanding message was refused: push the next ones
                push(schedule.take())
                continue
            nodes = {m.metadata.dst_node_id for m in pending.values()}
            if time.monotonic() - last >= self._timeout(nodes):
                break
            for reply in self.grid.pull_messages(list(pending)):
                last = time.monotonic()
                rid = reply.metadata.reply_to_message_id
                sent = pending.pop(rid, None)
                if sent is None:
                    continue
                result.replies[rid] = reply
                if not reply.has_error():
                    self._note(reply)
                schedule.release(sent.metadata.dst_node_id)
            push(schedule.take())
            if progress is not None:
                progress(len(result.replies), len(messages))
            if pending:
                time.sleep(min(0.5, max(self.pull_interval, 2e-4 * len(pending))))
        if result.refused:
            nodes_refused = sorted({m.metadata.dst_node_id for m in result.refused})
            log(
                WARNING,
                "the link refused %d messages (to nodes %s)",
                len(result.refused),
                nodes_refused[:10],
            )
        result.timed_out = list(pending.values())
        never_sent = schedule.remaining()
        self.stale.update(pending)
        self.tried.update(m.metadata.dst_node_id for m in result.timed_out)
        if result.timed_out or never_sent:
            log(
                WARNING,
                "%d replies missing (none for %.0f s); going on",
                len(result.timed_out) + len(never_sent),
                self._timeout({m.metadata.dst_node_id for m in result.timed_out}),
            )
        result.timed_out.extend(never_sent)
        return result

    def drain(self, timeout: float | None = None) -> list[LateReply]:
        """Pull the replies of stale messages; give up on the rest after a wait.

        Waits up to ``timeout`` (default :attr:`drain_timeout`) for all of them; those that
        do not come are given up (returned with ``reply=None``) and forgotten.
        """
        late: list[LateReply] = []
        if not self.stale:
            return late
        wait = self.drain_timeout if timeout is None else timeout
        deadline = time.monotonic() + wait
        while self.stale:
            for reply in self.grid.pull_messages(list(self.stale)):
                sent = self.stale.pop(reply.metadata.reply_to_message_id, None)
                if sent is not None:
                    late.append(LateReply(sent, reply))
                    if not reply.has_error():
                        self._note(reply)
            if not self.stale or time.monotonic() >= deadline:
                break
            time.sleep(max(self.pull_interval, 0.05))
        if late:
            log(INFO, "%d late replies drained (not aggregated)", len(late))
        if self.stale:
            log(WARNING, "%d stale messages given up after %.0f s", len(self.stale), wait)
            late.extend(LateReply(m, None) for m in self.stale.values())
            self.stale.clear()
        return late


class Fleet:
    """The nodes a round can use: connected ones, after a bounded wait for lost ones.

    Parameters
    ----------
    grid : Grid
        The ServerApp's grid.
    expected : int
        Nodes the run expects (the federation's size).
    node_wait : float
        Seconds to wait for missing nodes before a round goes on without them.  A shortfall
        is waited for once: the next rounds go on at once until the count changes again.
    poll : float
        Seconds between looks at the connected nodes while waiting.
    """

    def __init__(self, grid: Grid, expected: int, node_wait: float, poll: float = 0.5) -> None:
        self.grid = grid
        self.expected = expected
        self.node_wait = node_wait
        self.poll = poll
        self.seen: set[int] = set()
        self._settled: int | None = None  # a connected count already waited out

    def connected(self) -> list[int]:
        """Connected nodes (after waiting, if some are missing; see the class docstring)."""
        nodes = sorted(self.grid.get_node_ids())
        if len(nodes) < self.expected and len(nodes) != self._settled:
            deadline = time.monotonic() + self.node_wait
            while len(nodes) < self.expected and time.monotonic() < deadline:
                time.sleep(self.poll)
                nodes = sorted(self.grid.get_node_ids())
            if len(nodes) < self.expected:
                log(
                    WARNING,
                    "%d of %d nodes connected after waiting %.0f s; going on without the others",
                    len(nodes),
                    self.expected,
                    self.node_wait,
                )
                self._settled = len(nodes)
        if len(nodes) >= self.expected:
            self._settled = None
        self.seen.update(nodes)
        return nodes

    def missing(self, nodes: Iterable[int]) -> list[int]:
        """Nodes seen earlier in the run that are not in ``nodes``."""
        return sorted(self.seen - set(nodes))


class RoundGrid(Grid):
    """The Grid a strategy sees in a round: ready nodes only; queries through the exchanger.

    Parameters
    ----------
    grid : Grid
        The real grid (pushes and pulls go to it).
    exchanger : Exchanger
        Used by :meth:`send_and_receive`.
    nodes : sequence of int
        The nodes of this round.
    """

    def __init__(self, grid: Grid, exchanger: Exchanger, nodes: Sequence[int]) -> None:
        self._grid = grid
        self._exchanger = exchanger
        self._nodes = list(nodes)

    def __getattr__(self, name: str) -> object:
        # anything else a grid offers (e.g. pull_interval)
        return getattr(self._grid, name)

    @property
    def run(self) -> Run:
        """The run."""
        return self._grid.run

    def set_run(self, run: Run) -> None:
        """Set the run of the real grid."""
        self._grid.set_run(run)

    def create_message(
        self,
        content: RecordDict,
        message_type: str,
        dst_node_id: int,
        group_id: str,
        ttl: float | None = None,
    ) -> Message:
        """Create a message on the real grid (deprecated in Flower)."""
        return self._grid.create_message(content, message_type, dst_node_id, group_id, ttl)

    def get_node_ids(self) -> Iterable[int]:
        """The round's ready nodes."""
        return list(self._nodes)

    def push_messages(self, messages: Iterable[Message]) -> Iterable[str]:
        """Push to the real grid."""
        return self._grid.push_messages(messages)

    def pull_messages(self, message_ids: Iterable[str]) -> Iterable[Message]:
        """Pull from the real grid."""
        return self._grid.pull_messages(message_ids)

    def send_and_receive(
        self, messages: Iterable[Message], *, timeout: float | None = None
    ) -> Iterable[Message]:
        """Exchange ``messages`` with the exchanger's timeouts.

        ``timeout`` is not used: a first contact must be allowed its cold start, and a
        later one the round timeout.
        """
        return list(self._exchanger.exchange(list(messages)).replies.values())
