"""The non-federated baselines: Centralized and Current-TL, on pooled raw data (no DP).

Both pool raw operational data on one server, which is exactly what the paper's facility
operators refuse; they are the references a federated method is measured against, not
candidates.  Neither adds differential-privacy noise: there is nothing to protect once the
raw data have left the facility (``privacy.*`` is ignored and recorded as such), except in
their *clip-only control* (:func:`is_clip_only`: DP-SGD's per-example clipping with zero
noise), where they clip every example's gradient the same way (one tier, ``C_global``) so
that the clip-only rows of every method are comparable.

Centralized (paper section VII-B, baseline 2)
    One :class:`~hierfedcea.model.PIDMLP` trained on the union of every facility's training
    split, then deployed unchanged at every facility.  Budget: ``K * T * E`` SGD steps of
    expected batch ``B`` — as many minibatches as the whole federated fleet draws over ``T``
    rounds, but all applied in sequence to one model, with no DP noise, no client drift and
    no aggregation loss.  It is an upper bound on what *sharing data* buys for one shared
    model with this optimiser; it is not a bound on per-facility personalisation (it has
    none), so a personalised federated method may beat it at some facilities.
Current-TL (the deployed centralised transfer learning of ref. [iogru])
    For each facility k: pre-train on the pooled training data of the *other* K - 1
    facilities (``(K - 1) * T * E`` steps, the same per-facility share of the budget as
    Centralized), then fine-tune every parameter on facility k's own training split for
    ``T * E`` steps (what Local-Only trains in total).  Facility k's data never enters its
    pre-training (a test checks it).

Training uses :class:`hierfedcea.training.LocalTrainer` with the run's ``lr`` and ``B``,
Poisson batches and the MSE loss — the optimiser, loss and sampling of every federated
method — from the run's round-0 model (:func:`hierfedcea.strategies.registry.initial_model`).
Evaluation is the federated methods' final evaluation, :func:`evaluate_model` with
``final=True`` over ``eval.final-days`` from ``eval.final-start-day`` (eight facilities per
task in one :func:`evaluate_models` call, the same metrics); outputs are the same
``config.json`` / ``final.json`` as a federated job, so the report reads every method alike.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import time
from collections.abc import Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from hierfedcea.clients.facility import derived_seed, evaluate_models, facility_data, facility_of
from hierfedcea.config import NON_FEDERATED_METHODS, RunConfig, to_run_config
from hierfedcea.errors import ConfigError
from hierfedcea.methods import tier_map_named
from hierfedcea.model import PIDMLP, state_arrays
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.privacy.noise import TorchRandom
from hierfedcea.results import JobRecorder, atomic_write_json, fleet_summary
from hierfedcea.strategies.registry import initial_model
from hierfedcea.training import LocalTrainer
from hierfedcea.training.batched import BatchedJob, train_batched

__all__ = [
    "PooledBudget",
    "is_clip_only",
    "pooled_budget",
    "pooled_training_set",
    "run_pooled",
    "train_centralized",
    "train_current_tl",
    "train_current_tl_all",
]

Arrays = dict[str, NDArray[np.float32]]

#: Seed purposes of the pooled baselines (distinct from the facilities' 1-4).
_CENTRAL, _PRETRAIN, _FINETUNE = 101, 102, 103


@dataclass(frozen=True)
class PooledBudget:
    """SGD steps of a pooled baseline.

    Attributes
    ----------
    pretrain_steps : int
        Steps on pooled data (Centralized: all facilities; Current-TL: all but the target).
    finetune_steps : int
        Steps on the target facility's own data (0 for Centralized).
    """

    pretrain_steps: int
    finetune_steps: int


def pooled_budget(cfg: RunConfig) -> PooledBudget:
    """The step budget of ``cfg``'s pooled method (see the module docstring).

    Raises
    ------
    ConfigError
        If the method is not a pooled one.
    """
    k, t, e = cfg.fleet.num_facilities, cfg.num_server_rounds, cfg.training.local_steps
    if cfg.strategy.name == "centralized":
        return PooledBudget(k * t * e, 0)
    if cfg.strategy.name == "current-tl":
        return PooledBudget(max(k - 1, 1) * t * e, t * e)
    raise ConfigError(f"not a pooled method: {cfg.strategy.name!r}; known {NON_FEDERATED_METHODS}")


def pooled_training_set(
    cfg: RunConfig, indices: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """The concatenated training splits (scaled X, Y) of facilities ``indices``."""
    if not indices:
        raise ConfigError("a pooled training set needs at least one facility")
    parts = [facility_data(cfg, i) for i in indices]
    return torch.cat([p.X_train for p in parts]), torch.cat([p.Y_train for p in parts])


def is_clip_only(privacy: PrivacyConfig) -> bool:
    """Whether ``privacy`` is a clip-only control (:attr:`PrivacyConfig.clip_only`)."""
    return privacy.clip_only


def _trainer(cfg: RunConfig, model: PIDMLP, num_examples: int) -> LocalTrainer:
    """SGD (no noise, no proximal term) with the run's batch size and learning rate.

    Plain SGD, or in a clip-only control every example's gradient clipped to ``C_global``
    (one tier: the pooled model has one).  No guarantee is claimed there (no noise: epsilon
    is infinite), so ``delta`` is only lowered below ``1 / n`` of the pooled data to pass the
    trainer's check.
    """
    privacy = None
    if is_clip_only(cfg.privacy):
        delta = min(cfg.privacy.delta, 0.5 / max(num_examples, 1))
        privacy = dataclasses.replace(cfg.privacy, delta=delta, target_epsilon_joint=None)
    return LocalTrainer(
        model,
        tier_map_named("flat"),
        privacy=privacy,
        batch_size=cfg.training.batch_size,
        lr=cfg.training.lr,
        prox_mu=0.0,
    )


def _generator(cfg: RunConfig, index: int, purpose: int) -> torch.Generator:
    return torch.Generator().manual_seed(derived_seed(cfg.seed, index, purpose))


def train_centralized(cfg: RunConfig) -> tuple[Arrays, float]:
    """Train the one Centralized model; return its parameters and final mean batch loss."""
    model = initial_model(cfg)
    X, Y = pooled_training_set(cfg, range(cfg.fleet.num_facilities))
    result = _trainer(cfg, model, int(X.shape[0])).train(
        X,
        Y,
        steps=pooled_budget(cfg).pretrain_steps,
        generator=_generator(cfg, 0, _CENTRAL),
        account_spend=False,
    )
    return state_arrays(model), result.mean_loss


def train_current_tl(cfg: RunConfig, index: int) -> tuple[Arrays, dict[str, float]]:
    """Current-TL's model for facility ``index``: pre-train on the others, fine-tune on it.

    Returns
    -------
    arrays : dict
        The fine-tuned parameters.
    info : dict
        ``pretrain-loss`` and ``finetune-loss`` (mean batch losses, scaled units).
    """
    facility_of(cfg, index)  # validates the index
    budget = pooled_budget(cfg)
    others = [i for i in range(cfg.fleet.num_facilities) if i != index] or [index]
    model = initial_model(cfg)
    X, Y = pooled_training_set(cfg, others)
    own = facility_data(cfg, index)
    trainer = _trainer(cfg, model, max(int(X.shape[0]), own.num_train))
    pre = trainer.train(
        X,
        Y,
        steps=budget.pretrain_steps,
        generator=_generator(cfg, index, _PRETRAIN),
        account_spend=False,
    )
    fine = trainer.train(
        own.X_train,
        own.Y_train,
        steps=budget.finetune_steps,
        generator=_generator(cfg, index, _FINETUNE),
        account_spend=False,
    )
    return state_arrays(model), {"pretrain-loss": pre.mean_loss, "finetune-loss": fine.mean_loss}


def train_current_tl_all(cfg: RunConfig) -> list[tuple[Arrays, dict[str, float]]]:
    """Current-TL's model of every facility, the K models trained as one batch.

    The same as :func:`train_current_tl` for each facility (same budget, data, random draws
    and SGD; a test checks it), with the K pre-trainings in one
    :func:`~hierfedcea.training.batched.train_batched` call (facility k's rows of the pooled
    set left out by row index, not copied) and the K fine-tunings in another.

    Returns
    -------
    list of (arrays, info)
        In facility order, as :func:`train_current_tl` returns them.
    """
    k = cfg.fleet.num_facilities
    budget = pooled_budget(cfg)
    parts = [facility_data(cfg, i) for i in range(k)]
    X, Y = pooled_training_set(cfg, range(k))
    bounds = np.cumsum([0] + [p.num_train for p in parts])
    everything = torch.arange(int(bounds[-1]))

    def others(i: int) -> torch.Tensor:
        if k == 1:
            return everything
        return torch.cat([everything[: bounds[i]], everything[bounds[i + 1] :]])

    start = state_arrays(initial_model(cfg))
    # settings only (train_batched keeps the models); delta sized for the largest set
    trainer = _trainer(cfg, initial_model(cfg), int(bounds[-1]))

    def source(i: int, purpose: int) -> TorchRandom:
        return TorchRandom(_generator(cfg, i, purpose))

    pre = train_batched(
        [
            BatchedJob(
                trainer, start, X, Y, source(i, _PRETRAIN), budget.pretrain_steps, rows=others(i)
            )
            for i in range(k)
        ]
    )
    fine = train_batched(
        [
            BatchedJob(
                trainer,
                pre[i].params,
                parts[i].X_train,
                parts[i].Y_train,
                source(i, _FINETUNE),
                budget.finetune_steps,
            )
            for i in range(k)
        ]
    )
    return [
        (f.params, {"pretrain-loss": p.result.mean_loss, "finetune-loss": f.result.mean_loss})
        for p, f in zip(pre, fine, strict=True)
    ]


# ---------------------------------------------------------------------------- tasks
def _one_thread() -> None:
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)  # a 36-parameter model: threads only add overhead


#: Facilities per evaluation task, simulated in one call: 8 x 10 zones = 80 lanes, five full
#: 16-lane tiles of the simulator (a facility alone fills 10 of its tile's 16 lanes).
_EVAL_BATCH = 8


def _evaluate(
    cfg: RunConfig, models: list[tuple[int, Arrays, dict[str, float]]]
) -> list[dict[str, float]]:
    """Final evaluation of (facility index, model, extra metrics) of one job, in one call."""
    _one_thread()
    t0 = time.perf_counter()
    results = evaluate_models(
        [(cfg, index, arrays) for index, arrays, _ in models],
        days=cfg.eval.final_days,
        start_day=cfg.eval.final_start_day,
        final=True,
    )
    share = (time.perf_counter() - t0) / max(len(models), 1)
    for metrics, (index, _, info) in zip(results, models, strict=True):
        metrics["num-examples"] = float(facility_data(cfg, index).num_train)
        metrics["client-seconds"] = share
        metrics.update(info)
    return results


def _centralized_task(cfg: RunConfig) -> tuple[Arrays, float]:
    _one_thread()
    return train_centralized(cfg)


def _current_tl_task(cfg: RunConfig) -> list[tuple[Arrays, dict[str, float]]]:
    _one_thread()
    return train_current_tl_all(cfg)


class _Inline:
    """A stand-in executor that runs each task at submission (``workers=1``)."""

    def submit(self, fn: Any, *args: Any) -> Future[Any]:
        future: Future[Any] = Future()
        future.set_result(fn(*args))
        return future

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        """Nothing to stop."""


# ---------------------------------------------------------------------------- runner
def _job_dirs(cfg: RunConfig, output_dir: Path) -> list[tuple[str, RunConfig, Path]]:
    entries = cfg.job_entries()
    out = []
    for name, job in entries:
        if job.strategy.name not in NON_FEDERATED_METHODS:
            raise ConfigError(
                f"run_pooled runs {NON_FEDERATED_METHODS}. Found job {name!r} with "
                f"strategy {job.strategy.name!r}"
            )
        label = name or f"{job.strategy.name}-{job.fleet.heterogeneity}-seed{job.seed}"
        out.append((label, job, output_dir / label if len(entries) > 1 else output_dir))
    labels = [label for label, _, _ in out]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"pooled job names must be unique. Found {labels}")
    return out


def _pooled_info(job: RunConfig) -> dict[str, Any]:
    budget = pooled_budget(job)
    return {
        "method": job.strategy.name,
        "pretrain_steps": budget.pretrain_steps,
        "finetune_steps": budget.finetune_steps,
        "batch_size": job.training.batch_size,
        "lr": job.training.lr,
        "privacy": "clip-only: every example's gradient clipped to C_global, no noise"
        if is_clip_only(job.privacy)
        else "none: raw data are pooled (privacy.* ignored)",
    }


def run_pooled(cfg: RunConfig, *, output_dir: Path, workers: int = 1, echo: bool = True) -> Path:
    """Run the pooled job(s) of ``cfg`` (one, or one per entry of ``jobs``).

    Parameters
    ----------
    cfg : RunConfig
        ``strategy`` ``centralized`` or ``current-tl`` (each job of ``jobs`` too).
    output_dir : Path
        The run's directory; with several jobs each writes to ``output_dir / <name>``.
    workers : int
        Processes training and evaluating facilities in parallel (1: in this process).
    echo : bool
        Print one line per finished job.

    Returns
    -------
    Path
        ``output_dir`` (absolute), holding ``run.json`` and each job's ``config.json`` and
        ``final.json``.
    """
    if workers < 1:
        raise ConfigError(f"workers must be >= 1. Found {workers!r}")
    output_dir = Path(output_dir).resolve()
    jobs = _job_dirs(cfg, output_dir)
    t_start = time.perf_counter()
    pool: ProcessPoolExecutor | _Inline = (
        ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))
        if workers > 1
        else _Inline()
    )
    summary: dict[str, Any] = {"jobs": {}, "workers": workers}
    try:
        central = {
            label: pool.submit(_centralized_task, job)
            for label, job, _ in jobs
            if job.strategy.name == "centralized"
        }
        transfer = {  # every facility's Current-TL model of a job in one batched task
            label: pool.submit(_current_tl_task, job)
            for label, job, _ in jobs
            if job.strategy.name == "current-tl"
        }
        tasks: dict[str, list[tuple[list[str], Future[Any]]]] = {}
        extra: dict[str, dict[str, Any]] = {}
        for label, job, _ in jobs:
            ids = [facility_of(job, i).facility_id for i in range(job.fleet.num_facilities)]
            if label in central:
                arrays, loss = central[label].result()
                extra[label] = {"pretrain-loss": loss}
                models: list[tuple[int, Arrays, dict[str, float]]] = [
                    (i, arrays, {}) for i in range(len(ids))
                ]
            else:
                models = [(i, *m) for i, m in enumerate(transfer[label].result())]
            tasks[label] = [
                (ids[b : b + _EVAL_BATCH], pool.submit(_evaluate, job, models[b : b + _EVAL_BATCH]))
                for b in range(0, len(ids), _EVAL_BATCH)
            ]
        for index, (label, job, directory) in enumerate(jobs):
            t0 = time.perf_counter()
            per_facility = {
                fid: metrics
                for fids, future in tasks[label]
                for fid, metrics in zip(fids, future.result(), strict=True)
            }
            info = _pooled_info(job) | extra.get(label, {})
            recorder = JobRecorder(directory)
            recorder.write_config(
                {"run_config": to_run_config(job), "job": label, "index": index, "pooled": info}
            )
            recorder.write_final(
                {
                    "rounds": job.num_server_rounds,
                    "facilities": per_facility,
                    "fleet": fleet_summary(per_facility),
                    "aggregated": {},
                    "missing_replies": 0,
                    "pooled": info,
                }
            )
            summary["jobs"][label] = {"failed": None, "dir": str(directory)}
            if echo:
                rmse = fleet_summary(per_facility).get("rmse_vpd_kpa.mean", float("nan"))
                print(
                    f"pooled {label}: RMSE_VPD {rmse:.3f} kPa "
                    f"({time.perf_counter() - t0:.0f} s waited, "
                    f"{time.perf_counter() - t_start:.0f} s since start)",
                    flush=True,
                )
    except Exception:
        pool.shutdown()
        raise
    except BaseException:  # a stop (hierfedcea.processes.Stopped): the caller ends the workers
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown()
    summary["wall_seconds"] = time.perf_counter() - t_start
    atomic_write_json(output_dir / "run.json", summary)
    return output_dir
