"""A facility's bundled message: every job's message of a round, the jobs trained in one call.

With ``engine.bundle`` the server sends each facility one message per round carrying every
job's message (:mod:`hierfedcea.bundle`). The facility unpacks it and handles each job as it
would handle that job's own message, except that the local rounds of all jobs whose method
uses the plain tiered round (HierFedCEA, FedAvg, FedProx, FedPer, Local-Only, the robust
aggregators) run in one :func:`~hierfedcea.training.batched.train_batched` call:

1. every such job's :meth:`~hierfedcea.clients.algorithms.TieredClient.begin_train` (state,
   received tiers), then every job's per-round evaluation in one closed-loop simulation
   (:func:`~hierfedcea.clients.facility.evaluate_models`, each job as its own would be);
2. one batched local round, each job with its own trainer settings, data, random source
   (the one its one-job round would use), ledger and proximal reference;
3. every job's :meth:`~hierfedcea.clients.algorithms.TieredClient.finish_train` (local tier,
   ledger, reply).

SCAFFOLD and Per-FedAvg change the local round (control variates, a meta-step of two
gradient steps) and take their one-job path inside the bundle; so does any job whose trainer
cannot be batched. A job whose handling raises gets an error entry in the bundled reply and
the others go on, as with one message per job; if the batched call itself raises, its jobs
are retried one by one so that only the faulty one fails.

A bundled final EVALUATE message is handled alike: every job's
:meth:`~hierfedcea.clients.algorithms.TieredClient.begin_evaluate` (ledger, deployed model),
one closed-loop simulation of all the models
(:func:`~hierfedcea.clients.facility.evaluate_models`, each on its own lanes and seed, so
each job's metrics are those of its own evaluation), every job's ``finish_evaluate``.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from functools import partial
from logging import ERROR
from typing import TypeVar

from flwr.app import Context, Error, Message, RecordDict
from flwr.common.constant import ErrorCode
from flwr.supercore import log

from hierfedcea.bundle import job_message, pack, unpack
from hierfedcea.clients.algorithms import (
    Call,
    FinalEvaluation,
    TieredClient,
    TrainRound,
    local_data,
    round_evaluation_metrics,
)
from hierfedcea.clients.facility import evaluate_model, evaluate_models, train_generator
from hierfedcea.privacy.noise import RandomSource
from hierfedcea.training import LocalTrainer
from hierfedcea.training.batched import BatchedJob, batchable, train_batched

__all__ = ["Resolve", "evaluate_bundle", "round_source", "train_bundle"]

#: ``resolve(message, context) -> (call, algorithm)``: how the ClientApp reads one job's message.
Resolve = Callable[[Message, Context], tuple[Call, TieredClient]]

Outcome = RecordDict | Error
B = TypeVar("B")


def round_source(call: Call, trainer: LocalTrainer) -> RandomSource:
    """The local round's random source: the one :meth:`TieredClient.local_round` uses."""
    return trainer.random_source(train_generator(call.cfg, call.index, call.server_round))


def _error(job: int, err: BaseException) -> Error:
    log(ERROR, "job %d failed at this facility:\n%s", job, traceback.format_exc())
    return Error(code=ErrorCode.CLIENT_APP_RAISED_EXCEPTION, reason=f"{type(err).__name__}: {err}")


def _guarded(job: int, handle: Callable[[], RecordDict]) -> Outcome:
    try:
        return handle()
    except Exception as err:  # one job's fault is that job's
        return _error(job, err)


def _resolve_all(
    msg: Message, context: Context, resolve: Resolve
) -> tuple[list[int], dict[int, Outcome], dict[int, tuple[Call, TieredClient]]]:
    """The bundle's job order, the jobs already failed, and each other job's call."""
    parts = unpack(msg.content)
    failed: dict[int, Outcome] = {}
    calls: dict[int, tuple[Call, TieredClient]] = {}
    for job, content in parts.items():
        if isinstance(content, Error):
            failed[job] = content
            continue
        try:
            calls[job] = resolve(job_message(msg, content), context)
        except Exception as err:
            failed[job] = _error(job, err)
    return list(parts), failed, calls


def _batched(call: Call, algorithm: TieredClient) -> bool:
    """Whether the job's round can join the batched call (if unsure: its own path)."""
    try:
        return type(algorithm) is TieredClient and batchable(algorithm.trainer(call))
    except Exception:  # its own path raises the same error, for this job only
        return False


def _begin_all(
    jobs: dict[int, tuple[Call, TieredClient]], begin: Callable[[TieredClient, Call], B]
) -> tuple[dict[int, Outcome], dict[int, tuple[TieredClient, B, float]]]:
    """``begin(algorithm, call)`` of every job.

    Returns the failed jobs' errors, and the others' algorithm, begun state and the seconds
    their beginning took.
    """
    out: dict[int, Outcome] = {}
    begun: dict[int, tuple[TieredClient, B, float]] = {}
    for job, (call, algorithm) in jobs.items():
        t0 = time.perf_counter()
        try:
            state = begin(algorithm, call)
        except Exception as err:
            out[job] = _error(job, err)
            continue
        begun[job] = (algorithm, state, time.perf_counter() - t0)
    return out, begun


def _train_together(jobs: dict[int, tuple[Call, TieredClient]]) -> dict[int, Outcome]:
    """Begin every job, run their local rounds in one batched call, finish every job."""
    out, begun = _begin_all(jobs, lambda algorithm, call: algorithm.begin_train(call, False))
    t0 = time.perf_counter()
    try:  # every job's per-round evaluation in one simulation (each as its own would be)
        _evaluate_rounds(begun)
    except Exception:  # find the faulty job: each on its own path
        for job, (algorithm, round_, _) in begun.items():
            out[job] = _guarded(job, partial(algorithm.train, round_.call))
        return out
    eval_share = (time.perf_counter() - t0) / max(len(begun), 1)  # in each job's own time
    begun = {job: (a, r, begin_s + eval_share) for job, (a, r, begin_s) in begun.items()}
    specs = []
    for algorithm, round_, _ in begun.values():
        call = round_.call
        trainer = algorithm.trainer(call)
        data = local_data(call)
        specs.append(
            BatchedJob(
                trainer,
                round_.start,
                data.X_train,
                data.Y_train,
                round_source(call, trainer),
                steps=call.cfg.training.local_steps,
                prox_ref=round_.received or None,
                ledger=round_.fs.ledger,
                server_round=call.server_round,
            )
        )
    t0 = time.perf_counter()
    try:
        outcomes = train_batched(specs)
    except Exception:  # find the faulty job: each on its own path
        for job, (algorithm, round_, _) in begun.items():
            out[job] = _guarded(job, partial(algorithm.train, round_.call))
        return out
    share = (time.perf_counter() - t0) / max(len(specs), 1)
    for (job, (algorithm, round_, begin_s)), outcome in zip(begun.items(), outcomes, strict=True):
        # client-seconds: this job's own handling plus its share of the batched round (not
        # the others'); a monitoring metric like any other (the facility's store by default)
        out[job] = _guarded(
            job,
            partial(
                algorithm.finish_train,
                round_,
                outcome.result,
                outcome.params,
                elapsed=begin_s + share,
            ),
        )
    return out


def _evaluate_rounds(begun: dict[int, tuple[TieredClient, TrainRound, float]]) -> None:
    """Add the per-round evaluation to each begun round's metrics (one call per horizon)."""
    groups: dict[tuple[float, int], list[tuple[TieredClient, TrainRound]]] = {}
    for algorithm, round_, _ in begun.values():
        ev = round_.call.cfg.eval
        if ev.round_hours > 0:
            horizon = (ev.round_hours / 24.0, ev.round_start_day)
            groups.setdefault(horizon, []).append((algorithm, round_))
    for (days, start_day), rounds in groups.items():
        runs = [(r.call.cfg, r.call.index, a.deployed(r.call, r.fs, r.received)) for a, r in rounds]
        results = evaluate_models(runs, days=days, start_day=start_day, final=False)
        for (_, r), evals in zip(rounds, results, strict=True):
            r.metrics.update(round_evaluation_metrics(evals))


def train_bundle(msg: Message, context: Context, resolve: Resolve) -> RecordDict:
    """Handle a bundled TRAIN message; return the bundled reply content."""
    order, out, calls = _resolve_all(msg, context, resolve)
    together = {job: c for job, c in calls.items() if _batched(*c)}
    for job, (call, algorithm) in calls.items():
        if job not in together:
            out[job] = _guarded(job, partial(algorithm.train, call))
    out.update(_train_together(together))
    return pack({job: out[job] for job in order})


def evaluate_bundle(msg: Message, context: Context, resolve: Resolve) -> RecordDict:
    """Handle a bundled EVALUATE message: every job's final evaluation, simulated together.

    Jobs with the same horizon (``eval.final-days``, ``eval.final-start-day``) share one
    closed-loop simulation (:func:`~hierfedcea.clients.facility.evaluate_models`: each
    job's model on its own lanes, results equal to its one-job evaluation).
    """
    order, out, calls = _resolve_all(msg, context, resolve)
    groups: dict[tuple[float, int], dict[int, tuple[Call, TieredClient]]] = {}
    for job, (call, algorithm) in calls.items():
        if type(algorithm).evaluate is not TieredClient.evaluate:  # its own evaluation
            out[job] = _guarded(job, partial(algorithm.evaluate, call))
            continue
        horizon = (float(call.cfg.eval.final_days), int(call.cfg.eval.final_start_day))
        groups.setdefault(horizon, {})[job] = (call, algorithm)
    for (days, start_day), jobs in groups.items():
        out.update(_evaluate_together(jobs, days, start_day))
    return pack({job: out[job] for job in order})


def _evaluate_together(
    jobs: dict[int, tuple[Call, TieredClient]], days: float, start_day: int
) -> dict[int, Outcome]:
    """Begin every job's final evaluation, simulate all models in one call, finish each."""
    out, begun = _begin_all(jobs, lambda algorithm, call: algorithm.begin_evaluate(call))
    t0 = time.perf_counter()
    try:
        results = evaluate_models(
            [(f.call.cfg, f.call.index, f.model) for _, f, _ in begun.values()],
            days=days,
            start_day=start_day,
            final=True,
        )
    except Exception as err:  # find the faulty job: each simulated on its own
        for job, (algorithm, final, _) in begun.items():
            out[job] = _guarded(job, partial(_evaluate_alone, algorithm, final, days, start_day))
        log(ERROR, "shared final evaluation failed (%s); jobs evaluated one by one", err)
        return out
    share = (time.perf_counter() - t0) / max(len(begun), 1)
    for (job, (algorithm, final, begin_s)), metrics in zip(begun.items(), results, strict=True):
        out[job] = _guarded(
            job, partial(algorithm.finish_evaluate, final, metrics, elapsed=begin_s + share)
        )
    return out


def _evaluate_alone(
    algorithm: TieredClient, final: FinalEvaluation, days: float, start_day: int
) -> RecordDict:
    call = final.call
    metrics = evaluate_model(
        call.cfg, call.index, final.model, days=days, start_day=start_day, final=True
    )
    return algorithm.finish_evaluate(final, metrics)
