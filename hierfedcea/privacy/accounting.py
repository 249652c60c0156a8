"""Privacy accounting with dp-accounting: each tier's epsilon and the joint epsilon, RDP and PLD.

What is accounted
-----------------
``"sample"`` mode (DP-SGD)
    every local step is a Poisson-subsampled Gaussian mechanism at rate ``q = B / n`` on the
    facility's records; a round of E steps is E such steps.
``"facility"`` mode (Algorithm 1 lines 11-12)
    every round a facility takes part in is one Gaussian mechanism on its clipped update.
    No amplification by sampling facilities is claimed: the server, who would do the
    sampling, sees who takes part.

Per tier and joint
------------------
*Tier t alone* is the mechanism with that tier's multiplier z_t: it is what the tier's noise
would give if nothing else were released.  It is **not** a guarantee: all tiers are computed
from the same batch (and each tier's gradient depends on the others' values), so what a
facility releases is one mechanism.  Each tier's per-example contribution is clipped to C_t
and noised with std z_t C_t; scaling tier t's block by 1 / (z_t C_t) makes the noise N(0, I)
and the per-example shift's norm at most ``sqrt(sum_t z_t^-2)``.  The release is therefore
exactly one Gaussian mechanism (Poisson-subsampled on the shared batch) of multiplier::

    z_joint = (sum_t z_t^-2)^-1/2

(the tiers' Gaussians composed; with subsampling the shared batch makes it a single
subsampled Gaussian, not a composition of independently subsampled ones.  The worst case
of a multivariate subsampled Gaussian is one-dimensional along the shift: Mironov, Talwar &
Zhang 2019, "Renyi DP of the Sampled Gaussian Mechanism", sec. 3; for Opacus's per-layer
clipping with one noise std this is McMahan et al. 2018, "A General Approach to Adding
Differential Privacy to Iterative Training Procedures").  The joint epsilon is the
guarantee and is listed first everywhere.

Cost
----
Called every round by every client, so the work is cached by exact arguments: the per-step
RDP vector per ``(q, z)`` (:mod:`hierfedcea.privacy.rdp_steps`: in the process and on the
node's disk, shared by every worker), the RDP of a ledger's closed segments (so a round adds
one vector; an RDP epsilon then costs ~0.2 ms), the one-step and the latest
composed PLD per ``(q, z)`` (a new round adds one convolution, 3-25 ms per mechanism on
this project's settings) and every final epsilon.
The PLD uses a value discretisation of 1e-3 (dp-accounting's default is 1e-4): pessimistic
discretisation keeps it an upper bound, and it differs from 1e-4 by < 0.1 % on this
project's settings at a tenth of the cost.  Plain Gaussian compositions (q = 1) use the
exact analytic epsilon (``dp_accounting.get_epsilon_gaussian``, Balle & Wang 2018) of
``z / sqrt(steps)``.  ``sampling_rate_grid`` rounds q *up* to a geometric grid so that
facilities of similar size share cache entries; epsilon grows with q, so this only
overstates.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import dp_accounting
import numpy as np
from dp_accounting.pld import privacy_loss_distribution as pld_lib
from dp_accounting.rdp import rdp_privacy_accountant as rdp_lib

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import ACCOUNTANTS
from hierfedcea.privacy.ledger import PrivacyLedger, Segments, check_segments
from hierfedcea.privacy.rdp_steps import RDP_ORDERS, dp_event, rdp_of, rdp_step

__all__ = [
    "JOINT",
    "PLD_DISCRETIZATION",
    "RDP_ORDERS",
    "Epsilon",
    "PrivacySpend",
    "account",
    "account_composed",
    "dp_event",
    "epsilon",
    "privacy_profile",
    "round_sampling_rate",
]

#: Name of the joint mechanism in reports.
JOINT = "joint"
#: PLD value discretisation interval (see the module docstring).
PLD_DISCRETIZATION = 1e-3


def round_sampling_rate(rate: float, grid: float) -> float:
    """Round ``rate`` up to the geometric grid ``(1 + grid)^k`` (``grid == 0``: unchanged)."""
    if grid == 0.0 or rate >= 1.0:
        return rate
    k = math.ceil(math.log(rate) / math.log1p(grid) - 1e-12)
    return min(1.0, (1.0 + grid) ** k)


# ---------------------------------------------------------------------------- cached cores
@lru_cache(maxsize=64)
def _pld_step(q: float, z: float) -> pld_lib.PrivacyLossDistribution:
    return pld_lib.from_gaussian_mechanism(
        z, sampling_prob=q, value_discretization_interval=PLD_DISCRETIZATION
    )


@lru_cache(maxsize=64)
def _pld_self_composed(q: float, z: float, steps: int) -> pld_lib.PrivacyLossDistribution:
    return _pld_step(q, z).self_compose(steps)


#: Latest composed PLD per (q, z): a round's PLD extends the previous round's by one
#: convolution (dp-accounting's composition is exact on the shared grid, so this equals the
#: direct self-composition to ~1e-9 relative).
_PLD_CHAIN: dict[tuple[float, float], tuple[int, pld_lib.PrivacyLossDistribution]] = {}
_PLD_CHAIN_SIZE = 256


def _pld_composed(q: float, z: float, steps: int) -> pld_lib.PrivacyLossDistribution:
    if q == 1.0:  # composition of Gaussians is the Gaussian of z / sqrt(steps)
        return pld_lib.from_gaussian_mechanism(
            z / math.sqrt(steps), value_discretization_interval=PLD_DISCRETIZATION
        )
    key = (q, z)
    hit = _PLD_CHAIN.get(key)
    if hit is not None and hit[0] == steps:
        return hit[1]
    if hit is not None and hit[0] < steps:
        pld = hit[1].compose(_pld_self_composed(q, z, steps - hit[0]))
    else:
        pld = _pld_self_composed(q, z, steps)
    _PLD_CHAIN.pop(key, None)
    if len(_PLD_CHAIN) >= _PLD_CHAIN_SIZE:
        _PLD_CHAIN.pop(next(iter(_PLD_CHAIN)))
    _PLD_CHAIN[key] = (steps, pld)
    return pld


@lru_cache(maxsize=4096)
def _epsilon(z: float, segments: Segments, delta: float, accountant: str) -> float:
    if not segments:
        return 0.0
    if z == 0.0:
        return math.inf
    if accountant == "rdp":
        return float(rdp_lib.compute_epsilon(RDP_ORDERS, rdp_of(z, segments), delta)[0])
    if all(q == 1.0 for q, _ in segments):
        total = sum(steps for _, steps in segments)
        return float(dp_accounting.get_epsilon_gaussian(z / math.sqrt(total), delta))
    pld = _pld_composed(segments[0][0], z, segments[0][1])
    for q, steps in segments[1:]:
        pld = pld.compose(_pld_composed(q, z, steps))
    return float(pld.get_epsilon_for_delta(delta))


def epsilon(
    noise_multiplier: float,
    segments: Iterable[tuple[float, int]],
    *,
    delta: float,
    accountant: str = "rdp",
) -> float:
    """Epsilon at ``delta`` of a Gaussian mechanism of multiplier z run over ``segments``.

    Parameters
    ----------
    noise_multiplier : float
        z >= 0 (noise std / sensitivity); 0 gives infinity.
    segments : iterable of (float, int)
        ``(sampling rate q in (0, 1], steps)``: each step is the q-Poisson-subsampled
        Gaussian (q = 1: the plain Gaussian).
    delta : float
        In (0, 1).
    accountant : {"rdp", "pld"}
        dp-accounting's Renyi-DP or privacy-loss-distribution accounting.
    """
    if accountant not in ACCOUNTANTS:
        raise ConfigError(f"accountant must be one of {ACCOUNTANTS}. Found {accountant!r}")
    if not 0.0 < delta < 1.0:
        raise ConfigError(f"delta must be in (0, 1). Found {delta!r}")
    if not (math.isfinite(noise_multiplier) and noise_multiplier >= 0):
        raise ConfigError(f"noise multiplier must be finite and >= 0. Found {noise_multiplier!r}")
    return _epsilon(float(noise_multiplier), check_segments(segments), float(delta), accountant)


@lru_cache(maxsize=1024)
def _epsilon_composed(
    mechanisms: tuple[tuple[float, Segments], ...], delta: float, accountant: str
) -> float:
    mechanisms = tuple((z, segs) for z, segs in mechanisms if segs)
    if len(mechanisms) <= 1:
        return _epsilon(*(mechanisms[0] if mechanisms else (1.0, ())), delta, accountant)
    if any(z == 0.0 for z, _ in mechanisms):
        return math.inf
    if accountant == "rdp":
        rdp = np.zeros(len(RDP_ORDERS))
        for z, segs in mechanisms:
            for q, steps in segs:
                rdp = rdp + steps * rdp_step(q, z)
        return float(rdp_lib.compute_epsilon(RDP_ORDERS, rdp, delta)[0])
    plds = [_pld_composed(q, z, steps) for z, segs in mechanisms for q, steps in segs]
    pld = plds[0]
    for other in plds[1:]:
        pld = pld.compose(other)
    return float(pld.get_epsilon_for_delta(delta))


def account_composed(
    ledgers: Sequence[PrivacyLedger],
    *,
    delta: float,
    accountants: Sequence[str] = ACCOUNTANTS,
    sampling_rate_grid: float = 0.0,
) -> dict[str, float]:
    """Epsilon of the composition of several ledgers' joint mechanisms: ``{accountant: eps}``.

    What one facility has spent over several jobs that trained on the same data (e.g. the
    multiplexed jobs of one run): the joint mechanism of each ledger (its z_joint over its
    segments), composed with dp-accounting (RDP: sum of the RDP curves; PLD: convolution).

    Raises
    ------
    ConfigError
        If the ledgers protect different units (``"sample"`` and ``"facility"``).
    """
    modes = {ledger.mode for ledger in ledgers}
    if len(modes) > 1:
        raise ConfigError(
            f"ledgers of different privacy units cannot be composed. Found modes {sorted(modes)}"
        )
    unknown = [a for a in accountants if a not in ACCOUNTANTS]
    if unknown:
        raise ConfigError(f"accountants must be among {ACCOUNTANTS}. Found {unknown!r}")
    if not 0.0 < delta < 1.0:
        raise ConfigError(f"delta must be in (0, 1). Found {delta!r}")
    mechanisms = tuple(
        (
            float(ledger.noise.joint_noise_multiplier),
            tuple((round_sampling_rate(q, sampling_rate_grid), s) for q, s in ledger.segments),
        )
        for ledger in ledgers
    )
    return {a: _epsilon_composed(mechanisms, float(delta), a) for a in accountants}


def privacy_profile(
    noise_multiplier: float,
    sampling_rate: float,
    steps: int,
    epsilons: Sequence[float] | np.ndarray,
) -> np.ndarray:
    """delta(epsilon) of ``steps`` q-subsampled Gaussian steps of multiplier z (PLD, pessimistic).

    Every (epsilon, delta(epsilon)) pair holds for the mechanism; together they are its
    hypothesis-testing trade-off (f-DP), e.g. the bound on a membership test's power.
    """
    if not (math.isfinite(noise_multiplier) and noise_multiplier > 0):
        raise ConfigError(f"noise multiplier must be finite and > 0. Found {noise_multiplier!r}")
    check_segments([(sampling_rate, steps)])
    pld = _pld_composed(float(sampling_rate), float(noise_multiplier), int(steps))
    return np.asarray(pld.get_delta_for_epsilon(np.asarray(epsilons, dtype=float)), dtype=float)


# ---------------------------------------------------------------------------- reports
@dataclass(frozen=True)
class Epsilon:
    """Epsilon of one mechanism at the report's delta, by accountant (None: not computed)."""

    noise_multiplier: float
    rdp: float | None
    pld: float | None

    def best(self) -> float:
        """The tightest computed bound (both are valid upper bounds)."""
        values = [v for v in (self.rdp, self.pld) if v is not None]
        return min(values) if values else math.nan


@dataclass(frozen=True)
class PrivacySpend:
    """Epsilons of everything a facility released: the joint mechanism first, then each tier.

    Parameters
    ----------
    mode : str
        ``"sample"`` or ``"facility"``.
    delta : float
        The delta every epsilon is at.
    rounds, steps : int
        Releases and mechanism invocations accounted.
    joint : Epsilon
        The joint mechanism (z_joint): **the guarantee**.
    tiers : tuple of (str, Epsilon)
        Each tier's noise alone (not a guarantee by itself).
    """

    mode: str
    delta: float
    rounds: int
    steps: int
    joint: Epsilon
    tiers: tuple[tuple[str, Epsilon], ...]

    def rows(self) -> list[tuple[str, Epsilon]]:
        """``[("joint", ...), (tier, ...), ...]``: the joint mechanism first."""
        return [(JOINT, self.joint), *self.tiers]

    def as_metrics(self) -> dict[str, float]:
        """Flat ``{"epsilon-joint-rdp": ..., "epsilon-global-pld": ..., ...}``, joint first."""
        out: dict[str, float] = {}
        for name, eps in self.rows():
            for acc in ACCOUNTANTS:
                value = getattr(eps, acc)
                if value is not None:
                    out[f"epsilon-{name}-{acc}"] = float(value)
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form, joint first."""
        return {
            "mode": self.mode,
            "delta": self.delta,
            "rounds": self.rounds,
            "steps": self.steps,
            "epsilon": {
                name: {"noise_multiplier": e.noise_multiplier, "rdp": e.rdp, "pld": e.pld}
                for name, e in self.rows()
            },
        }

    def summary(self) -> str:
        """One line, joint first, e.g. for a progress log."""

        def fmt(e: Epsilon) -> str:
            parts = [f"{v:.3g} ({a})" for a in ACCOUNTANTS if (v := getattr(e, a)) is not None]
            return " / ".join(parts)

        tiers = "; ".join(f"{name} {fmt(e)}" for name, e in self.tiers)
        return f"eps joint {fmt(self.joint)} at delta={self.delta:g}; alone: {tiers}"


def account(
    ledger: PrivacyLedger,
    *,
    delta: float,
    accountants: Sequence[str] = ACCOUNTANTS,
    sampling_rate_grid: float = 0.0,
) -> PrivacySpend:
    """Epsilon of each noised tier alone and of the joint mechanism over ``ledger``.

    Parameters
    ----------
    ledger : PrivacyLedger
        The facility's releases so far.
    delta : float
        Target delta in (0, 1).
    accountants : sequence of {"rdp", "pld"}
        Which accountants to run (default both).
    sampling_rate_grid : float
        Round sampling rates up to this relative grid before accounting (0: exact).
    """
    unknown = [a for a in accountants if a not in ACCOUNTANTS]
    if unknown:
        raise ConfigError(f"accountants must be among {ACCOUNTANTS}. Found {unknown!r}")
    segments = tuple((round_sampling_rate(q, sampling_rate_grid), s) for q, s in ledger.segments)

    def eps(z: float) -> Epsilon:
        values = {a: epsilon(z, segments, delta=delta, accountant=a) for a in accountants}
        return Epsilon(z, values.get("rdp"), values.get("pld"))

    noise = ledger.noise
    return PrivacySpend(
        mode=ledger.mode,
        delta=float(delta),
        rounds=ledger.rounds,
        steps=ledger.steps,
        joint=eps(noise.joint_noise_multiplier),
        tiers=tuple((t, eps(z)) for t, z in zip(noise.tiers, noise.noise_multipliers, strict=True)),
    )
