"""Calibration: from epsilon targets to noise multipliers, before training.

:func:`plan_privacy` resolves a :class:`~hierfedcea.privacy.config.PrivacyConfig` for a
concrete run into a :class:`PrivacyPlan`: which tiers are noised, their clip norms, and their
noise multipliers, each either given explicitly or calibrated with
``dp_accounting.calibrate_dp_mechanism`` for the planned rounds:

* per-tier targets (default 8 global / 4 cluster at delta 1e-5, paper Table I): tier t's z_t
  is the smallest multiplier whose mechanism *alone* stays within epsilon_t.  The joint
  epsilon of the result is larger than every per-tier target (see
  :mod:`hierfedcea.privacy.accounting`); it is what the plan reports first;
* a joint target with a split: z_joint is calibrated so that the joint mechanism meets the
  target, then tier t gets ``z_t = z_joint / sqrt(w_t)`` with normalised shares w_t, so
  ``sum_t z_t^-2 = z_joint^-2`` and the joint epsilon is the target.

Calibrations are cached by their exact arguments.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import lru_cache

import dp_accounting
from dp_accounting.pld import pld_privacy_accountant
from dp_accounting.rdp import rdp_privacy_accountant

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.accounting import (
    PLD_DISCRETIZATION,
    RDP_ORDERS,
    PrivacySpend,
    account,
    dp_event,
    epsilon,
)
from hierfedcea.privacy.config import ACCOUNTANTS, PrivacyConfig, TierNoise
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.tiers import Tier, TierMap

__all__ = [
    "PrivacyPlan",
    "calibrate_noise_multiplier",
    "noised_tiers",
    "plan_privacy",
    "resolve_plan",
]

_TIER_FIELDS = {
    Tier.GLOBAL.value: ("clip_global", "noise_global", "target_epsilon_global", 0),
    Tier.CLUSTER.value: ("clip_cluster", "noise_cluster", "target_epsilon_cluster", 1),
    Tier.LOCAL.value: ("clip_local", "noise_local", "target_epsilon_local", 2),
}


def noised_tiers(config: PrivacyConfig, tiers_present: Iterable[str | Tier]) -> tuple[str, ...]:
    """Tiers that get clipped and noised under ``config``, in canonical order.

    ``"sample"``: the shared tiers present, plus the local tier if ``local_tier ==
    "noised"``.  ``"facility"``: the shared tiers present (the local tier is never released).
    ``"clip-only"``: the tiers ``"sample"`` would noise (clipped, with zero noise).
    ``"none"``: none.
    """
    present = {Tier.parse(t).value for t in tiers_present}
    if config.mode == "none":
        return ()
    wanted = [Tier.GLOBAL.value, Tier.CLUSTER.value]
    if config.per_example and config.local_tier == "noised":
        wanted.append(Tier.LOCAL.value)
    return tuple(t for t in wanted if t in present)


@lru_cache(maxsize=256)
def _calibrate(
    target: float, delta: float, segments: tuple[tuple[float, int], ...], accountant: str
) -> float:
    def fresh() -> dp_accounting.PrivacyAccountant:
        if accountant == "rdp":
            return rdp_privacy_accountant.RdpAccountant(orders=RDP_ORDERS)
        return pld_privacy_accountant.PLDAccountant(
            value_discretization_interval=PLD_DISCRETIZATION
        )

    bracket: dp_accounting.mechanism_calibration.BracketInterval
    if accountant == "rdp":
        bracket = dp_accounting.LowerEndpointAndGuess(1e-2, 1.0)
    else:
        # PLD evaluations are costly at small z: bracket with the RDP solution, an upper
        # bound (RDP epsilons are never below PLD ones), and halve down to a lower end.
        upper = _calibrate(target, delta, segments, "rdp")
        lower = upper / 2.0
        for _ in range(20):
            if epsilon(lower, segments, delta=delta, accountant="pld") > target:
                break
            lower /= 2.0
        bracket = dp_accounting.ExplicitBracketInterval(lower, upper)
    z = dp_accounting.calibrate_dp_mechanism(
        fresh, lambda z: dp_event(z, segments), target, delta, bracket_interval=bracket, tol=1e-5
    )
    if z is None:
        raise ConfigError(f"calibration did not converge for target epsilon {target!r}")
    return float(z)


def calibrate_noise_multiplier(
    target_epsilon: float,
    *,
    delta: float,
    sampling_rate: float,
    steps: int,
    accountant: str = "rdp",
) -> float:
    """Smallest noise multiplier z with epsilon(z) <= ``target_epsilon`` at ``delta``.

    Parameters
    ----------
    target_epsilon : float
        > 0.
    delta : float
        In (0, 1).
    sampling_rate : float
        Poisson rate q in (0, 1] of each step (1: plain Gaussian).
    steps : int
        Number of composed steps (>= 1).
    accountant : {"rdp", "pld"}
        dp-accounting accountant used by ``calibrate_dp_mechanism``.

    Returns
    -------
    float
        z within 1e-5 of the optimum, never below it (dp-accounting's contract).
    """
    if not (math.isfinite(target_epsilon) and target_epsilon > 0):
        raise ConfigError(f"target epsilon must be finite and > 0. Found {target_epsilon!r}")
    if not 0.0 < delta < 1.0:
        raise ConfigError(f"delta must be in (0, 1). Found {delta!r}")
    if not 0.0 < sampling_rate <= 1.0:
        raise ConfigError(f"sampling rate must be in (0, 1]. Found {sampling_rate!r}")
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 1:
        raise ConfigError(f"steps must be an int >= 1. Found {steps!r}")
    if accountant not in ("rdp", "pld"):
        raise ConfigError(f"accountant must be 'rdp' or 'pld'. Found {accountant!r}")
    return _calibrate(
        float(target_epsilon), float(delta), ((float(sampling_rate), steps),), accountant
    )


@dataclass(frozen=True)
class PrivacyPlan:
    """A privacy setting resolved for a run: noised tiers, C_t, z_t and the planned schedule.

    Parameters
    ----------
    config : PrivacyConfig
        The setting it was built from.
    noise : TierNoise or None
        Clip norms and noise multipliers of the noised tiers; None when nothing is noised.
    sampling_rate : float
        Planned rate per step: q = B / n (``"sample"``, ``"clip-only"``), 1.0 otherwise.
    steps_per_round : int
        Mechanism steps per round: the private steps a round takes (``"sample"``: E, or
        2E for Per-FedAvg), 1 (``"facility"``).
    rounds : int
        Planned rounds T.
    """

    config: PrivacyConfig
    noise: TierNoise | None
    sampling_rate: float
    steps_per_round: int
    rounds: int

    @property
    def mode(self) -> str:
        """The config's mode."""
        return self.config.mode

    @property
    def accounted(self) -> bool:
        """True if this plan's releases are accounted (``sample`` or ``facility`` with tiers)."""
        return self.noise is not None and self.config.accounted

    def new_ledger(self) -> PrivacyLedger:
        """An empty ledger for one facility under this plan."""
        if not self.accounted:
            raise ConfigError(f"nothing is accounted in mode {self.mode!r}")
        assert self.noise is not None
        return PrivacyLedger(self.mode, self.noise)

    def open_ledger(
        self,
        ledger: PrivacyLedger | None,
        *,
        server_round: int = 0,
        sampling_rate: float | None = None,
    ) -> PrivacyLedger:
        """Check a facility's ledger before a round (a new one if None); count missed rounds.

        A facility takes part in every round of its job from its first one on (full
        participation), so a ledger whose last round is more than one behind ``server_round``
        lost the record of a release (e.g. a lost ``context.state`` update) or missed a
        message; either way the missing rounds are counted as releases
        (:meth:`close_gaps`), which can only overstate epsilon.

        Parameters
        ----------
        ledger : PrivacyLedger or None
            The facility's ledger so far.
        server_round : int
            The round about to be trained (0: unknown, no gap check).
        sampling_rate : float, optional
            This round's sampling rate q; missed rounds are counted at the larger of q and
            the planned rate.

        Raises
        ------
        ConfigError
            If it belongs to another plan or is closed (the facility made its last release).
        """
        if ledger is None:
            return self.new_ledger()
        if ledger.mode != self.mode or ledger.noise != self.noise:
            raise ConfigError(
                f"ledger ({ledger.mode}, {ledger.noise}) does not match the privacy plan "
                f"({self.mode}, {self.noise})"
            )
        if ledger.closed:
            raise ConfigError(
                "this facility's ledger is closed: its local tier was trained after its last "
                "release, so it may not release again"
            )
        return self.close_gaps(ledger, through_round=server_round - 1, sampling_rate=sampling_rate)

    def close_gaps(
        self, ledger: PrivacyLedger, *, through_round: int, sampling_rate: float | None = None
    ) -> PrivacyLedger:
        """Count every round after the ledger's last one up to ``through_round`` as released.

        Conservative accounting of a gap in the facility's own round sequence: each missing
        round is counted as a full round (``steps_per_round`` mechanisms at the larger of
        ``sampling_rate`` and the planned rate; epsilon grows with both).  A ledger with no
        round yet, or no known last round, has no gap.
        """
        missing = through_round - ledger.last_round
        if ledger.rounds == 0 or ledger.last_round <= 0 or missing <= 0:
            return ledger
        rate = max(self.sampling_rate, sampling_rate or 0.0)
        return ledger.record_missed(
            rate, missing * self.steps_per_round, rounds=missing, server_round=through_round
        )

    def record_round(
        self, ledger: PrivacyLedger, *, sampling_rate: float, steps: int, server_round: int = 0
    ) -> PrivacyLedger:
        """The ledger after one release.

        ``"sample"``: ``steps`` DP-SGD steps at ``sampling_rate``; ``"facility"``: one
        Gaussian mechanism (the round's clipped, noised update).
        """
        if self.mode == "sample":
            return ledger.record(sampling_rate, steps, server_round=server_round)
        return ledger.record(1.0, 1, server_round=server_round)

    def spend(
        self, ledger: PrivacyLedger, accountants: Sequence[str] = ACCOUNTANTS
    ) -> PrivacySpend:
        """Epsilons over ``ledger`` at the plan's delta (and sampling-rate grid)."""
        cfg = self.config
        return account(
            ledger,
            delta=cfg.delta,
            accountants=accountants,
            sampling_rate_grid=cfg.sampling_rate_grid,
        )

    def planned_spend(self, rounds: int | None = None) -> PrivacySpend:
        """Epsilons after ``rounds`` (default: all planned rounds) at the planned rate."""
        ledger = self.new_ledger()
        for _ in range(self.rounds if rounds is None else rounds):
            ledger = ledger.record(self.sampling_rate, self.steps_per_round)
        return self.spend(ledger)


def plan_privacy(
    config: PrivacyConfig,
    tiers: TierMap | Iterable[str | Tier],
    *,
    rounds: int,
    num_examples: int | None = None,
    batch_size: int = 64,
    steps_per_round: int = 5,
    num_facilities: int | None = None,
) -> PrivacyPlan:
    """Resolve ``config`` for a run: calibrate every noise multiplier left ``None``.

    Parameters
    ----------
    config : PrivacyConfig
        The privacy setting.
    tiers : TierMap or iterable of tier names
        The tiers the model has (a map's ``tiers_present``).
    rounds : int
        Planned rounds T (>= 1).
    num_examples : int, optional
        Records n of a facility (``"sample"``: required; q = min(1, B / n); delta < 1/n is
        checked).  Calibrate with the smallest facility for a fleet-wide plan.
    batch_size : int
        Expected batch size B (Poisson sampling).
    steps_per_round : int
        Private steps per round (``"sample"``): E, or what the method really takes (2E for
        Per-FedAvg's two gradient steps per local step).
    num_facilities : int, optional
        ``"facility"``: if given, delta < 1 / num_facilities is checked.
    """
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 1:
        raise ConfigError(f"rounds must be an int >= 1. Found {rounds!r}")
    if isinstance(steps_per_round, bool) or not isinstance(steps_per_round, int):
        raise ConfigError(f"steps_per_round must be an int. Found {steps_per_round!r}")
    if steps_per_round < 1:
        raise ConfigError(f"steps_per_round must be >= 1. Found {steps_per_round!r}")
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ConfigError(f"batch_size must be an int >= 1. Found {batch_size!r}")
    present = tiers.tiers_present if isinstance(tiers, TierMap) else tiers
    names = noised_tiers(config, present)
    if config.mode == "none" or not names:
        return PrivacyPlan(config, None, 1.0, steps_per_round, rounds)
    if config.mode == "clip-only":  # clipped, not noised, not accounted
        clip_fields = [_TIER_FIELDS[t][0] for t in names]
        noise = TierNoise(
            names, tuple(getattr(config, f) for f in clip_fields), (0.0,) * len(names)
        )
        rate = min(1.0, batch_size / num_examples) if num_examples else 1.0
        return PrivacyPlan(config, noise, rate, steps_per_round, rounds)
    if config.mode == "sample":
        if num_examples is None:
            raise ConfigError("sample-level DP needs num_examples (n) to set q = B / n")
        config.check_delta(num_examples)
        rate, steps = min(1.0, batch_size / num_examples), steps_per_round
    else:
        if num_facilities is not None:
            config.check_delta(num_facilities)
        rate, steps = 1.0, 1
    total = rounds * steps

    def cal(target: float) -> float:
        return calibrate_noise_multiplier(
            target,
            delta=config.delta,
            sampling_rate=rate,
            steps=total,
            accountant=config.accountant,
        )

    fields = [_TIER_FIELDS[t] for t in names]
    clips = tuple(float(getattr(config, f[0])) for f in fields)
    if config.target_epsilon_joint is not None:
        shares = [config.joint_split[f[3]] for f in fields]
        if any(w <= 0 for w in shares):
            raise ConfigError(
                f"joint_split must give every noised tier {names} a share > 0. "
                f"Found {config.joint_split!r}"
            )
        z_joint = cal(config.target_epsilon_joint)
        total_share = sum(shares)
        zs = tuple(z_joint / math.sqrt(w / total_share) for w in shares)
    else:
        zs = tuple(
            float(z) if (z := getattr(config, f[1])) is not None else cal(getattr(config, f[2]))
            for f in fields
        )
    return PrivacyPlan(config, TierNoise(names, clips, zs), rate, steps, rounds)


def resolve_plan(
    privacy: PrivacyPlan | PrivacyConfig | None, tier_map: TierMap
) -> PrivacyPlan | None:
    """Accept a plan, or a config whose noise multipliers need no calibration.

    Raises
    ------
    ConfigError
        If ``privacy`` is a config with a noise multiplier to calibrate: calibration needs
        the planned rounds (use :func:`hierfedcea.privacy.plan_privacy`).
    """
    if privacy is None or isinstance(privacy, PrivacyPlan):
        return privacy
    if not isinstance(privacy, PrivacyConfig):
        raise ConfigError(
            f"privacy must be a PrivacyPlan, PrivacyConfig or None. Found {privacy!r}"
        )
    names = noised_tiers(privacy, tier_map.tiers_present)
    if privacy.mode in ("none", "clip-only") or not names:
        return plan_privacy(privacy, names, rounds=1)
    fields = {"global": "noise_global", "cluster": "noise_cluster", "local": "noise_local"}
    zs = [getattr(privacy, fields[t]) for t in names]
    if privacy.target_epsilon_joint is not None or any(z is None for z in zs):
        raise ConfigError(
            "this privacy config has noise multipliers to calibrate from epsilon targets; "
            "build a plan first with hierfedcea.privacy.plan_privacy(config, tier_map, "
            f"rounds=..., num_examples=...). Noised tiers {names}: noise multipliers {zs}"
        )
    clips = {"global": privacy.clip_global, "cluster": privacy.clip_cluster}
    clips["local"] = privacy.clip_local
    noise = TierNoise(names, tuple(clips[t] for t in names), tuple(float(z) for z in zs))
    return PrivacyPlan(privacy, noise, 1.0, 1, 1)
