"""Drive several federated jobs in lockstep through one Flower Grid.

Ray costs seconds to start for every ``flwr run``, and a round of 30 tiny messages leaves the
simulation engine mostly idle (it polls every 0.1 s).  :class:`MultiplexRunner` therefore runs
many *jobs* (a strategy on a fleet with a seed) in one run: each round it asks every job's
strategy for its messages (standard ``Strategy.configure_train``), pushes all of them at once,
pulls the replies, and hands each job its own replies (``aggregate_train``).  A job is any
``flwr.serverapp.strategy.Strategy``: our own strategies and Flower's stock ones alike.

Faults stay local: a job whose strategy raises is marked failed (logged, recorded) and the
others go on; replies that arrive after the round timeout are dropped for that round.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from logging import ERROR, WARNING
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from flwr.app import ArrayRecord, ConfigRecord, Message, MetricRecord, RecordDict
from flwr.serverapp import Grid
from flwr.serverapp.strategy import Strategy
from flwr.supercore import log

from hierfedcea.bundle import bundle_messages, split_reply
from hierfedcea.inflight import PushSchedule
from hierfedcea.results import JobRecorder, fleet_summary
from hierfedcea.strategies.records import config_str, content_bytes, metrics_to_dict

__all__ = ["Checkpointable", "Job", "MultiplexRunner", "ReportingStrategy"]


#: Metrics a facility's reply carries about the model it *received* (evaluated before training).
EVAL_PREFIX = "eval."


@runtime_checkable
class Checkpointable(Protocol):
    """A strategy whose whole state can be saved and restored."""

    def save_state(self, directory: Path) -> None:
        """Save the state under ``directory``."""

    def load_state(self, directory: Path) -> int:
        """Restore the state saved under ``directory``; return the last completed round."""


@runtime_checkable
class ReportingStrategy(Protocol):
    """A strategy that describes its last aggregation (trust scores, clusters, ...)."""

    def last_report(self) -> dict[str, Any]:
        """JSON-friendly report of the last ``aggregate_train``."""


@dataclass
class Job:
    """One federated job of a multiplexed run.

    Parameters
    ----------
    name : str
        Unique name, also the job's output sub-directory.
    index : int
        Position in the run's job list (sent to facilities, which derive their job config).
    strategy : Strategy
        Any Flower Message-API strategy.
    initial_arrays : ArrayRecord
        Arrays handed to the first ``configure_train``.
    num_rounds : int
        Rounds this job runs.
    recorder : JobRecorder
        Where the job's outputs go.
    train_config, evaluate_config : dict
        Extra entries of the ConfigRecord sent with every train / evaluate message.
    active_nodes : callable, optional
        ``f(round) -> set of node ids`` allowed to receive this job's messages that round
        (e.g. a facility that joins late); None: all nodes.
    """

    name: str
    index: int
    strategy: Strategy
    initial_arrays: ArrayRecord
    num_rounds: int
    recorder: JobRecorder
    train_config: dict[str, Any] = field(default_factory=dict)
    evaluate_config: dict[str, Any] = field(default_factory=dict)
    active_nodes: Callable[[int], set[int] | None] | None = None
    arrays: ArrayRecord = field(init=False)
    failed: str | None = field(default=None, init=False)
    start_round: int = field(default=1, init=False)
    last_summary: dict[str, float] = field(default_factory=dict, init=False)

    def __post_init__(self) -> None:
        self.arrays = self.initial_arrays

    def config_record(self, server_round: int, extra: dict[str, Any]) -> ConfigRecord:
        """ConfigRecord for this job's messages of ``server_round``."""
        return ConfigRecord(
            {"job-index": self.index, "job-name": self.name, "server-round": server_round, **extra}
        )

    def fail(self, stage: str, err: BaseException) -> None:
        """Mark the job failed; the run goes on with the other jobs."""
        self.failed = f"{stage}: {type(err).__name__}: {err}"
        log(ERROR, "job %s failed in %s:\n%s", self.name, stage, traceback.format_exc())
        self.recorder.write_final({"failed": self.failed})


def _facility_of(reply: Message) -> str:
    fac = reply.content.config_records.get("facility") if reply.has_content() else None
    return config_str(fac, "facility-id") or f"node-{reply.metadata.src_node_id}"


def _metrics_of(reply: Message) -> dict[str, float]:
    if not reply.has_content():
        return {}
    out: dict[str, float] = {}
    for record in reply.content.metric_records.values():
        out.update(metrics_to_dict(record))
    return out


def _size_once(content: RecordDict, sizes: dict[int, int]) -> int:
    """``content_bytes(content)``, once per content object (``sizes`` keyed by ``id``)."""
    if id(content) not in sizes:
        sizes[id(content)] = content_bytes(content)
    return sizes[id(content)]


class MultiplexRunner:
    """Run :class:`Job` s in lockstep over one Grid.

    Parameters
    ----------
    grid : Grid
        The ServerApp's grid.
    jobs : sequence of Job
        The jobs; they may differ in strategy, seed and number of rounds.
    round_timeout : float
        Seconds without any reply after which a round (or the final evaluation) goes on
        without the missing replies; every reply restarts it.
    pull_interval : float
        Seconds between polls for replies.
    checkpoint_every : int
        Save checkpointable strategies every this many rounds (0: only at the end).
    bytes_every : int
        Size every message every this many rounds, and in round 1 and the last.
    window : int
        Messages outstanding per node at a time (see :meth:`exchange`); 1 under Flower's
        simulation engine, which may run two messages of one node at once on different
        workers and keeps only the context that comes back last.
    max_in_flight : int
        Messages outstanding in all at a time (0: no cap); see :mod:`hierfedcea.inflight`.
    progress : callable, optional
        ``f(round, max_round, jobs, seconds)`` called after each round (progress display).
    bundle : bool
        With several jobs, send each node one message per round carrying all the jobs'
        messages (:mod:`hierfedcea.bundle`; the ClientApp must understand bundles, as this
        project's does) instead of one message per job.
    """

    def __init__(
        self,
        grid: Grid,
        jobs: Sequence[Job],
        *,
        round_timeout: float = 600.0,
        pull_interval: float = 0.01,
        checkpoint_every: int = 10,
        bytes_every: int = 1,
        window: int = 1,
        max_in_flight: int = 0,
        progress: Callable[[int, int, Sequence[Job], float], None] | None = None,
        bundle: bool = False,
    ) -> None:
        names = [j.name for j in jobs]
        if len(set(names)) != len(names):
            raise ValueError(f"job names must be unique. Found {names}")
        self.grid = grid
        self.jobs = list(jobs)
        self.round_timeout = round_timeout
        self.pull_interval = pull_interval
        self.checkpoint_every = checkpoint_every
        self.bytes_every = bytes_every
        if window < 1:
            raise ValueError(f"window must be >= 1. Found {window!r}")
        self.window = window
        if max_in_flight < 0:
            raise ValueError(f"max_in_flight must be >= 0 (0: no cap). Found {max_in_flight!r}")
        self.max_in_flight = max_in_flight
        self.progress = progress
        self.bundle = bundle
        self._timing: dict[str, dict[str, float]] = {}

    # ------------------------------------------------------------------ exchange
    def exchange(self, messages: Sequence[Message]) -> dict[str, Message]:
        """Push ``messages`` and pull replies until all arrive or none comes for the timeout.

        Messages are pushed in a window of at most :attr:`window` outstanding per node: the
        next one for a node goes out when its previous reply arrives. Flower's simulation
        engine hands each node one message per 0.1 s tick anyway, and its in-memory link
        scans every stored message for every node on every tick, so pushing all jobs'
        messages at once (1050 for 35 jobs of 30 facilities) only burns a core in that scan;
        and two messages of one node in flight can be run at once on two workers, each with a
        copy of the node's context, so one job's state update is lost: keep the window at 1.
        At most :attr:`max_in_flight` messages are outstanding in all (0: no cap): the same
        scan is over every message pushed and not yet answered, so a whole round pushed at
        once costs (nodes x messages) per tick (:mod:`hierfedcea.inflight`).
        Replies are pulled at ``pull_interval``, less often while many are pending.

        Pushing sets each message's ``metadata.message_id``; a message the link refuses
        (e.g. addressed to an unknown node) is logged and not waited for.

        Returns
        -------
        dict
            ``{sent message id: reply}`` for the replies that arrived.
        """
        schedule = PushSchedule(
            messages, lambda m: m.metadata.dst_node_id, window=self.window, limit=self.max_in_flight
        )
        pending: dict[str, int] = {}  # message id -> node id
        refused: list[int] = []

        def push(batch: list[Message]) -> None:
            if not batch:
                return
            accepted = set(self.grid.push_messages(batch))
            for m in batch:
                if m.metadata.message_id in accepted:
                    pending[m.metadata.message_id] = m.metadata.dst_node_id
                else:
                    refused.append(m.metadata.dst_node_id)
                    schedule.release(m.metadata.dst_node_id)

        push(schedule.take())
        replies: dict[str, Message] = {}
        # an inactivity deadline: it moves on with every reply, so a long batch (a final
        # evaluation of many jobs) is waited for as long as replies keep coming
        deadline = time.monotonic() + self.round_timeout
        while (pending or schedule.queued) and time.monotonic() < deadline:
            if not pending:  # every outstanding message was refused: push the next ones
                push(schedule.take())
                continue
            for reply in self.grid.pull_messages(list(pending)):
                deadline = time.monotonic() + self.round_timeout
                rid = reply.metadata.reply_to_message_id
                replies[rid] = reply
                node = pending.pop(rid, None)
                if node is not None:
                    schedule.release(node)
            push(schedule.take())
            if pending:
                time.sleep(min(0.5, max(self.pull_interval, 2e-4 * len(pending))))
        if refused:
            log(WARNING, "the link refused %d messages (to nodes %s)", len(refused), refused[:10])
        missing = len(pending) + schedule.queued
        if missing:
            log(
                WARNING,
                "%d replies missing (none for %.0f s); going on",
                missing,
                self.round_timeout,
            )
        return replies

    def _active(self, server_round: int) -> list[Job]:
        return [
            j for j in self.jobs if not j.failed and j.start_round <= server_round <= j.num_rounds
        ]

    def _collect(
        self,
        jobs: Sequence[Job],
        server_round: int,
        stage: str,
        build: Callable[[Job], Iterable[Message]],
    ) -> tuple[dict[str, list[Message]], dict[str, list[Message]]]:
        """Build each job's messages, exchange them all, and split replies by job."""
        sent: dict[str, list[Message]] = {}
        self._timing = {}
        for job in jobs:
            t0 = time.perf_counter()
            try:
                msgs = list(build(job))
            except Exception as err:  # one job's bug must not end the others
                job.fail(f"configure_{stage}", err)
                continue
            allowed = job.active_nodes(server_round) if job.active_nodes else None
            if allowed is not None:
                msgs = [m for m in msgs if m.metadata.dst_node_id in allowed]
            sent[job.name] = msgs
            self._timing[job.name] = {"configure_s": time.perf_counter() - t0}
        t0 = time.perf_counter()
        if self.bundle and len(sent) > 1:
            by_job = self._exchange_bundled(jobs, sent)
        else:
            replies = self.exchange([m for msgs in sent.values() for m in msgs])
            by_job = {
                name: [
                    replies[m.metadata.message_id] for m in msgs if m.metadata.message_id in replies
                ]
                for name, msgs in sent.items()
            }
        exchange_s = time.perf_counter() - t0
        for timing in self._timing.values():
            timing["exchange_s"] = exchange_s
        return sent, by_job

    def _exchange_bundled(
        self, jobs: Sequence[Job], sent: dict[str, list[Message]]
    ) -> dict[str, list[Message]]:
        """Exchange one bundle per node (:mod:`hierfedcea.bundle`); split replies by job."""
        index = {j.name: j.index for j in jobs}
        name_of = {j.index: j.name for j in jobs}
        bundles = bundle_messages([(index[n], m) for n, msgs in sent.items() for m in msgs])
        replies = self.exchange([b.message for b in bundles])
        by_job: dict[str, list[Message]] = {name: [] for name in sent}
        for b in bundles:
            reply = replies.get(b.message.metadata.message_id)
            if reply is not None:
                for job, part in split_reply(b, reply).items():
                    by_job[name_of[job]].append(part)
        return by_job

    # ------------------------------------------------------------------ rounds
    def run(self) -> None:
        """Run every job to its last round, then its final evaluation."""
        max_round = max((j.num_rounds for j in self.jobs), default=0)
        first = min((j.start_round for j in self.jobs), default=1)
        for server_round in range(first, max_round + 1):
            if not any(j.failed is None for j in self.jobs):
                break  # every job failed: nothing left to run
            t0 = time.perf_counter()

            def build(job: Job, r: int = server_round) -> Iterable[Message]:
                return job.strategy.configure_train(
                    r, job.arrays, job.config_record(r, job.train_config), self.grid
                )

            sent, replies = self._collect(self._active(server_round), server_round, "train", build)
            elapsed = time.perf_counter() - t0
            for job in self.jobs:
                if job.name in sent:
                    self._aggregate(job, server_round, sent[job.name], replies[job.name], elapsed)
            if self.progress is not None:
                self.progress(server_round, max_round, self.jobs, time.perf_counter() - t0)
        self._final_evaluation(max_round)

    def _aggregate(
        self,
        job: Job,
        server_round: int,
        sent: list[Message],
        replies: list[Message],
        elapsed: float,
    ) -> None:
        facilities = [(_facility_of(r), r) for r in replies]
        per_facility = {fid: _metrics_of(r) for fid, r in facilities}
        sized = server_round in (1, job.num_rounds) or server_round % self.bytes_every == 0
        node_facility = {r.metadata.src_node_id: fid for fid, r in facilities}
        sizes: dict[int, int] = {}  # id(content) -> bytes: a cluster's members share one content
        bytes_down = {
            node_facility.get(m.metadata.dst_node_id, f"node-{m.metadata.dst_node_id}"): (
                _size_once(m.content, sizes)
            )
            for m in sent
            if sized and m.has_content()
        }
        bytes_up = {
            fid: content_bytes(r.content) for fid, r in facilities if sized and r.has_content()
        }
        t0 = time.perf_counter()
        try:
            arrays, metrics = job.strategy.aggregate_train(server_round, replies)
        except Exception as err:
            job.fail("aggregate_train", err)
            return
        timing = {**self._timing.get(job.name, {}), "aggregate_s": time.perf_counter() - t0}
        if arrays is not None:
            job.arrays = arrays
        evals = {
            fid: {k[len(EVAL_PREFIX) :]: v for k, v in m.items() if k.startswith(EVAL_PREFIX)}
            for fid, m in per_facility.items()
        }
        evals = {fid: e for fid, e in evals.items() if e}
        job.last_summary = fleet_summary(evals) if evals else job.last_summary
        report = job.strategy.last_report() if isinstance(job.strategy, ReportingStrategy) else {}
        job.recorder.append_round(
            {
                "round": server_round,
                # facilities evaluate the model they *received*: the one after round - 1
                "eval_model_round": server_round - 1,
                "fleet_eval": fleet_summary(evals) if evals else {},
                "facilities": per_facility,
                "aggregated": metrics_to_dict(metrics) if isinstance(metrics, MetricRecord) else {},
                "strategy": report,
                "messages_sent": len(sent),
                "replies": len(replies),
                "bytes_down": bytes_down,
                "bytes_up": bytes_up,
                "round_seconds": elapsed,
                "timing": timing,
                "ended_at": time.time(),
            }
        )
        due = self.checkpoint_every and (
            server_round % self.checkpoint_every == 0 or server_round == job.num_rounds
        )
        if due and isinstance(job.strategy, Checkpointable):
            self._checkpoint(job)

    def _checkpoint(self, job: Job) -> None:
        """Save a checkpointable strategy's state; a failure is logged, not fatal."""
        assert isinstance(job.strategy, Checkpointable)
        try:
            job.strategy.save_state(job.recorder.directory / "checkpoint")
        except OSError as err:
            log(WARNING, "job %s: checkpoint failed (%s); the run goes on", job.name, err)

    def _final_evaluation(self, max_round: int) -> None:
        final_round = max_round + 1
        sent, replies = self._collect(
            [j for j in self.jobs if not j.failed],
            final_round,
            "evaluate",
            lambda job: job.strategy.configure_evaluate(
                job.num_rounds,
                job.arrays,
                job.config_record(job.num_rounds, job.evaluate_config),
                self.grid,
            ),
        )
        for job in self.jobs:
            if job.name not in sent:
                continue
            per_facility = {_facility_of(r): _metrics_of(r) for r in replies[job.name]}
            try:
                aggregated = job.strategy.aggregate_evaluate(job.num_rounds, replies[job.name])
            except Exception as err:
                job.fail("aggregate_evaluate", err)
                continue
            if isinstance(job.strategy, Checkpointable):
                self._checkpoint(job)
            job.recorder.write_final(
                {
                    "rounds": job.num_rounds,
                    "facilities": per_facility,
                    "fleet": fleet_summary(per_facility),
                    "aggregated": metrics_to_dict(aggregated) if aggregated is not None else {},
                    "missing_replies": len(sent[job.name]) - len(replies[job.name]),
                }
            )
            job.recorder.close()
