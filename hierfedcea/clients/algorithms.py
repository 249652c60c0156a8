"""What a facility does with a message, per method: tiered training, SCAFFOLD, Per-FedAvg.

Every method's facility step has the same skeleton (:class:`TieredClient`): assemble the
model from the received shared tiers and the facility's own local tier, evaluate that
*deployed* model in closed loop (the per-round metric), run the local round, remember the
local tier and the privacy ledger, and reply with the shared tiers only. SCAFFOLD and
Per-FedAvg change only the local round (and Per-FedAvg the deployed model). The local
rounds are built from :class:`hierfedcea.training.LocalTrainer` steps, so DP-SGD clipping,
noise and accounting are identical for every method.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from flwr.app import ArrayRecord, Context, Message, MetricRecord, RecordDict
from numpy.typing import NDArray

from hierfedcea.clients.durable import DurableState, durable_state
from hierfedcea.clients.facility import (
    FacilityData,
    evaluate_model,
    facility_data,
    facility_of,
    train_generator,
)
from hierfedcea.clients.protocol import (
    FACILITY_RECORD,
    facility_record,
    received_parameters,
    shared_record,
)
from hierfedcea.clients.state import FacilityState, load_state, save_state
from hierfedcea.config import RunConfig
from hierfedcea.core.attacks import corrupt_parameters
from hierfedcea.methods import method_spec, tier_map_for
from hierfedcea.model import PIDMLP, state_arrays
from hierfedcea.privacy.calibration import PrivacyPlan, plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays
from hierfedcea.strategies.registry import initial_model
from hierfedcea.tiers import SHARED_TIERS, Tier, TierMap, parse_record_key, record_key
from hierfedcea.training import LocalTrainer, LocalTrainResult

__all__ = ["Call", "TieredClient", "TrainRound", "local_data", "prepare_plan", "trainer_for"]

Arrays = dict[str, NDArray[Any]]
MetricValue = int | float | list[int] | list[float]

#: Closed-loop metrics a facility reports every round (the final evaluation reports all).
ROUND_METRICS: tuple[str, ...] = (
    "rmse_vpd_kpa",
    "std_vpd_kpa",
    "overshoot_pct",
    "energy_kwh_m2_day",
    "time_in_band_pct",
)


@dataclass
class Call:
    """One message to one facility, with everything derived from it.

    Attributes
    ----------
    msg, context : Message, Context
        As Flower delivered them.
    cfg : RunConfig
        The job's configuration.
    job : int
        Job index.
    index : int
        The facility's index in the fleet.
    server_round : int
        Round number from the server.
    """

    msg: Message
    context: Context
    cfg: RunConfig
    job: int
    index: int
    server_round: int

    @property
    def tier_map(self) -> TierMap:
        """The method's tier map."""
        return tier_map_for(self.cfg)

    def _config_value(self, key: str, default: Any) -> Any:
        config = self.msg.content.config_records.get("config")
        return config.get(key, default) if config is not None else default

    def durable(self) -> DurableState | None:
        """The facility's versioned state store for this job (None: ``context.state`` only)."""
        name = str(self._config_value("job-name", "")) or f"job{self.job}"
        return durable_state(
            self.context.node_config,
            self.cfg.output_dir,
            self.context.run_id,
            facility_of(self.cfg, self.index).facility_id,
            name,
        )

    def load_state(self, *, final: bool = False) -> FacilityState:
        """The facility's state before this round (after round ``server-round``: ``final``)."""
        store = self.durable()
        if store is None:
            return load_state(self.context, self.job)
        up_to = self.server_round if final else self.server_round - 1
        found = store.load(up_to, str(self._config_value("run-key", "")))
        return found if found is not None else FacilityState()

    def save_state(self, fs: FacilityState) -> None:
        """Store ``fs`` as the facility's state after this round."""
        store = self.durable()
        if store is None:
            save_state(self.context, self.job, fs)
            return
        keep_from = int(self._config_value("checkpoint-round", 0))
        store.save(fs, self.server_round, keep_from, str(self._config_value("run-key", "")))

    @property
    def proximal_mu(self) -> float:
        """Mu as sent by the server (FedProx protocol); 0 if absent."""
        config = self.msg.content.config_records.get("config")
        return float(config.get("proximal-mu", 0.0)) if config is not None else 0.0  # type: ignore[arg-type]


def data_days(call: Call) -> float | None:
    """Days of local data this round: a late joiner's history grows; others use the window."""
    cs = call.cfg.coldstart
    if call.index != cs.facility:
        return None
    return max(cs.days_per_round, cs.data_days(call.server_round, call.cfg.fleet.data_days))


def local_data(call: Call) -> FacilityData:
    """The facility's local dataset for this round."""
    return facility_data(call.cfg, call.index, data_days(call))


def planning_examples(call: Call) -> int:
    """N the privacy plan is calibrated with: a late joiner's first (smallest) dataset.

    Its sampling rate q = B / n only falls as its data grows, so noise calibrated at the
    first round's q is conservative for every later round (the ledger records the real q).
    """
    return _planning_examples(call.cfg, call.index)


def _planning_examples(cfg: RunConfig, index: int) -> int:
    cs = cfg.coldstart
    if index == cs.facility:
        return facility_data(cfg, index, min(cs.days_per_round, cfg.fleet.data_days)).num_train
    return facility_data(cfg, index).num_train


def prepare_plan(cfg: RunConfig, index: int) -> None:
    """Calibrate (and memoise in this process) the privacy plan facility ``index`` trains with.

    The run's preparation phase calls it so that round 1 does not wait for the noise
    calibration (dp-accounting; seconds per privacy setting and worker).
    """
    _plan(cfg, tier_map_for(cfg), _planning_examples(cfg, index))


@dataclass
class TrainRound:
    """A TRAIN message between :meth:`TieredClient.begin_train` and ``finish_train``.

    Attributes
    ----------
    call : Call
        The message.
    t0 : float
        When handling began (``time.perf_counter``).
    fs : FacilityState
        The job's facility state (updated by ``finish_train``).
    received : dict
        The received shared-tier parameters by name.
    start : dict
        The model the local round starts from (received tiers + the local tier).
    metrics : dict
        The reply's metrics so far (the per-round evaluation).
    """

    call: Call
    t0: float
    fs: FacilityState
    received: Arrays
    start: Arrays
    metrics: dict[str, float]


# ---------------------------------------------------------------------------- shared caches
@lru_cache(maxsize=64)
def _initial_arrays(seed: int) -> dict[str, NDArray[np.float32]]:
    cfg = RunConfig(seed=seed)
    return state_arrays(initial_model(cfg))


def _plan(cfg: RunConfig, tier_map: TierMap, num_examples: int) -> PrivacyPlan | None:
    """The facility's privacy plan; shared by every job with the same privacy settings."""
    local_only = method_spec(cfg.strategy.name).tier_map == "local"
    if cfg.privacy.mode == "none" or (local_only and not cfg.privacy.clip_only):
        return None  # Local-Only releases nothing, so there is nothing to protect (its
        # clip-only control clips, so that every method's clip-only row is comparable)
    return _calibrated(
        cfg.privacy,
        tier_map.tiers_present,
        cfg.num_server_rounds,
        num_examples,
        cfg.training.batch_size,
        cfg.training.local_steps,
        cfg.fleet.num_facilities,
    )


@lru_cache(maxsize=256)
def _calibrated(
    privacy: PrivacyConfig,
    tiers: tuple[Tier, ...],
    rounds: int,
    num_examples: int,
    batch_size: int,
    steps: int,
    num_facilities: int,
) -> PrivacyPlan:
    return plan_privacy(
        privacy,
        tiers,
        rounds=rounds,
        num_examples=num_examples,
        batch_size=batch_size,
        steps_per_round=steps,
        num_facilities=num_facilities,
    )


@lru_cache(maxsize=256)
def trainer_for(
    tier_map: TierMap, plan: PrivacyPlan | None, batch_size: int, lr: float, mu: float
) -> LocalTrainer:
    """One model + trainer per settings per worker process, re-loaded for every facility."""
    model = PIDMLP()
    return LocalTrainer(model, tier_map, privacy=plan, batch_size=batch_size, lr=lr, prox_mu=mu)


@lru_cache(maxsize=64)
def _attackers(num_facilities: int, fraction: float, seed: int) -> frozenset[int]:
    count = round(fraction * num_facilities)
    rng = np.random.default_rng([seed, 0xBAD])
    return frozenset(int(i) for i in rng.permutation(num_facilities)[:count])


def _tier_of_key(key: str) -> str:
    """The tier name of an exchanged record key (``"global/fc1.weight"`` -> ``"global"``)."""
    return parse_record_key(key)[0].value


def is_attacker(call: Call) -> bool:
    """Whether this facility attacks in this round (``attack.*``; from ``start-round`` on)."""
    attack = call.cfg.attack
    return (
        attack.kind != "none"
        and call.server_round >= attack.start_round
        and call.index in attackers(call.cfg)
    )


def attackers(cfg: RunConfig) -> frozenset[int]:
    """Indices of the job's Byzantine facilities (drawn from the seed)."""
    return _attackers(cfg.fleet.num_facilities, cfg.attack.fraction, cfg.seed)


# ---------------------------------------------------------------------------- tiered
class TieredClient:
    """HierFedCEA, FedAvg, FedProx, FedPer, Local-Only and the robust-aggregation baselines."""

    def deployed(self, call: Call, fs: FacilityState, received: Arrays) -> Arrays:
        """The model the facility controls with: received shared tiers + its local tier."""
        return self._full(call, fs, received)

    def _full(self, call: Call, fs: FacilityState, received: Arrays) -> Arrays:
        tier_map = call.tier_map
        unknown = set(received) - {n for t in SHARED_TIERS for n in tier_map.names(t)}
        if unknown:
            raise ValueError(
                f"the server sent parameters outside the shared tiers: {sorted(unknown)}"
            )
        full: Arrays = dict(_initial_arrays(call.cfg.seed))
        full.update(fs.local)
        full.update(received)
        return full

    def trainer(self, call: Call) -> LocalTrainer:
        """The cached trainer for this job's settings."""
        plan = _plan(call.cfg, call.tier_map, planning_examples(call))
        t = call.cfg.training
        return trainer_for(call.tier_map, plan, t.batch_size, t.lr, call.proximal_mu)

    def local_round(
        self, call: Call, trainer: LocalTrainer, fs: FacilityState, received: Arrays
    ) -> tuple[LocalTrainResult, dict[str, ArrayRecord]]:
        """E local steps (proximal, DP as configured); no extra records."""
        data = local_data(call)
        result = trainer.train(
            data.X_train,
            data.Y_train,
            steps=call.cfg.training.local_steps,
            prox_ref=received or None,
            generator=train_generator(call.cfg, call.index, call.server_round),
            ledger=fs.ledger,
            server_round=call.server_round,
        )
        return result, {}

    def train(self, call: Call) -> RecordDict:
        """Handle a TRAIN message."""
        begun = self.begin_train(call)
        trainer = self.trainer(call)
        trainer.load(begun.start)
        result, extra_records = self.local_round(call, trainer, begun.fs, begun.received)
        return self.finish_train(begun, result, state_arrays(trainer.model), extra_records)

    def begin_train(self, call: Call) -> TrainRound:
        """A TRAIN message up to the local round: state, received tiers, per-round evaluation."""
        t0 = time.perf_counter()
        fs = call.load_state()
        received = received_parameters(call.msg.content.array_records["arrays"])
        metrics: dict[str, float] = {}
        if call.cfg.eval.round_hours > 0:
            deployed = self.deployed(call, fs, received)
            evals = evaluate_model(
                call.cfg,
                call.index,
                deployed,
                days=call.cfg.eval.round_hours / 24.0,
                start_day=call.cfg.eval.round_start_day,
                final=False,
            )
            metrics.update({f"eval.{k}": evals[k] for k in ROUND_METRICS if k in evals})
        return TrainRound(call, t0, fs, received, self._full(call, fs, received), metrics)

    def finish_train(
        self,
        begun: TrainRound,
        result: LocalTrainResult,
        new: Mapping[str, NDArray[Any]],
        extra_records: Mapping[str, ArrayRecord] | None = None,
    ) -> RecordDict:
        """A TRAIN message after the local round: keep the local tier and ledger, reply."""
        call, fs, metrics = begun.call, begun.fs, begun.metrics
        fs.local = {n: np.asarray(new[n]) for n in call.tier_map.names(Tier.LOCAL)}
        fs.local_steps += result.steps
        fs.rounds += 1
        fs.ledger = result.ledger
        call.save_state(fs)
        arrays = self._reply_arrays(call, begun.received, new)
        metrics.update(self._train_metrics(call, local_data(call).num_train, fs, result))
        metrics["client-seconds"] = time.perf_counter() - begun.t0
        return self._content(call, arrays, metrics, extra_records)

    def _reply_arrays(self, call: Call, received: Arrays, new: Mapping[str, Any]) -> ArrayRecord:
        record = shared_record(new, call.tier_map)
        attack = call.cfg.attack
        if not is_attacker(call):
            return record
        keys = {record_key(call.tier_map.tier_of(n), n): n for n in received}
        sent = {k: np.asarray(received[n]) for k, n in keys.items()}
        trained = {k: v for k, v in record_to_arrays(record).items() if k in sent}
        rng = np.random.default_rng([call.cfg.seed, call.index, call.server_round])
        return arrays_to_record(
            corrupt_parameters(sent, trained, attack.core(), rng, tier_of=_tier_of_key)
        )

    def _train_metrics(
        self, call: Call, n: int, fs: FacilityState, result: LocalTrainResult
    ) -> dict[str, float]:
        lie = call.cfg.attack.num_examples_factor if is_attacker(call) else 1.0
        out = {
            "num-examples": float(n) * lie,
            "local-steps": float(fs.local_steps),
            "train-loss": float(result.mean_loss),
            "facility-index": float(call.index),
        }
        if result.spend is not None:
            out.update({f"privacy.{k}": float(v) for k, v in result.spend.as_metrics().items()})
        return out

    def _content(
        self,
        call: Call,
        arrays: ArrayRecord,
        metrics: Mapping[str, float],
        extra: Mapping[str, ArrayRecord] | None = None,
    ) -> RecordDict:
        facility = facility_of(call.cfg, call.index)
        content = RecordDict(
            {
                "arrays": arrays,
                "metrics": MetricRecord(dict[str, MetricValue](metrics)),
                FACILITY_RECORD: facility_record(facility.facility_id, facility.crop_family),
            }
        )
        for key, record in (extra or {}).items():
            content[key] = record
        return content

    def evaluate(self, call: Call) -> RecordDict:
        """Handle the final EVALUATE message: the deployed model over the long horizon."""
        t0 = time.perf_counter()
        fs = call.load_state(final=True)
        received = received_parameters(call.msg.content.array_records["arrays"])
        data = local_data(call)
        model = self.final_model(call, fs, received)
        metrics = evaluate_model(
            call.cfg,
            call.index,
            model,
            days=call.cfg.eval.final_days,
            start_day=call.cfg.eval.final_start_day,
            final=True,
        )
        metrics["num-examples"] = float(data.num_train)
        metrics["local-steps"] = float(fs.local_steps)
        metrics["client-seconds"] = time.perf_counter() - t0
        if fs.ledger is not None:
            from hierfedcea.privacy.accounting import account

            spend = account(fs.ledger, delta=call.cfg.privacy.delta)
            metrics.update({f"privacy.{k}": float(v) for k, v in spend.as_metrics().items()})
        return RecordDict(
            {
                "metrics": MetricRecord(dict[str, MetricValue](metrics)),
                FACILITY_RECORD: facility_record(
                    facility_of(call.cfg, call.index).facility_id,
                    facility_of(call.cfg, call.index).crop_family,
                ),
            }
        )

    def final_model(self, call: Call, fs: FacilityState, received: Arrays) -> Arrays:
        """The model evaluated at the end (the deployed one; personalised if configured)."""
        model = self.deployed(call, fs, received)
        plan = _plan(call.cfg, call.tier_map, planning_examples(call))
        if plan is not None and plan.mode == "sample" and plan.config.local_tier == "after_release":
            data = local_data(call)
            trainer = self.trainer(call)
            trainer.load(model)
            result = trainer.personalize(
                data.X_train,
                data.Y_train,
                steps=call.cfg.training.local_steps * 10,
                generator=train_generator(call.cfg, call.index, call.server_round, stream=2),
                ledger=fs.ledger,
            )
            fs.ledger = result.ledger
            call.save_state(fs)
            model = dict(state_arrays(trainer.model))
        return model
