"""An empirical privacy audit: the server attacks one facility's released update.

The game (membership inference on a canary record, the standard DP audit)
--------------------------------------------------------------------------
A facility holds ``n`` of its own records (the simulator's facility 0). In each trial the
server sends it the round-0 model theta_0, the facility runs one local round of the real
DP-SGD step (:meth:`hierfedcea.training.LocalTrainer.step`: tiered clipping, noise, E steps on
Poisson batches of rate ``q = B / n``) on its records **with or without a canary record**
the server picked, and releases its shared tiers. The server scores the released update
Delta by its alignment with the canary's clipped gradient at theta_0::

    score = < -Delta, u >,   u = clip(grad l(canary; theta_0)) / ||.||

and says "member" above a threshold. Its true-positive rate at a false-positive rate alpha
is bounded by the release's privacy:

* the (epsilon, delta) region: ``TPR <= min(e^eps alpha + delta, 1 - e^-eps (1 - delta -
  alpha))`` (Kairouz et al. 2015);
* the mechanism's own trade-off curve (f-DP, Dong, Roth & Su 2022), tighter: the same
  inequality for every (eps, delta(eps)) pair of its privacy profile, computed with
  dp-accounting's PLD of the joint mechanism over the round's E steps. At q = 1 this is the
  Gaussian trade-off ``Phi(Phi^-1(alpha) + sqrt(E) / z_joint)``.

Two noise sources: the facility's **secret** (the default: every draw from the OS CSPRNG)
and **seed-known** noise (``reproducible_noise=True``: a generator seeded from what the
server knows). Knowing the seed, the server regenerates each step's Gaussian draw, subtracts
``-lr * sum_s noise_s / B`` from the update, and scores what is left: the noise no longer
protects anything, and the attack beats the bound the epsilon claims.

Defaults are the worst case for the facility: n = B = 64 records, so q = 1 (no amplification
by subsampling, every record in every step; the others' contribution is then the same in both
worlds up to the noise-driven drift of the trajectory, and the projection score is close to
the likelihood-ratio test), the local tier frozen (the release *is* the joint mechanism of the
two released tiers), epsilon calibrated for exactly the attacked release (one round of E
steps). Confidence intervals are Clopper-Pearson (``scipy.stats.binomtest``). The threshold is
set on half of the no-canary trials and the false-positive rate measured on the other half.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from scipy import stats

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy.accounting import privacy_profile
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.privacy.noise import SecureRandom, TorchRandom, poisson_indices
from hierfedcea.training import LocalTrainer

__all__ = [
    "NOISE_SOURCES",
    "AuditConfig",
    "AuditRow",
    "audit_data",
    "eps_delta_bound",
    "run_audit",
    "tpr_at_fpr",
    "tradeoff_bound",
    "tradeoff_curve",
]

#: How the audited facility's noise is drawn (``"none"``: no DP at all).
NOISE_SOURCES: tuple[str, ...] = ("secret", "seed-known", "none")


@dataclass(frozen=True)
class AuditConfig:
    """Settings of the audit (see the module docstring).

    Parameters
    ----------
    epsilons : tuple of float
        Joint epsilons (at ``delta``) the attacked release is calibrated to; no DP is added.
    trials : int
        Trials per world (canary in, canary out) and setting (>= 20).
    num_examples : int
        The facility's records n (B / n is the sampling rate q).
    batch_size, local_steps : int
        B and E of the attacked round.
    lr : float
        SGD learning rate.
    delta : float
        The delta every epsilon is at.
    fpr : float
        False-positive rate alpha at which the true-positive rate is reported.
    confidence : float
        Level of the Clopper-Pearson intervals.
    seed : int
        Fleet, data sample, model and (seed-known) noise seeds derive from it.
    """

    epsilons: tuple[float, ...] = (1.0, 4.0, 8.0, 16.0)
    trials: int = 1000
    num_examples: int = 64
    batch_size: int = 64
    local_steps: int = 5
    lr: float = 0.01
    delta: float = 1e-5
    fpr: float = 0.05
    confidence: float = 0.95
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.epsilons or not all(math.isfinite(e) and e > 0 for e in self.epsilons):
            raise ConfigError(f"epsilons must be finite and > 0. Found {self.epsilons!r}")
        if self.trials < 20:
            raise ConfigError(f"trials must be >= 20. Found {self.trials!r}")
        if self.num_examples < 2 or self.batch_size < 1 or self.local_steps < 1:
            raise ConfigError(
                "num_examples >= 2, batch_size >= 1 and local_steps >= 1 are needed. Found "
                f"{self.num_examples!r}, {self.batch_size!r}, {self.local_steps!r}"
            )
        if not 0.0 < self.fpr < 0.5:
            raise ConfigError(f"fpr must be in (0, 0.5). Found {self.fpr!r}")
        if not 0.5 < self.confidence < 1.0:
            raise ConfigError(f"confidence must be in (0.5, 1). Found {self.confidence!r}")

    @property
    def sampling_rate(self) -> float:
        """The sampling rate q = min(1, B / n)."""
        return min(1.0, self.batch_size / self.num_examples)


@dataclass(frozen=True)
class AuditRow:
    """The attack on one setting: its TPR at the chosen FPR beside the bounds.

    ``violates`` is True when even the lower confidence limit of the TPR exceeds the
    trade-off bound at the upper confidence limit of the FPR: the guarantee provably fails.
    """

    epsilon: float | None
    noise: str
    noise_multiplier: float | None
    tpr: float
    tpr_ci: tuple[float, float]
    fpr: float
    fpr_ci: tuple[float, float]
    bound_eps_delta: float
    bound_tradeoff: float
    violates: bool
    roc: tuple[tuple[float, ...], tuple[float, ...]] = field(repr=False, default=((), ()))

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form (without the ROC curve)."""
        out = asdict(self)
        out.pop("roc")
        return out


# ---------------------------------------------------------------------------- bounds
def eps_delta_bound(epsilon: float, delta: float, fpr: float) -> float:
    """Largest TPR at ``fpr`` of any test against an (epsilon, delta)-DP mechanism."""
    if math.isinf(epsilon):
        return 1.0
    tpr = min(math.exp(epsilon) * fpr + delta, 1.0 - math.exp(-epsilon) * (1.0 - delta - fpr))
    return float(min(1.0, max(tpr, fpr)))


#: Epsilons at which the privacy profile is evaluated for the trade-off bound (a coarser grid
#: only loosens the bound: every grid point is a valid (epsilon, delta(epsilon)) pair).
_PROFILE_GRID = np.linspace(0.0, 40.0, 1601)


@lru_cache(maxsize=64)
def _profile(noise_multiplier: float, sampling_rate: float, steps: int) -> NDArray[np.float64]:
    return privacy_profile(noise_multiplier, sampling_rate, steps, _PROFILE_GRID)


def tradeoff_curve(
    noise_multiplier: float, sampling_rate: float, steps: int, fprs: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Largest TPR at each of ``fprs`` against the mechanism itself (privacy profile, PLD).

    The infimum over a grid of epsilons of :func:`eps_delta_bound` at the mechanism's
    ``delta(epsilon)``: E Poisson-subsampled Gaussian steps of multiplier z (z = 0: 1).
    """
    alpha = np.asarray(fprs, dtype=np.float64)
    if noise_multiplier == 0.0:
        return np.ones_like(alpha)
    deltas = _profile(float(noise_multiplier), float(sampling_rate), int(steps))
    e = np.exp(_PROFILE_GRID)[:, None]
    tprs = np.minimum(e * alpha + deltas[:, None], 1.0 - (1.0 - deltas[:, None] - alpha) / e)
    out: NDArray[np.float64] = np.clip(tprs.min(axis=0), alpha, 1.0)
    return out


def tradeoff_bound(noise_multiplier: float, sampling_rate: float, steps: int, fpr: float) -> float:
    """:func:`tradeoff_curve` at one false-positive rate."""
    return float(tradeoff_curve(noise_multiplier, sampling_rate, steps, np.array([fpr]))[0])


def tpr_at_fpr(
    negatives: NDArray[np.float64],
    positives: NDArray[np.float64],
    fpr: float,
    confidence: float,
) -> tuple[float, tuple[float, float], float, tuple[float, float]]:
    """TPR and FPR (with Clopper-Pearson intervals) of the threshold set on half the negatives.

    The threshold is the ``1 - fpr`` quantile of the first half of ``negatives`` (strictly
    above it is "member"); the FPR is measured on the second half, the TPR on ``positives``.
    """
    half = len(negatives) // 2
    threshold = float(np.quantile(negatives[:half], 1.0 - fpr, method="higher"))
    test = negatives[half:]
    k_fp, k_tp = int((test > threshold).sum()), int((positives > threshold).sum())
    fp_ci = stats.binomtest(k_fp, len(test)).proportion_ci(confidence, method="exact")
    tp_ci = stats.binomtest(k_tp, len(positives)).proportion_ci(confidence, method="exact")
    return (
        k_tp / len(positives),
        (float(tp_ci.low), float(tp_ci.high)),
        k_fp / len(test),
        (float(fp_ci.low), float(fp_ci.high)),
    )


def _roc(negatives: NDArray[np.float64], positives: NDArray[np.float64]) -> tuple[Any, Any]:
    thresholds = np.unique(np.concatenate([negatives, positives]))[::-1]
    fprs = [float((negatives > t).mean()) for t in thresholds]
    tprs = [float((positives > t).mean()) for t in thresholds]
    return tuple([0.0, *fprs, 1.0]), tuple([0.0, *tprs, 1.0])


# ---------------------------------------------------------------------------- the game
def audit_data(cfg: AuditConfig) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` scaled records of the simulator's facility 0, and the canary record (1, 7), (1, 3).

    The canary is an operating point at the edge of the facility's data (every scaled feature
    at +2) labelled with gains far from any the model predicts (+5): its gradient is clipped
    in every tier at the round-0 model (checked when the game starts), the largest
    contribution one record can make.
    """
    from hierfedcea.sim import make_dataset, make_fleet
    from hierfedcea.sim.features import scale_features, scale_gains

    facility = make_fleet(30, "full", seed=cfg.seed)[0]
    days = max(0.25, cfg.num_examples / 1000.0 * 1.5)  # ~1000 records a day at 10 zones
    data = make_dataset(facility, days=days, seed=cfg.seed + 1)
    if len(data.X) < cfg.num_examples:
        raise ConfigError(f"the facility has {len(data.X)} records; asked for {cfg.num_examples}")
    rng = np.random.default_rng(cfg.seed)
    pick = rng.choice(len(data.X), cfg.num_examples, replace=False)
    X = torch.from_numpy(scale_features(data.X[pick]).astype(np.float32))
    Y = torch.from_numpy(scale_gains(data.Y[pick]).astype(np.float32))
    return X, Y, torch.full((1, 7), 2.0), torch.full((1, 3), 5.0)


@dataclass
class _Game:
    cfg: AuditConfig
    trainer: LocalTrainer
    theta0: dict[str, NDArray[np.float32]]
    X: torch.Tensor
    Y: torch.Tensor
    canary: tuple[torch.Tensor, torch.Tensor]
    direction: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        self.trainer.load(self.theta0)
        xc, yc = self.canary
        dp = self.trainer.dp
        if dp is not None:
            grads, _ = dp.per_sample(xc, yc, self.trainer.loss_fn)
            norms = (grads.square() @ dp.indicator).sqrt()[0]
            if bool((norms <= dp.clip).any()):
                raise ConfigError(
                    f"the canary must be clipped in every tier; its tier norms are "
                    f"{norms.tolist()} against C = {dp.clip.tolist()}"
                )
            g = (grads * dp.clip_factors(grads).index_select(1, dp.coord_group))[0]
            g = g / (dp.coord_std**2 + 1e-30) if dp.noisy else g  # the likelihood-ratio weights
        else:
            loss = self.trainer.loss_fn(self.trainer.model(xc), yc).sum()
            g = torch.cat([t.reshape(-1) for t in torch.autograd.grad(loss, self.trainer.params)])
        self.direction = (g / g.norm()).detach()

    def scores(self, member: bool, noise: str, seeds: Sequence[int]) -> NDArray[np.float64]:
        """The server's score of each trial's release (one per seed)."""
        cfg, trainer = self.cfg, self.trainer
        X = torch.cat([self.X, self.canary[0]]) if member else self.X
        Y = torch.cat([self.Y, self.canary[1]]) if member else self.Y
        q = cfg.sampling_rate
        divisor = q * cfg.num_examples  # B: the accountant's q and divisor in both worlds
        out = np.empty(len(seeds))
        for i, seed in enumerate(seeds):
            trainer.load(self.theta0)
            ref = trainer.reference(None)
            source = SecureRandom() if noise == "secret" else _torch_source(seed)
            for _ in range(cfg.local_steps):
                idx = poisson_indices(source, len(X), q)
                trainer.step(X.index_select(0, idx), Y.index_select(0, idx), source, divisor, ref)
            delta = trainer._flat(trainer.params) - ref
            if noise == "seed-known":
                # the server replays the draws with the public n (it does not know the world)
                delta = delta + cfg.lr * self._replayed_noise(seed, cfg.num_examples) / divisor
            out[i] = float(-(delta @ self.direction))
        return out

    def _replayed_noise(self, seed: int, num_records: int) -> torch.Tensor:
        """The server's replay of the facility's draws: the sum of every step's noise."""
        dp = self.trainer.dp
        assert dp is not None
        source, total = _torch_source(seed), torch.zeros(dp.dim)
        for _ in range(self.cfg.local_steps):
            poisson_indices(source, num_records, self.cfg.sampling_rate)  # same draws, in order
            total += source.normal(dp.dim) * dp.coord_std
        return total


def _torch_source(seed: int) -> TorchRandom:
    return TorchRandom(torch.Generator().manual_seed(seed))


def run_audit(cfg: AuditConfig | None = None) -> list[AuditRow]:
    """Play the game for every epsilon (secret and seed-known noise) and without DP."""
    cfg = cfg or AuditConfig()
    X, Y, xc, yc = audit_data(cfg)
    theta0 = state_arrays(PIDMLP(torch.Generator().manual_seed(cfg.seed)))
    settings: list[tuple[float | None, str]] = [
        (eps, noise) for eps in cfg.epsilons for noise in ("secret", "seed-known")
    ]
    settings.append((None, "none"))
    rows: list[AuditRow] = []
    for eps, noise in settings:
        plan = None
        if eps is not None:
            privacy = PrivacyConfig(
                delta=cfg.delta,
                target_epsilon_joint=eps,
                local_tier="frozen",
                reproducible_noise=noise == "seed-known",
            )
            plan = plan_privacy(
                privacy,
                PAPER_TIER_MAP,
                rounds=1,
                num_examples=cfg.num_examples,
                batch_size=cfg.batch_size,
                steps_per_round=cfg.local_steps,
            )
        trainer = LocalTrainer(
            PIDMLP(),
            PAPER_TIER_MAP,
            privacy=plan,
            batch_size=cfg.batch_size,
            lr=cfg.lr,
            prox_mu=0.0,
        )
        game = _Game(cfg, trainer, theta0, X, Y, (xc, yc))
        base = 1_000_003 * (1 + len(rows))
        negatives = game.scores(False, noise, range(base, base + cfg.trials))
        positives = game.scores(True, noise, range(base + cfg.trials, base + 2 * cfg.trials))
        tpr, tpr_ci, fpr, fpr_ci = tpr_at_fpr(negatives, positives, cfg.fpr, cfg.confidence)
        z = plan.noise.joint_noise_multiplier if plan is not None and plan.noise else None
        tight = (
            tradeoff_bound(z, cfg.sampling_rate, cfg.local_steps, fpr_ci[1])
            if z is not None
            else 1.0
        )
        rows.append(
            AuditRow(
                epsilon=eps,
                noise=noise,
                noise_multiplier=z,
                tpr=tpr,
                tpr_ci=tpr_ci,
                fpr=fpr,
                fpr_ci=fpr_ci,
                bound_eps_delta=eps_delta_bound(eps if eps else math.inf, cfg.delta, fpr_ci[1]),
                bound_tradeoff=tight,
                violates=tpr_ci[0] > tight,
                roc=_roc(negatives[len(negatives) // 2 :], positives),
            )
        )
    return rows
