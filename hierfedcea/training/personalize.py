"""Personalisation after the last release: the ``after_release`` handling of the local tier.

Under record-level DP-SGD an un-noised local tier would be hidden data-dependent state that
the shared tiers' later gradients leak.  With ``local_tier="after_release"`` it stays frozen
while the facility releases updates, and is trained here only once the facility has made
its last release; the returned ledger is closed, so a later release is refused.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import torch

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.privacy.noise import make_random_source, poisson_indices
from hierfedcea.training.data import ArrayLike, as_matrix, sgd_update
from hierfedcea.training.result import LocalTrainResult

if TYPE_CHECKING:
    from hierfedcea.training.local import LocalTrainer

__all__ = ["personalize_local_tier"]


def personalize_local_tier(
    trainer: LocalTrainer,
    X: ArrayLike,
    Y: ArrayLike,
    *,
    steps: int,
    generator: torch.Generator | None = None,
    ledger: PrivacyLedger | None = None,
) -> LocalTrainResult:
    """Train only ``trainer``'s local tier, without noise, after the facility's last release.

    Plain SGD on Poisson batches (no clipping, no noise, no proximal term: the local tier
    has no reference).  Only for ``local_tier="after_release"`` in ``"sample"`` mode.  The
    returned ledger is closed: any later ``train`` with it is refused, because the local
    tier is now data-dependent state that later releases would leak.
    """
    plan = trainer.plan
    if plan is None or plan.mode != "sample" or plan.config.local_tier != "after_release":
        raise ConfigError(
            "personalize() is for sample-level DP with local_tier='after_release'. Found "
            f"mode={trainer.mode!r}, local_tier="
            f"{plan.config.local_tier if plan is not None else None!r}"
        )
    ledger = plan.open_ledger(ledger)
    named = dict(trainer.model.named_parameters())
    params = [named[n] for n in trainer.local_names]
    if not params:
        raise ConfigError("the tier map has no local tier to personalize")
    dtype = params[0].dtype
    x, y = as_matrix(X, dtype, "X"), as_matrix(Y, dtype, "Y")
    n = int(x.shape[0])
    source = make_random_source(secure=False, generator=generator)  # None: OS-entropy seeded
    q = min(1.0, trainer.batch_size / n)
    sizes_p = [p.numel() for p in params]
    loss_total, sizes = 0.0, []
    for _ in range(steps):
        idx = poisson_indices(source, n, q)
        losses = trainer.loss_fn(trainer.model(x.index_select(0, idx)), y.index_select(0, idx))
        grads = torch.autograd.grad(losses.sum() / (q * n), params)
        sgd_update(params, torch.cat([g.reshape(-1) for g in grads]), sizes_p, trainer.lr)
        loss_total += float(losses.detach().sum())
        sizes.append(int(idx.numel()))
    seen = sum(sizes)
    closed = ledger.close()
    return LocalTrainResult(
        steps=steps,
        examples_seen=seen,
        mean_loss=loss_total / seen if seen else math.nan,
        batch_sizes=tuple(sizes),
        sampling_rate=q,
        ledger=closed,
        spend=plan.spend(closed, trainer.accountants),
    )
