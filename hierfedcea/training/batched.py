"""Many jobs' local rounds of the paper's MLP in one vectorised call (sweeps, pooled baselines).

A multiplexed run trains the same facility for every job of the run: 35 jobs of a Table II
run are 35 local rounds of a 36-parameter model, each a few tiny tensor operations whose cost
is almost all per-call overhead. :func:`train_batched` runs them together: the J jobs'
parameters are one (J, 36) matrix, every step draws each job's batch from that job's own
random source, pads the batches to one (J, b, 7) tensor with a mask, and computes every
job's per-example gradients of the :class:`~hierfedcea.model.PIDMLP` in closed form with
batched matrix products (the same backprops as :mod:`hierfedcea.privacy.pidmlp_grads`)::

    z = x_env W_phys^T + b_phys + x_err W_err^T,   h = sigmoid(z)
    o = [h W_pi^T + b_pi, h W_d^T + b_d],   dl/do = 2 (o - y) / 3
    dl/dz = (dl/do_pi W_pi + dl/do_d W_d) * h (1 - h),   g_W = backprop (x) activation

Each job keeps exactly the arithmetic of :meth:`LocalTrainer.train
<hierfedcea.training.LocalTrainer.train>` with its own settings: its Poisson batches
(expected size B_j over its n_j records), its tiers' clip norms and noise multipliers
(``"sample"``: per-example, per-tier clipping ``min(1, C_t / (||g_t|| + 1e-6))`` and one
N(0, z_t^2 C_t^2) draw per trained coordinate in the one-job order), its trained and frozen
tiers, its proximal reference and weight, its learning rate, its step count and, in
``"facility"`` mode, its clipped and noised round update; its ledger and epsilons are
recorded by the same :class:`LocalTrainer` methods. Draws come from each job's own
:class:`~hierfedcea.privacy.noise.RandomSource` in the one-job order (batch, then noise, per
step), so a job's result equals the one-job path's given the same source state up to float32
rounding of sums taken in another order (tests check 1e-6). Sharing one source between jobs
is allowed (the draws are then interleaved across jobs: still independent, but not those of
the sequential path).

Only :class:`~hierfedcea.model.PIDMLP` models under the per-example MSE loss with Poisson
sampling are batched (:func:`batchable`); anything else goes through
:meth:`LocalTrainer.train` one job at a time.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.model import PIDMLP
from hierfedcea.privacy.dpsgd import CLIP_STABILIZER, mse_per_example
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.privacy.noise import RandomSource, poisson_indices
from hierfedcea.tiers import SHARED_TIERS
from hierfedcea.training.data import ArrayLike
from hierfedcea.training.local import LocalTrainer
from hierfedcea.training.result import LocalTrainResult

__all__ = [
    "BatchedJob",
    "BatchedOutcome",
    "batchable",
    "poisson_many",
    "sample_gradients",
    "train_batched",
]

#: Parameter names and shapes of the PIDMLP in its canonical (named_parameters) order.
_LAYOUT: tuple[tuple[str, tuple[int, ...]], ...] = tuple(
    (name, tuple(p.shape)) for name, p in PIDMLP().named_parameters()
)
_SIZES = [int(np.prod(shape)) for _, shape in _LAYOUT]
_OFFSETS = dict(zip((n for n, _ in _LAYOUT), np.cumsum([0, *_SIZES[:-1]]).tolist(), strict=True))
_DIM = sum(_SIZES)
_SHAPES = dict(_LAYOUT)
_SIZES_OF = dict(zip(_SHAPES, _SIZES, strict=True))


@dataclass
class BatchedJob:
    """One job's local round, as :meth:`LocalTrainer.train` would run it.

    Parameters
    ----------
    trainer : LocalTrainer
        The job's settings (tier map, privacy plan, B, lr, mu); its model is not used, so
        one trainer may serve many jobs.
    params : mapping of str to array
        The job's model at the start of the round: every parameter of the PIDMLP.
    X, Y : array or tensor
        The job's scaled training data (n, 7) and (n, 3).
    source : RandomSource
        The job's source of batch sampling and noise.
    steps : int
        E.
    prox_ref : mapping, optional
        The proximal reference of the shared tiers (default: ``params``).
    ledger : PrivacyLedger, optional
        The job's ledger so far (DP modes).
    server_round : int
        Server round number (ledger bookkeeping).
    account_spend : bool
        Compute the epsilons over the updated ledger.
    rows : torch.Tensor, optional
        int64 row indices: the job's data are ``X[rows]``, ``Y[rows]`` (e.g. a pooled set
        minus one facility) without copying them.
    """

    trainer: LocalTrainer
    params: Mapping[str, Any]
    X: ArrayLike
    Y: ArrayLike
    source: RandomSource
    steps: int = 5
    prox_ref: Mapping[str, Any] | None = None
    ledger: PrivacyLedger | None = None
    server_round: int = 0
    account_spend: bool = True
    rows: torch.Tensor | None = None


@dataclass(frozen=True)
class BatchedOutcome:
    """A job's model after the round and the round's description."""

    params: dict[str, NDArray[np.float32]]
    result: LocalTrainResult


def batchable(trainer: LocalTrainer) -> bool:
    """Whether :func:`train_batched` can run ``trainer``'s rounds (else use ``train``)."""
    return (
        type(trainer.model) is PIDMLP
        and trainer.loss_fn is mse_per_example
        and trainer.sampling == "poisson"
        and trainer.params[0].dtype == torch.float32
    )


# ---------------------------------------------------------------------------- per-job layout
@dataclass(frozen=True)
class _Settings:
    """What a trainer's settings are in canonical coordinates (shared by its jobs)."""

    shared: tuple[str, ...]  # trained shared-tier names: the proximal reference's
    trained: torch.Tensor  # (36,) 1 where the trainer trains the coordinate
    prox: torch.Tensor  # (36,) mu on trained shared coordinates
    group: torch.Tensor  # (36,) int64 clip group (DP tier) of each coordinate
    clip: tuple[float, ...]  # C_t per group (inf: no clipping)
    std: torch.Tensor | None  # (36,) z_t C_t per coordinate (None: no noise)
    noise_cols: torch.Tensor | None  # canonical index of each DP noise column, in order


_SETTINGS: weakref.WeakKeyDictionary[LocalTrainer, _Settings] = weakref.WeakKeyDictionary()


def _coords(names: Sequence[str]) -> list[int]:
    return [c for name in names for c in range(_OFFSETS[name], _OFFSETS[name] + _SIZES_OF[name])]


def _settings(trainer: LocalTrainer) -> _Settings:
    cached = _SETTINGS.get(trainer)
    if cached is not None:
        return cached
    if not batchable(trainer):
        raise ConfigError(f"this trainer cannot be batched (use LocalTrainer.train): {trainer!r}")
    shared = tuple(n for t in SHARED_TIERS for n in trainer.tier_map.names(t) if n in trainer.names)
    trained = torch.zeros(_DIM)
    trained[_coords(trainer.names)] = 1.0
    prox = torch.zeros(_DIM)
    prox[_coords(shared)] = trainer.prox_mu
    group = torch.zeros(_DIM, dtype=torch.int64)
    clip: tuple[float, ...] = (float("inf"),)
    std = cols = None
    if trainer.dp is not None:
        cols = torch.tensor(_coords(trainer.dp.names), dtype=torch.int64)
        group[cols] = trainer.dp.coord_group
        clip = tuple(float(c) for c in trainer.dp.noise.clip_norms)
        if trainer.dp.noisy:
            std = torch.zeros(_DIM)
            std[cols] = trainer.dp.coord_std.to(torch.float32)
        else:
            cols = None
    settings = _Settings(shared, trained, prox, group, clip, std, cols)
    _SETTINGS[trainer] = settings
    return settings


@dataclass
class _Job:
    """A job of the batch: its spec, checked data, ledger and running totals."""

    spec: BatchedJob
    settings: _Settings
    x: torch.Tensor
    y: torch.Tensor
    ledger: PrivacyLedger | None
    n: int
    q: float
    theta: NDArray[np.float32]  # (36,)
    ref: NDArray[np.float32]  # (36,)
    sizes: list[int] = field(default_factory=list)
    loss_total: float = 0.0


def _vector(arrays: Mapping[str, Any], names: Sequence[str], out: NDArray[np.float32]) -> None:
    """Write ``arrays[name]`` for ``names`` into the canonical vector ``out`` in place."""
    for name in names:
        value = arrays[name]
        a = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        if a.shape != _SHAPES[name]:
            raise ConfigError(f"{name!r} has shape {a.shape}, expected {_SHAPES[name]}")
        out[_OFFSETS[name] : _OFFSETS[name] + a.size] = a.reshape(-1)


def _prepare(spec: BatchedJob) -> _Job:
    trainer = spec.trainer
    settings = _settings(trainer)
    missing = [n for n in _SHAPES if n not in spec.params]
    if missing:
        raise ConfigError(f"params lacks {missing}")
    x, y, ledger = trainer.open_round(
        spec.X, spec.Y, steps=spec.steps, ledger=spec.ledger, server_round=spec.server_round
    )
    n = int(x.shape[0])
    if spec.rows is not None:
        rows = spec.rows
        if rows.dtype != torch.int64 or rows.ndim != 1 or rows.numel() == 0:
            raise ConfigError("rows must be a non-empty 1-D int64 tensor")
        n = int(rows.numel())
        if trainer.mode == "sample" and trainer.plan is not None:
            trainer.plan.config.check_delta(n)
    theta = np.empty(_DIM, dtype=np.float32)
    _vector(spec.params, list(_SHAPES), theta)
    ref = theta.copy()
    if spec.prox_ref is not None:
        lacking = [name for name in settings.shared if name not in spec.prox_ref]
        if lacking:
            raise ConfigError(f"prox_ref lacks shared parameters {lacking}")
        _vector(spec.prox_ref, settings.shared, ref)
    q = min(1.0, trainer.batch_size / n)
    return _Job(spec, settings, x, y, ledger, n, q, theta, ref)


# ---------------------------------------------------------------------------- the maths
def _views(theta: torch.Tensor) -> dict[str, torch.Tensor]:
    """Each parameter of every job as a (J, *shape) view of ``theta`` (J, 36)."""
    count = theta.shape[0]
    return {
        name: theta[:, _OFFSETS[name] : _OFFSETS[name] + size].view(count, *shape)
        for (name, shape), size in zip(_LAYOUT, _SIZES, strict=True)
    }


def sample_gradients(
    theta: torch.Tensor, x: torch.Tensor, y: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-example gradients (J, b, 36) and MSE losses (J, b) of J PIDMLPs on (J, b, 7) inputs."""
    p = _views(theta)
    x_env, x_err = x[..., :5], x[..., 5:]
    z = torch.baddbmm(p["phys.bias"].unsqueeze(1), x_env, p["phys.weight"].transpose(1, 2))
    h = torch.sigmoid(z + torch.bmm(x_err, p["err.weight"].transpose(1, 2)))
    o_pi = torch.baddbmm(p["out_pi.bias"].unsqueeze(1), h, p["out_pi.weight"].transpose(1, 2))
    o_d = torch.baddbmm(p["out_d.bias"].unsqueeze(1), h, p["out_d.weight"].transpose(1, 2))
    diff = torch.cat([o_pi, o_d], dim=2) - y
    losses = diff.square().mean(dim=2)
    d_out = diff * (2.0 / diff.shape[2])
    d_pi, d_d = d_out[..., :2], d_out[..., 2:]
    d_z = (torch.bmm(d_pi, p["out_pi.weight"]) + torch.bmm(d_d, p["out_d.weight"])) * h * (1.0 - h)
    count, batch = x.shape[0], x.shape[1]

    def outer(backprop: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        return (backprop.unsqueeze(3) * act.unsqueeze(2)).reshape(count, batch, -1)

    parts = {
        "phys.weight": outer(d_z, x_env),
        "phys.bias": d_z,
        "err.weight": outer(d_z, x_err),
        "out_pi.weight": outer(d_pi, h),
        "out_pi.bias": d_pi,
        "out_d.weight": outer(d_d, h),
        "out_d.bias": d_d,
    }
    return torch.cat([parts[name] for name, _ in _LAYOUT], dim=2), losses


@dataclass
class _Batch:
    """The jobs' data laid out once per call: unique tensors concatenated, row offsets."""

    x: torch.Tensor
    y: torch.Tensor
    offsets: list[int]


def _stack_data(jobs: Sequence[_Job]) -> _Batch:
    seen: dict[int, int] = {}
    xs: list[torch.Tensor] = []
    ys: list[torch.Tensor] = []
    offsets: list[int] = []
    total = 0
    for job in jobs:
        key = id(job.x)
        if key not in seen:
            seen[key] = total
            xs.append(job.x)
            ys.append(job.y)
            total += int(job.x.shape[0])
        offsets.append(seen[key])
    if len(xs) == 1:
        return _Batch(xs[0], ys[0], offsets)
    return _Batch(torch.cat(xs), torch.cat(ys), offsets)


def poisson_many(
    sources: Sequence[RandomSource], counts: Sequence[int], rates: Sequence[float]
) -> list[torch.Tensor]:
    """:func:`~hierfedcea.privacy.noise.poisson_indices` for many jobs, with the same draws.

    Each job draws its first chunk of uniforms from its own source, exactly as
    ``poisson_indices(source, n, q)`` does; the gaps and positions of all jobs are then
    computed at once (float64 positions are exact integers, so the result is identical).
    A job whose first chunk does not reach its n (rare: it holds mean + 4 sd + 8 gaps)
    continues drawing chunks as ``poisson_indices`` does.
    """
    out: list[torch.Tensor | None] = [None] * len(sources)
    pending: list[tuple[int, torch.Tensor, float]] = []
    for k, (source, n, q) in enumerate(zip(sources, counts, rates, strict=True)):
        if q == 1.0 or n == 0 or not 0.0 < q <= 1.0 or n < 0:
            out[k] = poisson_indices(source, n, q)  # trivial or invalid: its own checks
            continue
        mean = n * q
        pending.append((k, source.uniform(int(mean + 4.0 * math.sqrt(mean) + 8.0)), q))
    if pending:
        u = torch.nn.utils.rnn.pad_sequence([d for _, d, _ in pending], batch_first=True)
        log_keep = torch.tensor([[math.log1p(-q)] for _, _, q in pending], dtype=torch.float64)
        positions = torch.cumsum(torch.floor(torch.log1p(-u) / log_keep) + 1.0, dim=1) - 1.0
        lengths = torch.tensor([int(d.numel()) for _, d, _ in pending])
        limits = torch.tensor([[counts[k]] for k, _, _ in pending], dtype=torch.float64)
        valid = torch.arange(u.shape[1]).unsqueeze(0) < lengths.unsqueeze(1)
        kept = ((positions < limits) & valid).sum(dim=1).tolist()
        as_int = positions.to(torch.int64)
        for r, ((k, _, q), length, count) in enumerate(
            zip(pending, lengths.tolist(), kept, strict=True)
        ):
            if count == length:  # every gap of the chunk fell inside [0, n): draw on
                out[k] = _continue(sources[k], counts[k], q, positions[r, :length])
            else:
                out[k] = as_int[r, :count]
    return [o if o is not None else torch.zeros(0, dtype=torch.int64) for o in out]


def _continue(source: RandomSource, n: int, q: float, first: torch.Tensor) -> torch.Tensor:
    """The rest of a Poisson sample whose first chunk ended inside [0, n)."""
    log_keep = math.log1p(-q)
    mean = n * q
    chunk = int(mean + 4.0 * math.sqrt(mean) + 8.0)
    parts = [first]
    start = int(first[-1].item())
    while True:
        u = source.uniform(chunk)
        positions = torch.cumsum(torch.floor(torch.log1p(-u) / log_keep) + 1.0, dim=0) + start
        inside = positions < n
        if bool(inside.all()):
            parts.append(positions)
            start = int(positions[-1].item())
            continue
        parts.append(positions[inside])
        return torch.cat(parts).to(torch.int64)


def _draw(jobs: Sequence[_Job], data: _Batch, step: int) -> tuple[torch.Tensor, ...]:
    """Each active job's Poisson batch, padded: x (J, b, 7), y (J, b, 3), mask (J, b)."""
    active = [k for k, job in enumerate(jobs) if step < job.spec.steps]
    drawn = poisson_many(
        [jobs[k].spec.source for k in active],
        [jobs[k].n for k in active],
        [jobs[k].q for k in active],
    )
    picks = [torch.zeros(0, dtype=torch.int64)] * len(jobs)
    for k, idx in zip(active, drawn, strict=True):
        picks[k] = idx
        jobs[k].sizes.append(int(idx.numel()))
    count = len(jobs)
    sizes = torch.tensor([int(i.numel()) for i in picks])
    width = int(sizes.max())
    rows = torch.cat(
        [
            (job.spec.rows.index_select(0, i) if job.spec.rows is not None else i) + off
            for job, i, off in zip(jobs, picks, data.offsets, strict=True)
        ]
    )
    # slot of each drawn row in the padded (J * width) layout
    starts = torch.arange(count) * width - (torch.cumsum(sizes, 0) - sizes)
    slots = torch.arange(int(sizes.sum())) + torch.repeat_interleave(starts, sizes)
    x = torch.zeros(count * width, data.x.shape[1], dtype=torch.float32)
    y = torch.zeros(count * width, data.y.shape[1], dtype=torch.float32)
    mask = torch.zeros(count * width, dtype=torch.float32)
    x[slots] = data.x.index_select(0, rows)
    y[slots] = data.y.index_select(0, rows)
    mask[slots] = 1.0
    return x.view(count, width, -1), y.view(count, width, -1), mask.view(count, width)


def train_batched(specs: Sequence[BatchedJob]) -> list[BatchedOutcome]:
    """Run every job's local round at once; see the module docstring.

    Returns
    -------
    list of BatchedOutcome
        In the order of ``specs``: each job's parameters after the round and its
        :class:`LocalTrainResult` (ledger and epsilons as :meth:`LocalTrainer.train` gives).
    """
    if not specs:
        return []
    jobs = [_prepare(s) for s in specs]
    sets = [j.settings for j in jobs]
    data = _stack_data(jobs)
    theta = torch.from_numpy(np.stack([j.theta for j in jobs]))
    ref = torch.from_numpy(np.stack([j.ref for j in jobs]))
    trained = torch.stack([s.trained for s in sets])
    prox = torch.stack([s.prox for s in sets])
    lr = torch.tensor([[j.spec.trainer.lr] for j in jobs], dtype=torch.float32)
    divisor = torch.tensor([[j.q * j.n] for j in jobs], dtype=torch.float32)
    groups = max(len(s.clip) for s in sets)
    clip = torch.tensor([s.clip + (math.inf,) * (groups - len(s.clip)) for s in sets])
    group = torch.stack([s.group for s in sets])
    indicator = torch.nn.functional.one_hot(group, groups).to(torch.float32) * trained.unsqueeze(2)
    clipping = any(j.spec.trainer.dp is not None for j in jobs)
    noisy = [(k, j) for k, j in enumerate(jobs) if j.settings.std is not None]
    std = torch.stack([s.std if s.std is not None else torch.zeros(_DIM) for s in sets])
    steps = [j.spec.steps for j in jobs]
    with torch.no_grad():
        for step in range(max(steps)):
            x, y, mask = _draw(jobs, data, step)
            grads, losses = sample_gradients(theta, x, y)
            grads = grads * mask.unsqueeze(2)
            if clipping:
                norms = (grads.square() @ indicator).sqrt()
                factors = (clip.unsqueeze(1) / (norms + CLIP_STABILIZER)).clamp(max=1.0)
                index = group.unsqueeze(1).expand(-1, grads.shape[1], -1)
                total = (factors.gather(2, index) * grads).sum(dim=1)
            else:
                total = grads.sum(dim=1)
            if noisy:
                draws = torch.zeros_like(total)
                for k, job in noisy:
                    columns = job.settings.noise_cols
                    if step < job.spec.steps and columns is not None:
                        draws[k, columns] = job.spec.source.normal(int(columns.numel()))
                total = total + draws * std
            grad = total / divisor * trained + prox * (theta - ref)
            if step < min(steps):
                theta = theta - lr * grad
            else:
                active = torch.tensor([[float(step < e)] for e in steps])
                theta = theta - (lr * active) * grad
            step_losses = (losses * mask).sum(dim=1)
            for job, value in zip(jobs, step_losses.tolist(), strict=True):
                job.loss_total += value
    return [_finish(job, theta[k].clone(), ref[k]) for k, job in enumerate(jobs)]


def _finish(job: _Job, theta: torch.Tensor, ref: torch.Tensor) -> BatchedOutcome:
    trainer = job.spec.trainer
    named = {
        name: theta[_OFFSETS[name] : _OFFSETS[name] + _SIZES_OF[name]].view(shape)
        for name, shape in _LAYOUT
    }
    norms: dict[str, float] = {}
    if trainer.mode == "facility" and trainer.plan is not None and trainer.plan.noise is not None:
        trained_ref = torch.cat([ref[_coords([n])] for n in trainer.names])
        norms = trainer._release(named, trained_ref, job.spec.source)
    result = trainer.close_round(
        job.ledger,
        steps=job.spec.steps,
        sizes=job.sizes,
        loss_total=job.loss_total,
        sampling_rate=job.q,
        server_round=job.spec.server_round,
        account_spend=job.spec.account_spend,
        update_norms=norms,
    )
    flat = theta.numpy()
    arrays = {
        name: flat[_OFFSETS[name] : _OFFSETS[name] + _SIZES_OF[name]].reshape(shape).copy()
        for name, shape in _LAYOUT
    }
    return BatchedOutcome(arrays, result)
