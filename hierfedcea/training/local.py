"""One facility's local round: E minibatch SGD steps with a proximal term, private or not.

Each step (Algorithm 1, lines 5-9) draws a batch, computes the gradient of the mean
squared error on the scaled gains, adds the proximal gradient mu (theta - theta_ref) on
the shared tiers (FedProx; the local tier has no reference) and takes an SGD step:

``privacy=None`` / ``"none"`` / ``"facility"``
    plain gradient ``sum_i grad l_i / B``; in ``"facility"`` mode the round's update of
    each shared tier is then clipped and noised (:mod:`hierfedcea.privacy.facility`);
``"sample"``
    tiered DP-SGD (:class:`~hierfedcea.privacy.dpsgd.TieredDPSGD`) on Poisson batches of
    rate q = B / n.  The proximal gradient is added *after* clipping and noise: it depends
    only on theta and theta_ref, not on the data, so it is post-processing (Algorithm 1
    clips it with the data gradient, which only costs signal);
``"clip-only"``
    the same step with every noise multiplier 0: per-example clipping, no noise, no ledger.

Randomness: without a ``generator``, sampling and noise come from the facility's secret
(OS entropy: the CSPRNG with ``secure_rng``, else a generator seeded from OS entropy), so
nobody who knows the run's configuration can predict them.  A seeded ``generator`` gives
reproducible noise; for an accounted (DP) setting it is accepted only if the privacy config
opts in with ``reproducible_noise=True``, because whoever knows that seed can remove the noise.

Batches are Poisson samples of expected size B in every mode by default (divisor B), so a
private and a non-private run differ only by clipping and noise; ``sampling="uniform"``
(fixed-size batches without replacement) is available when no record-level DP is used.

:class:`LocalTrainer` wraps a model once (hooks, parameter order, masks) and is reused for
every facility a process serves: load the facility's parameters, call :meth:`~LocalTrainer.train`.
:func:`local_train` is the one-call form; it caches a trainer per model and settings.
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from hierfedcea.errors import ConfigError
from hierfedcea.model import load_arrays
from hierfedcea.privacy.calibration import PrivacyPlan, resolve_plan
from hierfedcea.privacy.config import ACCOUNTANTS, PrivacyConfig
from hierfedcea.privacy.dpsgd import PerExampleLoss, TieredDPSGD, mse_per_example
from hierfedcea.privacy.facility import privatize_update
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.privacy.noise import RandomSource, make_random_source, poisson_indices
from hierfedcea.tiers import SHARED_TIERS, Tier, TierMap
from hierfedcea.training.data import ArrayLike, as_matrix, sgd_update
from hierfedcea.training.personalize import personalize_local_tier
from hierfedcea.training.result import LocalTrainResult

__all__ = [
    "LocalTrainResult",
    "LocalTrainer",
    "local_train",
]


class LocalTrainer:
    """Reusable local trainer for one model: wraps it once, then trains many rounds.

    Parameters
    ----------
    model : nn.Module
        The model to train in place (e.g. :class:`hierfedcea.model.PIDMLP`).
    tier_map : TierMap
        Parameter name -> tier; must cover the model.
    privacy : PrivacyPlan, PrivacyConfig or None
        The resolved privacy setting (a config is accepted if it sets every needed noise
        multiplier).  None: no DP.
    batch_size : int
        Expected batch size B (paper: 64).
    lr : float
        SGD learning rate (paper: 0.01).
    prox_mu : float
        Proximal weight mu >= 0 on the shared tiers (paper: 0.01).
    sampling : {"poisson", "uniform"}
        Batch sampling; record-level DP requires ``"poisson"``.
    loss_fn : callable
        Per-example loss, default MSE over the outputs.
    accountants : sequence of {"rdp", "pld"}
        Accountants run after each round.  Default RDP only: with its per-step cache a
        round's RDP epsilons cost ~0.5 ms, a round's PLD epsilons ~50 ms for four mechanisms
        (shared by facilities with the same sampling rate in a process).  The ledger holds
        everything, so ``account(ledger, delta=...)`` gives both at any time (e.g. at the end).
    """

    def __init__(
        self,
        model: nn.Module,
        tier_map: TierMap,
        *,
        privacy: PrivacyPlan | PrivacyConfig | None = None,
        batch_size: int = 64,
        lr: float = 0.01,
        prox_mu: float = 0.01,
        sampling: str = "poisson",
        loss_fn: PerExampleLoss = mse_per_example,
        accountants: Sequence[str] = ("rdp",),
    ) -> None:
        named = dict(model.named_parameters())
        tier_map.check_covers(named)
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ConfigError(f"batch_size must be an int >= 1. Found {batch_size!r}")
        if not (math.isfinite(lr) and lr > 0):
            raise ConfigError(f"lr must be finite and > 0. Found {lr!r}")
        if not (math.isfinite(prox_mu) and prox_mu >= 0):
            raise ConfigError(f"prox_mu must be finite and >= 0. Found {prox_mu!r}")
        if sampling not in ("poisson", "uniform"):
            raise ConfigError(f"sampling must be 'poisson' or 'uniform'. Found {sampling!r}")
        self.plan = resolve_plan(privacy, tier_map)
        self.mode = self.plan.mode if self.plan is not None else "none"
        if self.mode in ("sample", "clip-only") and sampling != "poisson":
            raise ConfigError(
                f"per-example clipping (DP-SGD) needs Poisson sampling. Found {sampling!r}"
            )
        if any(a not in ACCOUNTANTS for a in accountants):
            raise ConfigError(f"accountants must be among {ACCOUNTANTS}. Found {accountants!r}")
        self.model, self.tier_map = model, tier_map
        self.batch_size, self.lr, self.prox_mu = batch_size, float(lr), float(prox_mu)
        self.sampling, self.loss_fn, self.accountants = sampling, loss_fn, tuple(accountants)
        noise = self.plan.noise if self.plan is not None else None
        self.dp: TieredDPSGD | None = None
        if self.mode in ("sample", "clip-only") and noise is not None:
            self.dp = TieredDPSGD(model, tier_map, noise, loss_fn=loss_fn)
            self.names = list(self.dp.names)
        else:
            self.names = [n for t in Tier for n in tier_map.names(t)]
        self.params = [named[n] for n in self.names]
        self.frozen = [n for n in tier_map if n not in self.names]
        self.local_names = list(tier_map.names(Tier.LOCAL))
        self._shapes = [p.shape for p in self.params]
        self._sizes = [p.numel() for p in self.params]
        shared = {n for t in SHARED_TIERS for n in tier_map.names(t)}
        mask = [
            float(n in shared)
            for n, k in zip(self.names, self._sizes, strict=True)
            for _ in range(k)
        ]
        self._prox_mask = torch.tensor(mask, dtype=self.params[0].dtype) * self.prox_mu
        self._shared_names = [n for n in self.names if n in shared]

    # ------------------------------------------------------------------ parameters
    def load(self, arrays: Mapping[str, Any]) -> None:
        """Copy ``arrays`` (name -> array, a subset is fine) into the model."""
        load_arrays(self.model, arrays)

    def _flat(self, params: Sequence[torch.Tensor]) -> torch.Tensor:
        return torch.cat([p.detach().reshape(-1) for p in params])

    def reference(self, prox_ref: Mapping[str, Any] | None) -> torch.Tensor:
        """theta_ref of the trained parameters as one vector (trainer order).

        ``prox_ref`` gives the shared tiers (other entries are ignored); the local tier and a
        missing ``prox_ref`` take the model's current values.
        """
        if prox_ref is None:
            return self._flat(self.params).clone()
        named = dict(zip(self.names, self.params, strict=True))
        missing = [n for n in self._shared_names if n not in prox_ref]
        if missing:
            raise ConfigError(f"prox_ref lacks shared parameters {missing}")
        parts = []
        for name in self.names:
            p = named[name]
            ref = prox_ref.get(name, p.detach()) if name in self._shared_names else p.detach()
            t = torch.as_tensor(np.asarray(ref) if not isinstance(ref, torch.Tensor) else ref)
            if tuple(t.shape) != tuple(p.shape):
                raise ConfigError(
                    f"prox_ref[{name!r}] has shape {tuple(t.shape)}, expected {tuple(p.shape)}"
                )
            parts.append(t.to(p.dtype).reshape(-1))
        return torch.cat(parts)

    def step(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        source: RandomSource,
        expected_batch_size: float,
        reference: torch.Tensor,
    ) -> torch.Tensor:
        """One SGD step on the batch ``(x, y)``; returns the per-example losses (detached).

        Parameters
        ----------
        x, y : torch.Tensor
            The drawn batch (already sampled).
        source : RandomSource
            Noise source (DP-SGD).
        expected_batch_size : float
            B = q n, the gradient's divisor.
        reference : torch.Tensor
            theta_ref from :meth:`reference` for the proximal term.
        """
        if self.dp is not None:
            grad, losses = self.dp.gradient(x, y, source, expected_batch_size)
        else:
            losses = self.loss_fn(self.model(x), y)
            grads = torch.autograd.grad(losses.sum() / expected_batch_size, self.params)
            grad = torch.cat([g.reshape(-1) for g in grads])
            losses = losses.detach()
        if self.prox_mu:
            grad = grad + self._prox_mask * (self._flat(self.params) - reference)
        sgd_update(self.params, grad, self._sizes, self.lr)
        return losses

    # ------------------------------------------------------------------ sampling
    def _batch(
        self, source: RandomSource, gen: torch.Generator | None, n: int, q: float
    ) -> torch.Tensor:
        if self.sampling == "poisson":
            return poisson_indices(source, n, q)
        if gen is None:  # the CSPRNG source: a uniformly random subset from its uniforms
            return torch.argsort(source.uniform(n))[: self.batch_size]
        return torch.randperm(n, generator=gen)[: self.batch_size]

    # ------------------------------------------------------------------ rounds
    def train(
        self,
        X: ArrayLike,
        Y: ArrayLike,
        *,
        steps: int = 5,
        prox_ref: Mapping[str, Any] | None = None,
        generator: torch.Generator | None = None,
        ledger: PrivacyLedger | None = None,
        account_spend: bool = True,
        server_round: int = 0,
    ) -> LocalTrainResult:
        """Run one local round of ``steps`` SGD steps on ``(X, Y)`` in place.

        Parameters
        ----------
        X, Y : array or tensor
            Scaled features (n, 7) and scaled gains (n, 3), float32.
        steps : int
            E (paper: 5).
        prox_ref : mapping, optional
            theta^(t) for the proximal term: the parameters received this round (shared
            tiers).  Default: the model's parameters at the start of the call.  In
            ``"facility"`` mode it is also the reference the update is measured from.
        generator : torch.Generator, optional
            Seeded source of sampling and noise: reproducible noise.  None (default): the
            facility's secret (OS entropy).  Refused for an accounted setting unless its
            config sets ``reproducible_noise=True``.
        ledger : PrivacyLedger, optional
            The facility's ledger so far (DP modes); a new one if None.
        account_spend : bool
            Compute the epsilons over the updated ledger.
        server_round : int
            Server round number (0: unknown).  Rounds missing between the ledger's last
            round and this one are counted as releases (:meth:`PrivacyPlan.open_ledger`).

        Raises
        ------
        ConfigError
            On bad data, a ledger of another plan or a closed one, or a seeded generator for
            a DP setting that did not opt into reproducible noise.
        """
        x, y, ledger = self.open_round(X, Y, steps=steps, ledger=ledger, server_round=server_round)
        n = int(x.shape[0])
        source = self.random_source(generator)
        gen = generator if generator is not None else getattr(source, "generator", None)
        q = min(1.0, self.batch_size / n)
        divisor = q * n
        ref = self.reference(prox_ref)
        loss_total = torch.zeros((), dtype=x.dtype)
        sizes: list[int] = []
        for _ in range(steps):
            idx = self._batch(source, gen, n, q)
            losses = self.step(x.index_select(0, idx), y.index_select(0, idx), source, divisor, ref)
            loss_total += losses.sum()
            sizes.append(int(idx.numel()))
        norms: dict[str, float] = {}
        if self.mode == "facility" and self.plan is not None and self.plan.noise is not None:
            norms = self._release(dict(self.model.named_parameters()), ref, source)
        return self.close_round(
            ledger,
            steps=steps,
            sizes=sizes,
            loss_total=float(loss_total),
            sampling_rate=q,
            server_round=server_round,
            account_spend=account_spend,
            update_norms=norms,
        )

    # ------------------------------------------------------------------ round bookkeeping
    def random_source(self, generator: torch.Generator | None) -> RandomSource:
        """The round's source of sampling and noise (every path's, the batched one's too).

        ``generator`` None: the facility's secret (OS entropy: the CSPRNG with
        ``secure_rng`` for an accounted setting, else a generator seeded from OS entropy).
        A seeded ``generator`` gives reproducible noise; for an accounted (DP) setting it is
        refused with a :class:`ConfigError` unless the config opts in with
        ``reproducible_noise=True``, because whoever knows that seed can remove the noise.
        """
        plan = self.plan
        accounted = plan is not None and plan.accounted
        reproducible = plan is not None and plan.config.reproducible_noise
        if accounted and generator is not None and not reproducible:
            raise ConfigError(
                "a seeded generator makes the DP noise reproducible by whoever knows its seed; "
                "pass generator=None (the facility's secret) or opt in with "
                f"reproducible_noise=True. Found generator={generator!r}"
            )
        # the CSPRNG for what is accounted; clip-only and plain training need no secret
        secure = bool(accounted and plan is not None and plan.config.secure_rng)
        return make_random_source(secure=secure and generator is None, generator=generator)

    def open_round(
        self,
        X: ArrayLike,
        Y: ArrayLike,
        *,
        steps: int,
        ledger: PrivacyLedger | None,
        server_round: int,
    ) -> tuple[torch.Tensor, torch.Tensor, PrivacyLedger | None]:
        """Check a round's inputs; return ``(x, y, ledger)`` (the ledger opened, DP modes)."""
        if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
            raise ConfigError(f"steps must be an int >= 0. Found {steps!r}")
        dtype = self.params[0].dtype
        x, y = as_matrix(X, dtype, "X"), as_matrix(Y, dtype, "Y")
        n = int(x.shape[0])
        if y.shape[0] != n:
            raise ConfigError(f"X and Y have {n} and {y.shape[0]} rows")
        if n == 0:
            raise ConfigError("no training examples (n = 0)")
        plan = self.plan
        if plan is not None and plan.accounted:
            q = min(1.0, self.batch_size / n)
            ledger = plan.open_ledger(ledger, server_round=server_round, sampling_rate=q)
        else:
            ledger = None
        if self.mode == "sample" and plan is not None:
            plan.config.check_delta(n)
        return x, y, ledger

    def close_round(
        self,
        ledger: PrivacyLedger | None,
        *,
        steps: int,
        sizes: Sequence[int],
        loss_total: float,
        sampling_rate: float,
        server_round: int,
        account_spend: bool,
        update_norms: Mapping[str, float],
    ) -> LocalTrainResult:
        """Record the round in the ledger (DP modes) and describe it."""
        plan = self.plan
        spend = None
        if ledger is not None and plan is not None:  # an accounted setting
            ledger = plan.record_round(
                ledger, sampling_rate=sampling_rate, steps=steps, server_round=server_round
            )
            spend = plan.spend(ledger, self.accountants) if account_spend else None
        seen = sum(sizes)
        return LocalTrainResult(
            steps=steps,
            examples_seen=seen,
            mean_loss=loss_total / seen if seen else math.nan,
            batch_sizes=tuple(sizes),
            sampling_rate=sampling_rate,
            ledger=ledger,
            spend=spend,
            update_norms=dict(update_norms),
        )

    @torch.no_grad()
    def _release(
        self, named: Mapping[str, torch.Tensor], ref: torch.Tensor, source: RandomSource
    ) -> dict[str, float]:
        """Facility-level DP: clip and noise the round's update of ``named`` in place."""
        assert self.plan is not None
        assert self.plan.noise is not None
        refs = dict(zip(self.names, torch.split(ref, self._sizes), strict=True))
        reference = {n: refs[n].view(named[n].shape) for n in self.names}
        release = privatize_update(
            named, reference, tier_map=self.tier_map, noise=self.plan.noise, source=source
        )
        for name, value in release.params.items():
            named[name].copy_(value)
        return release.update_norms

    def personalize(
        self,
        X: ArrayLike,
        Y: ArrayLike,
        *,
        steps: int,
        generator: torch.Generator | None = None,
        ledger: PrivacyLedger | None = None,
    ) -> LocalTrainResult:
        """Train only the local tier after the last release: see :func:`personalize_local_tier`."""
        return personalize_local_tier(self, X, Y, steps=steps, generator=generator, ledger=ledger)


# ---------------------------------------------------------------------------- one-call form
_CACHE: weakref.WeakKeyDictionary[nn.Module, dict[tuple[Any, ...], LocalTrainer]] = (
    weakref.WeakKeyDictionary()
)


def local_train(
    model: nn.Module,
    X: ArrayLike,
    Y: ArrayLike,
    *,
    tier_map: TierMap,
    steps: int = 5,
    batch_size: int = 64,
    lr: float = 0.01,
    prox_mu: float = 0.01,
    prox_ref: Mapping[str, Any] | None = None,
    privacy: PrivacyPlan | PrivacyConfig | None = None,
    generator: torch.Generator | None = None,
    ledger: PrivacyLedger | None = None,
) -> LocalTrainResult:
    """One facility's local round on ``model`` in place; see :meth:`LocalTrainer.train`.

    The trainer built for ``model`` and these settings is cached (weakly, per model), so
    repeated calls pay no setup.
    """
    key = (tier_map, privacy, batch_size, float(lr), float(prox_mu))
    per_model = _CACHE.setdefault(model, {})
    trainer = per_model.get(key)
    if trainer is None:
        trainer = LocalTrainer(
            model, tier_map, privacy=privacy, batch_size=batch_size, lr=lr, prox_mu=prox_mu
        )
        per_model[key] = trainer
    return trainer.train(X, Y, steps=steps, prox_ref=prox_ref, generator=generator, ledger=ledger)
