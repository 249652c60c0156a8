"""The sections of a run's configuration: frozen dataclasses validated on construction."""

from __future__ import annotations

from dataclasses import dataclass

from hierfedcea.core.attacks import AttackConfig as CoreAttack
from hierfedcea.core.bounds import InfluenceBounds
from hierfedcea.core.params import HierFedCEAParams
from hierfedcea.errors import ConfigError

__all__ = [
    "FEDERATED_STRATEGIES",
    "NON_FEDERATED_METHODS",
    "AttackConfig",
    "ColdStartConfig",
    "EngineConfig",
    "EvalConfig",
    "FleetConfig",
    "StrategyConfig",
    "TrainingConfig",
    "require",
]

FEDERATED_STRATEGIES: tuple[str, ...] = (
    "hierfedcea",
    "fedavg",
    "fedprox",
    "scaffold",
    "perfedavg",
    "fedper",
    "local",
    "krum",
    "fedmedian",
    "fedtrimmedavg",
)
#: Baselines that are not federated (pooled data); run in-process.
NON_FEDERATED_METHODS: tuple[str, ...] = ("centralized", "current-tl")

_HETEROGENEITY = ("iid", "low", "med", "high", "full")
_TIER_MAPS = ("paper", "flat", "fedper")


def require(ok: bool, message: str) -> None:
    """Raise :class:`ConfigError` with ``message`` unless ``ok``."""
    if not ok:
        raise ConfigError(message)


@dataclass(frozen=True)
class FleetConfig:
    """The simulated fleet and each facility's local dataset.

    Parameters
    ----------
    num_facilities : int
        Facilities in the fleet (one Flower SuperNode each).
    heterogeneity : str
        ``iid``, ``low``, ``med``, ``high`` or ``full`` (paper Fig. 2).
    data_days : float
        Length of each facility's local data window, days (paper: 10).
    val_fraction : float
        Time-ordered share of the window held out for validation.
    """

    num_facilities: int = 30
    heterogeneity: str = "full"
    data_days: float = 10.0
    val_fraction: float = 0.2

    def __post_init__(self) -> None:
        require(
            isinstance(self.num_facilities, int) and self.num_facilities >= 1,
            f"num_facilities must be a positive int. Found {self.num_facilities!r}",
        )
        require(
            self.heterogeneity in _HETEROGENEITY,
            f"heterogeneity must be one of {_HETEROGENEITY}. Found {self.heterogeneity!r}",
        )
        require(self.data_days > 0, f"data_days must be > 0. Found {self.data_days!r}")
        require(
            0.0 <= self.val_fraction < 1.0,
            f"val_fraction must be in [0, 1). Found {self.val_fraction!r}",
        )


@dataclass(frozen=True)
class TrainingConfig:
    """Local training at each facility (paper section VII-B).

    Parameters
    ----------
    local_steps : int
        E, minibatch steps per round (Algorithm 1 loops E minibatch steps).
    batch_size : int
        B, expected minibatch size (Poisson sampling under DP-SGD).
    lr : float
        eta, SGD learning rate.
    prox_mu : float
        mu, weight of the proximal term mu/2 ||theta - theta^(t)||^2 (FedProx; HierFedCEA).
    """

    local_steps: int = 5
    batch_size: int = 64
    lr: float = 0.01
    prox_mu: float = 0.01

    def __post_init__(self) -> None:
        require(self.local_steps >= 1, f"local_steps must be >= 1. Found {self.local_steps!r}")
        require(self.batch_size >= 1, f"batch_size must be >= 1. Found {self.batch_size!r}")
        require(self.lr > 0, f"lr must be > 0. Found {self.lr!r}")
        require(self.prox_mu >= 0, f"prox_mu must be >= 0. Found {self.prox_mu!r}")


@dataclass(frozen=True)
class StrategyConfig:
    """Which strategy aggregates, and its parameters.

    Parameters
    ----------
    name : str
        One of :data:`FEDERATED_STRATEGIES` or :data:`NON_FEDERATED_METHODS`.
    tau : float
        Cluster-refinement gain threshold, in [0, 1] (paper: 0.15).
    min_cluster_size : int
        A facility moves only into a cluster with at least this many members (paper: 3).
    refine_every : int
        Refinement cadence in rounds (paper: 10).
    t_warm : int
        No refinement before this round (paper: 20).
    t_warm_steps : int
        A facility first seen mid-run contributes after this many local steps.
    trust : bool
        Trust-weight tier 1 by max(0, cos(update, g_ref)) (False: plain n_k weights).
    trust_normalize : bool
        With trust on, rescale each tier-1 update to the norm of g_ref first (FLTrust's
        magnitude normalisation; not in the paper, off by default).
    refine : bool
        Refine clusters by gradient similarity (False: crop-family clusters only).
    tier_map : str
        ``paper`` (18/17/1), ``flat`` (everything global) or ``fedper`` (output layer local).
    trim_beta : float
        Fraction trimmed at each end by ``fedtrimmedavg``.
    krum_byzantine : int
        Number of Byzantine facilities Krum tolerates.
    refinement : str
        ``paper`` (Algorithm 1: one round's tier-2 updates) or ``smoothed`` (ours, not the
        paper's: similarities averaged since the last refinement, hysteresis, handoff).
    hysteresis : float
        ``smoothed``: a mover needs a gain above ``tau + hysteresis`` to move again.
    handoff_steps : int
        ``smoothed``: local-tier steps a mover takes to re-fit its local tier to the new
        cluster model before its first round there (0: none).
    """

    name: str = "hierfedcea"
    tau: float = 0.15
    min_cluster_size: int = 3
    refine_every: int = 10
    t_warm: int = 20
    t_warm_steps: int = 20
    trust: bool = True
    trust_normalize: bool = False
    refine: bool = True
    tier_map: str = "paper"
    trim_beta: float = 0.2
    krum_byzantine: int = 3
    refinement: str = "paper"
    hysteresis: float = 0.1
    handoff_steps: int = 20

    def hierfedcea_params(
        self, proximal_mu: float, bounds: InfluenceBounds | None = None
    ) -> HierFedCEAParams:
        """The core's parameters of a HierFedCEA round (validated there)."""
        return HierFedCEAParams(
            bounds=bounds or InfluenceBounds(),
            tau=self.tau,
            min_cluster_size=self.min_cluster_size,
            refine_every=self.refine_every,
            t_warm=self.t_warm,
            t_warm_steps=self.t_warm_steps,
            trust=self.trust,
            trust_normalize=self.trust_normalize,
            refine=self.refine,
            proximal_mu=proximal_mu,
            refinement=self.refinement,
            hysteresis=self.hysteresis,
        )

    def __post_init__(self) -> None:
        known = FEDERATED_STRATEGIES + NON_FEDERATED_METHODS
        require(self.name in known, f"strategy must be one of {known}. Found {self.name!r}")
        self.hierfedcea_params(0.0)  # the core validates tau, sizes, cadence and warm-up
        require(
            self.tier_map in _TIER_MAPS,
            f"tier_map must be one of {_TIER_MAPS}. Found {self.tier_map!r}",
        )
        require(
            0.0 <= self.trim_beta < 0.5, f"trim_beta must be in [0, 0.5). Found {self.trim_beta!r}"
        )
        require(
            self.krum_byzantine >= 0, f"krum_byzantine must be >= 0. Found {self.krum_byzantine!r}"
        )
        require(
            isinstance(self.handoff_steps, int) and self.handoff_steps >= 0,
            f"handoff_steps must be an int >= 0. Found {self.handoff_steps!r}",
        )


@dataclass(frozen=True)
class EvalConfig:
    """Closed-loop evaluation of the deployed controllers.

    Parameters
    ----------
    round_hours : float
        Simulated hours of the short closed-loop evaluation each facility runs every round
        (a progress signal, 10-s steps, every zone; default 2 h, so that it costs about a
        tenth of a facility's round; the experiments' profiles set 6 h). 0: none.
    round_start_day : int
        Day (from the facility's season start) at which the per-round evaluation begins.
    final_days : float
        Simulated days of the final evaluation (paper: 180).
    final_start_day : int
        Day at which the final evaluation begins.
    """

    round_hours: float = 2.0
    round_start_day: int = 10
    final_days: float = 180.0
    final_start_day: int = 10

    def __post_init__(self) -> None:
        require(self.round_hours >= 0, f"round_hours must be >= 0. Found {self.round_hours!r}")
        require(self.final_days >= 0, f"final_days must be >= 0. Found {self.final_days!r}")
        require(
            self.round_start_day >= 0 and self.final_start_day >= 0,
            f"start days must be >= 0. Found {self.round_start_day!r}, {self.final_start_day!r}",
        )


@dataclass(frozen=True)
class ColdStartConfig:
    """A facility that joins mid-run (paper section IV-E, cold-start experiment).

    Parameters
    ----------
    facility : int
        Index of the late facility in the fleet; -1: nobody joins late.
    join_round : int
        First round the facility takes part in (it receives no message before).
    days_per_round : float
        Days between rounds; the newcomer's local data grows by this much each round
        (it has ``days_per_round`` days of data in its first round, at most ``data-days``).
    """

    facility: int = -1
    join_round: int = 1
    days_per_round: float = 1.0

    def __post_init__(self) -> None:
        require(self.facility >= -1, f"coldstart facility must be >= -1. Found {self.facility!r}")
        require(self.join_round >= 1, f"join_round must be >= 1. Found {self.join_round!r}")
        require(
            self.days_per_round > 0, f"days_per_round must be > 0. Found {self.days_per_round!r}"
        )

    def data_days(self, server_round: int, window: float) -> float:
        """Days of data the newcomer has in ``server_round`` (capped at the ``window``)."""
        return min(window, (server_round - self.join_round + 1) * self.days_per_round)


@dataclass(frozen=True)
class AttackConfig:
    """Byzantine facilities (robustness experiments).

    Parameters
    ----------
    kind : str
        ``none``, ``sign-flip``, ``scale``, ``gaussian`` or ``garbage``
        (:data:`hierfedcea.core.ATTACKS`).
    fraction : float
        Share of facilities that attack, in [0, 1); which ones is drawn from the seed.
    factor : float
        Multiplier of the ``scale`` attack; largest magnitude of ``garbage``.
    std : float
        Standard deviation of the ``gaussian`` attack, in parameter units.
    tiers : str
        Which shared tiers the attackers corrupt: ``shared`` (all they send), ``global``
        (tier 1 only) or ``cluster`` (tier 2 only) (:data:`hierfedcea.core.ATTACK_TIERS`).
    num_examples_factor : float
        Attackers multiply the ``num-examples`` they report by this (> 0; 1: the truth).
    start_round : int
        First round in which the attackers attack (honest before), >= 1.
    """

    kind: str = "none"
    fraction: float = 0.0
    factor: float = 10.0
    std: float = 1.0
    tiers: str = "shared"
    num_examples_factor: float = 1.0
    start_round: int = 1

    def __post_init__(self) -> None:
        self.core()  # the core validates kind, factor and std
        require(
            self.num_examples_factor > 0,
            f"num_examples_factor must be > 0. Found {self.num_examples_factor!r}",
        )
        require(self.start_round >= 1, f"start_round must be >= 1. Found {self.start_round!r}")
        require(
            0.0 <= self.fraction < 1.0,
            f"attack fraction must be in [0, 1). Found {self.fraction!r}",
        )

    def core(self) -> CoreAttack:
        """The core's description of the corruption."""
        return CoreAttack(kind=self.kind, factor=self.factor, std=self.std, tiers=self.tiers)


@dataclass(frozen=True)
class EngineConfig:
    """Flower engine knobs (DESIGN section 9) and fault handling.

    Parameters
    ----------
    pull_interval : float
        Seconds between the ServerApp's polls for replies (Flower default 0.1).
    round_timeout : float
        Seconds without any reply after which a round (or the final evaluation) goes on
        without the missing ones; every reply restarts the wait, so a long batch is not cut.
    first_reply_timeout : float
        The same wait while some facility has not replied at all yet in this run: its first
        message pays the cold start (a worker process starting, caches being filled), so
        ``round_timeout`` does not count it.
    drain_timeout : float
        Before a round's messages go out, seconds to wait for late replies of earlier
        rounds (recorded as late, never aggregated): a facility still busy with a stale
        message would only queue the new one behind it.  A facility still busy after it
        gets no message that round (recorded as ``busy``).
    node_wait : float
        Seconds to wait for facilities that are no longer connected (a SuperNode lost)
        before a round goes on with those it has; the missing ones are recorded.
    max_failed_rounds : int
        A job whose aggregation raised in this many consecutive rounds is marked failed;
        a single failed round keeps the previous state and the job goes on.
    checkpoint_every : int
        Save the job's state (strategy, model) every this many rounds (0: only at the end);
        ``resume`` continues from the last one.
    bytes_every : int
        Measure the serialized size of every message every this many rounds (and in round 1
        and the last); sizing a message costs ~0.3 ms (Flower hashes its object tree).
    window : int
        Messages outstanding per facility at a time when several jobs share a run. Keep 1
        under Flower's simulation engine: it hands a node's outstanding messages to any free
        Ray worker, each with a copy of the node's ``context``, and stores whichever context
        comes back last, so two messages of one facility in flight at once lose one job's
        state update (local tier, privacy ledger). Only a grid that runs a node's messages
        one after the other (a deployed SuperNode) can use more.
    max_in_flight : int
        Messages outstanding in all at a time (0: no cap). Flower's simulation engine scans
        every stored message for every node on every 0.1-s tick, so a round pushed at once
        costs (facilities x messages) checks per tick; a cap makes it ~facilities x cap.
        Enough to keep every worker busy through a tick: ~2 x workers x (0.1 s / seconds
        per message + 1) (:mod:`hierfedcea.inflight`).
    bundle : bool
        With several jobs, one message per facility per round carries every job's message
        (and one reply all the jobs' replies), so Flower's per-message cost is paid once per
        facility, and the facility trains the jobs in one batched call. Results equal the
        one-message-per-job path (False); with one message per facility in flight, no
        ``context`` race either, whatever ``window``.
    """

    pull_interval: float = 0.01
    round_timeout: float = 600.0
    first_reply_timeout: float = 1800.0
    drain_timeout: float = 60.0
    node_wait: float = 120.0
    max_failed_rounds: int = 3
    checkpoint_every: int = 10
    bytes_every: int = 10
    window: int = 1
    max_in_flight: int = 32
    bundle: bool = True

    def __post_init__(self) -> None:
        require(self.pull_interval > 0, f"pull_interval must be > 0. Found {self.pull_interval!r}")
        require(self.round_timeout > 0, f"round_timeout must be > 0. Found {self.round_timeout!r}")
        require(
            self.first_reply_timeout > 0,
            f"first_reply_timeout must be > 0. Found {self.first_reply_timeout!r}",
        )
        require(
            self.drain_timeout >= 0, f"drain_timeout must be >= 0. Found {self.drain_timeout!r}"
        )
        require(self.node_wait >= 0, f"node_wait must be >= 0. Found {self.node_wait!r}")
        require(
            self.max_failed_rounds >= 1,
            f"max_failed_rounds must be >= 1. Found {self.max_failed_rounds!r}",
        )
        require(
            self.checkpoint_every >= 0,
            f"checkpoint_every must be >= 0. Found {self.checkpoint_every!r}",
        )
        require(self.bytes_every >= 1, f"bytes_every must be >= 1. Found {self.bytes_every!r}")
        require(self.window >= 1, f"window must be >= 1. Found {self.window!r}")
        require(
            self.max_in_flight >= 0,
            f"max_in_flight must be >= 0 (0: no cap). Found {self.max_in_flight!r}",
        )
