"""Drive several federated jobs in lockstep through one Flower Grid.

Ray costs seconds to start for every ``flwr run``, and a round of 30 tiny messages leaves the
simulation engine mostly idle (it polls every 0.1 s).  :class:`MultiplexRunner` therefore runs
many *jobs* (a strategy on a fleet with a seed) in one run: each round it asks every job's
strategy for its messages (standard ``Strategy.configure_train``), pushes all of them at once,
pulls the replies, and hands each job its own replies (``aggregate_train``).  A job is any
``flwr.serverapp.strategy.Strategy``: our own strategies and Flower's stock ones alike.

Faults stay local: a round whose aggregation raises keeps the job's previous state (logged,
in the round's record) and the job goes on (it is marked failed only after
``max_failed_rounds`` such rounds in a row); a job whose ``configure_*`` raises is marked
failed and the others go on.  Messages go through an :class:`~hierfedcea.exchange.Exchanger`
(window per node, inactivity timeouts that do not count a node's cold start, late replies
drained before the next round) and strategies see the round's nodes through a
:class:`~hierfedcea.exchange.RoundGrid`, after a bounded wait for lost nodes
(:class:`~hierfedcea.exchange.Fleet`).  Each round's record says, per facility, which replies
were errors (and why), which timed out, which came late, and who was missing.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from logging import ERROR, WARNING
from typing import Any, Protocol, runtime_checkable

from flwr.app import ArrayRecord, ConfigRecord, Message, MetricRecord, RecordDict
from flwr.serverapp import Grid
from flwr.serverapp.strategy import Strategy
from flwr.supercore import log

from hierfedcea.bundle import bundle_messages, is_bundle, split_reply, unpack
from hierfedcea.checkpoint import Checkpointable, save_checkpoint
from hierfedcea.errors import ConfigError
from hierfedcea.exchange import Exchanger, ExchangeResult, Fleet, LateReply, RoundGrid
from hierfedcea.results import JobRecorder, fleet_summary
from hierfedcea.strategies.records import config_str, content_bytes, metrics_to_dict

__all__ = ["Checkpointable", "Job", "MultiplexRunner", "ReportingStrategy", "merge_observed"]


#: Metrics a facility's reply carries about the model it *received* (evaluated before training).
EVAL_PREFIX = "eval."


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
    observations : callable, optional
        ``f(round, kind) -> {facility id: metrics}``: what the facilities observed and kept
        out of their replies (``kind`` ``"train"`` or ``"evaluate"``), merged into the
        recorded per-facility metrics (:func:`merge_observed`); a simulation harness reads
        them from the facilities' stores. None: the replies' metrics only.
    run_key : str
        Identifies the run across a resume (sent as ``run-key``: a facility's store of
        another run is not taken for this one's); "" sends none.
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
    observations: Callable[[int, str], Mapping[str, Mapping[str, float]]] | None = None
    run_key: str = ""
    arrays: ArrayRecord = field(init=False)
    failed: str | None = field(default=None, init=False)
    start_round: int = field(default=1, init=False)
    last_summary: dict[str, float] = field(default_factory=dict, init=False)
    checkpoint_round: int = field(default=0, init=False)
    failed_rounds: int = field(default=0, init=False)
    finished: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        self.arrays = self.initial_arrays

    def config_record(self, server_round: int, extra: dict[str, Any]) -> ConfigRecord:
        """ConfigRecord for this job's messages of ``server_round``.

        Once the job has a checkpoint, ``checkpoint-round`` says which round it is of: a
        facility keeps its own state of that round (and later ones) in its store, the state
        a resumed run restarts from.
        """
        record: dict[str, Any] = {
            "job-index": self.index,
            "job-name": self.name,
            "server-round": server_round,
        }
        if self.checkpoint_round:
            record["checkpoint-round"] = self.checkpoint_round
        if self.run_key:
            record["run-key"] = self.run_key
        return ConfigRecord({**record, **extra})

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


def merge_observed(
    per_facility: Mapping[str, Mapping[str, float]],
    observed: Mapping[str, Mapping[str, float]],
) -> dict[str, dict[str, float]]:
    """Per-facility metrics of the replies completed by what the facilities observed.

    Only facilities that replied are kept (a facility whose reply was lost is not recorded,
    as before); a metric in both keeps the reply's value.
    """
    return {fid: {**observed.get(fid, {}), **m} for fid, m in per_facility.items()}


def _observed(job: Job, server_round: int, kind: str) -> Mapping[str, Mapping[str, float]]:
    if job.observations is None:
        return {}
    try:
        return job.observations(server_round, kind)
    except OSError as err:  # monitoring must not end a run
        log(WARNING, "job %s: facility observations unreadable (%s)", job.name, err)
        return {}


def _config_for(message: Message, job_index: int) -> tuple[bool, ConfigRecord | None]:
    """Whether ``message`` may carry job ``job_index``'s message, and its ``config`` record.

    A bundle (:mod:`hierfedcea.bundle`) carries one per job (``(False, None)`` when the job
    is not in it); a plain message has its own ``config`` (None without one).
    """
    if not message.has_content():
        return True, None
    content = message.content
    if is_bundle(content):
        try:
            parts = unpack(content)
        except ConfigError:
            return True, None
        part = parts.get(job_index)
        if part is None:
            return False, None
        return True, part.config_records.get("config") if isinstance(part, RecordDict) else None
    return True, content.config_records.get("config")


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
    first_reply_timeout : float, optional
        ``round_timeout`` while some node has never replied (its cold start); default
        ``round_timeout``.
    drain_timeout : float, optional
        Longest wait, before a round, for late replies of earlier ones; default
        ``round_timeout``.
    node_wait : float
        Seconds a round waits for nodes no longer connected before going on without them.
    expected_nodes : int, optional
        Nodes of the federation (default: those connected when the run starts).
    max_failed_rounds : int
        Consecutive rounds whose aggregation failed after which the job is marked failed.
    checkpoint_every : int
        Checkpoint every job (its arrays, and the state of a checkpointable strategy) every
        this many rounds and after its last (0: only after its last).
    bytes_every : int
        Size every message every this many rounds, and in round 1 and the last.
    window : int
        Messages outstanding per node at a time (see :meth:`exchange`); 1 under Flower's
        simulation engine, which may run two messages of one node at once on different
        workers and keeps only the context that comes back last.
    progress : callable, optional
        ``f(round, max_round, jobs, seconds)`` called after each round (progress display).
    bundle : bool
        With several jobs, send each node one message per round carrying all the jobs'
        messages (:mod:`hierfedcea.bundle`; the ClientApp must understand bundles, as this
        project's does) instead of one message per job.
    on_replies : callable, optional
        ``f(stage, round, received, expected)`` called while an exchange collects replies
        (``stage`` is ``"prepare"``, ``"train"`` or ``"evaluate"``): progress inside a long
        exchange.
    exchanger : Exchanger, optional
        One made already (e.g. used for identity queries before the run); it then sets the
        timeouts, poll interval and window instead of the arguments above.
    """

    def __init__(
        self,
        grid: Grid,
        jobs: Sequence[Job],
        *,
        round_timeout: float = 600.0,
        pull_interval: float = 0.01,
        first_reply_timeout: float | None = None,
        drain_timeout: float | None = None,
        node_wait: float = 0.0,
        expected_nodes: int | None = None,
        max_failed_rounds: int = 3,
        checkpoint_every: int = 10,
        bytes_every: int = 1,
        window: int = 1,
        progress: Callable[[int, int, Sequence[Job], float], None] | None = None,
        bundle: bool = False,
        on_replies: Callable[[str, int, int, int], None] | None = None,
        exchanger: Exchanger | None = None,
    ) -> None:
        names = [j.name for j in jobs]
        if len(set(names)) != len(names):
            raise ValueError(f"job names must be unique. Found {names}")
        if max_failed_rounds < 1:
            raise ValueError(f"max_failed_rounds must be >= 1. Found {max_failed_rounds!r}")
        self.grid = grid
        self.jobs = list(jobs)
        self.round_timeout = round_timeout
        self.pull_interval = pull_interval
        self.checkpoint_every = checkpoint_every
        self.bytes_every = bytes_every
        self.max_failed_rounds = max_failed_rounds
        self.exchanger = exchanger or Exchanger(
            grid,
            round_timeout=round_timeout,
            first_reply_timeout=round_timeout
            if first_reply_timeout is None
            else first_reply_timeout,
            drain_timeout=round_timeout if drain_timeout is None else drain_timeout,
            pull_interval=pull_interval,
            window=window,
        )
        self.window = self.exchanger.window
        expected = len(list(grid.get_node_ids())) if expected_nodes is None else expected_nodes
        self.fleet = Fleet(grid, expected, node_wait)
        self.progress = progress
        self.bundle = bundle
        self.on_replies = on_replies
        self._stage: tuple[str, int] = ("train", 0)
        self._timing: dict[str, dict[str, float]] = {}
        self._result = ExchangeResult()
        self._late: list[LateReply] = []
        self._missing: list[int] = []

    # ------------------------------------------------------------------ exchange
    def exchange(
        self, messages: Sequence[Message], stage: tuple[str, int] | None = None
    ) -> dict[str, Message]:
        """Push ``messages`` and pull replies until all arrive or none comes for the timeout.

        ``stage`` (``(name, round)``, e.g. ``("prepare", 0)``) is what :attr:`on_replies`
        is told the exchange is; by default the stage of the round being run.

        Messages are pushed in a window of at most :attr:`window` outstanding per node: the
        next one for a node goes out when its previous reply arrives. Flower's simulation
        engine hands each node one message per 0.1 s tick anyway, and its in-memory link
        scans every stored message for every node on every tick, so pushing all jobs'
        messages at once (1050 for 35 jobs of 30 facilities) only burns a core in that scan;
        and two messages of one node in flight can be run at once on two workers, each with a
        copy of the node's context, so one job's state update is lost: keep the window at 1.
        See :class:`~hierfedcea.exchange.Exchanger` for the timeouts.

        Returns
        -------
        dict
            ``{sent message id: reply}`` for the replies that arrived.
        """
        if stage is not None:
            self._stage = stage

        def report(received: int, expected: int) -> None:
            if self.on_replies is not None:
                self.on_replies(*self._stage, received, expected)

        self._result = self.exchanger.exchange(messages, progress=report)
        return self._result.replies

    def _active(self, server_round: int) -> list[Job]:
        return [
            j
            for j in self.jobs
            if not j.failed and not j.finished and j.start_round <= server_round <= j.num_rounds
        ]

    def _collect(
        self,
        jobs: Sequence[Job],
        server_round: int,
        stage: str,
        build: Callable[[Job, Grid], Iterable[Message]],
    ) -> tuple[dict[str, list[Message]], dict[str, list[Message]]]:
        """Drain late replies, build each job's messages, exchange them, split replies by job.

        Strategies build their messages against a :class:`~hierfedcea.exchange.RoundGrid` of
        the nodes connected now (after a bounded wait for lost ones).
        """
        self._late = self.exchanger.drain()
        nodes = self.fleet.connected()
        self._missing = self.fleet.missing(nodes)
        view = RoundGrid(self.grid, self.exchanger, nodes)
        sent: dict[str, list[Message]] = {}
        self._timing = {}
        for job in jobs:
            t0 = time.perf_counter()
            try:
                msgs = list(build(job, view))
            except Exception as err:  # one job's bug must not end the others
                job.fail(f"configure_{stage}", err)
                continue
            allowed = job.active_nodes(server_round) if job.active_nodes else None
            if allowed is not None:
                msgs = [m for m in msgs if m.metadata.dst_node_id in allowed]
            sent[job.name] = msgs
            self._timing[job.name] = {"configure_s": time.perf_counter() - t0}
        t0 = time.perf_counter()
        self._stage = (stage, server_round)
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

    def _faults(
        self, job: Job, sent: Sequence[Message], replies: Sequence[Message]
    ) -> dict[str, Any]:
        """The round's faults of ``job``, by facility (see the module docstring).

        Timeouts and refusals are matched by node (the messages that went out for this job
        may be others than the job's own, e.g. one message per node for several jobs).
        """
        fac = self.exchanger.facility
        nodes = {m.metadata.dst_node_id for m in sent}
        dst = {m.metadata.message_id: m.metadata.dst_node_id for m in sent}
        errors = {
            # the link's own error replies come from the link, not from the node
            fac(dst.get(r.metadata.reply_to_message_id, r.metadata.src_node_id)): (
                f"{r.error.code}: {r.error.reason}"
            )
            for r in replies
            if r.has_error()
        }
        for m in self._result.refused:
            if m.metadata.dst_node_id in nodes:
                errors[fac(m.metadata.dst_node_id)] = "refused by the link"
        timed_out = {m.metadata.dst_node_id for m in self._result.timed_out} & nodes
        late: dict[str, int] = {}
        lost: dict[str, int] = {}
        for item in self._late:
            carries, config = _config_for(item.message, job.index)
            if not carries:
                continue  # a bundle without this job
            name = config_str(config, "job-name")
            if name is not None and name != job.name:
                continue  # another job's message (a message without a job-name: every job's)
            rnd = config.get("server-round", 0) if config is not None else 0
            where = late if item.reply is not None else lost
            where[fac(item.message.metadata.dst_node_id)] = int(rnd)  # type: ignore[arg-type]
        return {
            "errors": errors,
            "timeouts": sorted(fac(n) for n in timed_out),
            "late": late,
            "lost": lost,
            "missing": sorted(fac(n) for n in self._missing),
        }

    # ------------------------------------------------------------------ rounds
    def run(self) -> None:
        """Run every job to its last round, then its final evaluation."""
        max_round = max((j.num_rounds for j in self.jobs), default=0)
        first = min((j.start_round for j in self.jobs if not j.finished), default=max_round + 1)
        for server_round in range(first, max_round + 1):
            if not any(j.failed is None and not j.finished for j in self.jobs):
                break  # every job failed or was already done: nothing left to run
            t0 = time.perf_counter()

            def build(job: Job, grid: Grid, r: int = server_round) -> Iterable[Message]:
                return job.strategy.configure_train(
                    r, job.arrays, job.config_record(r, job.train_config), grid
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
        per_facility = merge_observed(
            {_facility_of(r): _metrics_of(r) for r in replies if not r.has_error()},
            _observed(job, server_round, "train"),
        )
        sized = server_round in (1, job.num_rounds) or server_round % self.bytes_every == 0
        node_facility = {r.metadata.src_node_id: _facility_of(r) for r in replies}
        sizes: dict[int, int] = {}  # id(content) -> bytes: a cluster's members share one content
        bytes_down = {
            node_facility.get(m.metadata.dst_node_id, f"node-{m.metadata.dst_node_id}"): (
                _size_once(m.content, sizes)
            )
            for m in sent
            if sized and m.has_content()
        }
        bytes_up = {
            _facility_of(r): content_bytes(r.content) for r in replies if sized and r.has_content()
        }
        faults = self._faults(job, sent, replies)
        t0 = time.perf_counter()
        error: str | None = None
        arrays: ArrayRecord | None = None
        metrics: MetricRecord | None = None
        try:
            arrays, metrics = job.strategy.aggregate_train(server_round, replies)
        except Exception as err:  # keep the previous state; the job goes on
            error = f"{type(err).__name__}: {err}"
            log(
                ERROR,
                "job %s round %d: aggregation failed, state kept:\n%s",
                job.name,
                server_round,
                traceback.format_exc(),
            )
        timing = {**self._timing.get(job.name, {}), "aggregate_s": time.perf_counter() - t0}
        if arrays is not None:
            job.arrays = arrays
        evals = {
            fid: {k[len(EVAL_PREFIX) :]: v for k, v in m.items() if k.startswith(EVAL_PREFIX)}
            for fid, m in per_facility.items()
        }
        evals = {fid: e for fid, e in evals.items() if e}
        job.last_summary = fleet_summary(evals) if evals else job.last_summary
        report = (
            job.strategy.last_report()
            if error is None and isinstance(job.strategy, ReportingStrategy)
            else {}
        )
        error = error or (report.get("error") or None)
        job.failed_rounds = job.failed_rounds + 1 if error else 0
        job.recorder.append_round(
            {
                "round": server_round,
                # facilities evaluate the model they *received*: the one after round - 1
                "eval_model_round": server_round - 1,
                "fleet_eval": fleet_summary(evals) if evals else {},
                "facilities": per_facility,
                "aggregated": metrics_to_dict(metrics) if isinstance(metrics, MetricRecord) else {},
                "strategy": report,
                "aggregation_error": error,
                "faults": faults,
                "messages_sent": len(sent),
                "replies": len(replies),
                "bytes_down": bytes_down,
                "bytes_up": bytes_up,
                "round_seconds": elapsed,
                "timing": timing,
                "ended_at": time.time(),
            }
        )
        if job.failed_rounds >= self.max_failed_rounds:
            job.fail(
                "aggregate_train",
                RuntimeError(f"{job.failed_rounds} rounds in a row failed; last: {error}"),
            )
            return
        due = self.checkpoint_every and server_round % self.checkpoint_every == 0
        if due or server_round == job.num_rounds:
            self._checkpoint(job, server_round)

    def _checkpoint(self, job: Job, server_round: int) -> None:
        """Checkpoint ``job`` after ``server_round``; a failure is logged, not fatal."""
        try:
            save_checkpoint(
                job.recorder.directory / "checkpoint", server_round, job.arrays, job.strategy
            )
        except OSError as err:
            log(WARNING, "job %s: checkpoint failed (%s); the run goes on", job.name, err)
            return
        job.checkpoint_round = server_round

    def _final_evaluation(self, max_round: int) -> None:
        final_round = max_round + 1
        sent, replies = self._collect(
            [j for j in self.jobs if not j.failed and not j.finished],
            final_round,
            "evaluate",
            lambda job, grid: job.strategy.configure_evaluate(
                job.num_rounds,
                job.arrays,
                job.config_record(job.num_rounds, job.evaluate_config),
                grid,
            ),
        )
        for job in self.jobs:
            if job.name not in sent:
                continue
            good = [r for r in replies[job.name] if not r.has_error()]
            per_facility = merge_observed(
                {_facility_of(r): _metrics_of(r) for r in good},
                _observed(job, job.num_rounds, "evaluate"),
            )
            faults = self._faults(job, sent[job.name], replies[job.name])
            try:
                aggregated = job.strategy.aggregate_evaluate(job.num_rounds, replies[job.name])
            except Exception as err:
                job.fail("aggregate_evaluate", err)
                continue
            job.recorder.write_final(
                {
                    "rounds": job.num_rounds,
                    "facilities": per_facility,
                    "fleet": fleet_summary(per_facility),
                    "aggregated": metrics_to_dict(aggregated) if aggregated is not None else {},
                    "missing_replies": len(sent[job.name]) - len(good),
                    "faults": faults,
                }
            )
            job.finished = True
            job.recorder.close()
