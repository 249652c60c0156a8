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

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from flwr.app import ArrayRecord, Context, Message, MetricRecord, RecordDict
from numpy.typing import NDArray

from hierfedcea.clients import observations, onpolicy
from hierfedcea.clients.durable import DurableState, durable_state
from hierfedcea.clients.facility import (
    FacilityData,
    evaluate_model,
    facility_data,
    facility_of,
    train_generator,
)
from hierfedcea.clients.jobs import job_configs
from hierfedcea.clients.protocol import (
    FACILITY_RECORD,
    facility_record,
    received_parameters,
    shared_record,
)
from hierfedcea.clients.run_privacy import mark_job, run_spend, stored_states
from hierfedcea.clients.state import FacilityState, load_state, save_state
from hierfedcea.clients.store import FacilityStore
from hierfedcea.config import RunConfig
from hierfedcea.core.attacks import corrupt_parameters
from hierfedcea.errors import ConfigError
from hierfedcea.methods import method_spec, tier_map_for
from hierfedcea.model import PIDMLP, state_arrays
from hierfedcea.privacy.accounting import PrivacySpend
from hierfedcea.privacy.calibration import PrivacyPlan, plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays
from hierfedcea.strategies.registry import initial_model
from hierfedcea.tiers import SHARED_TIERS, Tier, TierMap, parse_record_key, record_key
from hierfedcea.training import LocalTrainer, LocalTrainResult

__all__ = [
    "Call",
    "FinalEvaluation",
    "TieredClient",
    "TrainRound",
    "local_data",
    "prepare_plan",
    "round_evaluation_metrics",
    "trainer_for",
]

_LOG = logging.getLogger(__name__)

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
    data: FacilityData | None = None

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
        mark_job(store.store, self.job)  # for the run total over jobs (stored_states)

    def job_states(self) -> dict[int, FacilityState]:
        """The facility's newest state of every job of the run, by job index."""
        store = self.durable()
        if store is None:
            jobs = job_configs(dict(self.context.run_config))
            return {j: load_state(self.context, j) for j in range(len(jobs))}
        run_key = str(self._config_value("run-key", ""))
        return stored_states(store.store.base, store.store.facility_id, run_key)

    @property
    def proximal_mu(self) -> float:
        """Mu as sent by the server (FedProx protocol); 0 if absent."""
        config = self.msg.content.config_records.get("config")
        return float(config.get("proximal-mu", 0.0)) if config is not None else 0.0  # type: ignore[arg-type]

    @property
    def store(self) -> FacilityStore:
        """The facility's own store for this job (decision 1: ``<base>/<facility>/<job>``)."""
        config = self.msg.content.config_records.get("config")
        name = config.get("job-name") if config is not None else None
        base = observations.facility_store_base(
            self.context.node_config, self.cfg.output_dir, self.context.run_id
        )
        return FacilityStore(
            base,
            facility_of(self.cfg, self.index).facility_id,
            observations.job_directory(str(name) if name else None, self.job),
        )


def data_days(call: Call) -> float | None:
    """Days of local data this round: a late joiner's history grows; others use the window."""
    cs = call.cfg.coldstart
    if call.index != cs.facility:
        return None
    return max(cs.days_per_round, cs.data_days(call.server_round, call.cfg.fleet.data_days))


def local_data(call: Call) -> FacilityData:
    """The facility's local dataset for this round.

    Logged data: its history window.  On-policy data (``testbed.data``): the window this
    round's collection made (:meth:`TieredClient.round_data`), else the stored one.
    """
    if call.data is not None:
        return call.data
    if call.cfg.testbed.data == "on-policy":
        window = onpolicy.load_window(call.store, call.cfg, call.index, data_days(call))
        return onpolicy.window_data(window, call.cfg.testbed.features)
    return facility_data(call.cfg, call.index, data_days(call))


def planning_examples(call: Call) -> int:
    """N the privacy plan is calibrated with: a late joiner's first (smallest) dataset.

    Its sampling rate q = B / n only falls as its data grows, so noise calibrated at the
    first round's q is conservative for every later round (the ledger records the real q).
    On-policy data: the logged days the window starts from (each later window holds
    ``window-days`` days of about the same number of samples; the ledger records each q).
    """
    return _planning_examples(call.cfg, call.index)


@lru_cache(maxsize=1024)
def _planning_examples(cfg: RunConfig, index: int) -> int:
    # a pure function of the job and facility, asked for several times a round (every
    # ``plan``): on-policy data would rebuild the seed window each time
    cs = cfg.coldstart
    days = min(cs.days_per_round, cfg.fleet.data_days) if index == cs.facility else None
    if cfg.testbed.data == "on-policy":
        return len(onpolicy.seed_window(cfg, index, days))
    return facility_data(cfg, index, days).num_train


def prepare_plan(cfg: RunConfig, index: int, steps: int | None = None) -> None:
    """Calibrate (and memoise in this process) the privacy plan facility ``index`` trains with.

    The run's preparation phase calls it so that round 1 does not wait for the noise
    calibration (dp-accounting; seconds per privacy setting and worker).  ``steps``: the
    private steps a round of the job's method takes (:meth:`TieredClient.private_steps`;
    default E).
    """
    steps = cfg.training.local_steps if steps is None else steps
    _plan(cfg, tier_map_for(cfg), _planning_examples(cfg, index), steps)


def round_evaluation_metrics(evals: Mapping[str, float]) -> dict[str, float]:
    """The per-round evaluation's reply metrics (``eval.<name>``) from closed-loop ``evals``."""
    return {f"eval.{k}": evals[k] for k in ROUND_METRICS if k in evals}


@dataclass
class FinalEvaluation:
    """An EVALUATE message between :meth:`TieredClient.begin_evaluate` and ``finish_evaluate``.

    Attributes
    ----------
    call, t0, fs
        The message, when its handling began and the job's facility state, as in
        :class:`TrainRound` (the ledger closed through the last round).
    plan : PrivacyPlan or None
        The job's privacy plan at this facility.
    model : dict
        The model to evaluate (the deployed one) by parameter name.
    """

    call: Call
    t0: float
    fs: FacilityState
    plan: PrivacyPlan | None
    model: Arrays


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


def _plan(cfg: RunConfig, tier_map: TierMap, num_examples: int, steps: int) -> PrivacyPlan | None:
    """The facility's privacy plan for ``steps`` private steps a round (shared across jobs)."""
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
        steps,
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

    def private_steps(self, cfg: RunConfig) -> int:
        """Private (DP-SGD) steps a local round takes: E."""
        return cfg.training.local_steps

    def plan(self, call: Call) -> PrivacyPlan | None:
        """The job's privacy plan, calibrated for the steps this method really takes."""
        return _plan(call.cfg, call.tier_map, planning_examples(call), self.private_steps(call.cfg))

    def trainer(self, call: Call) -> LocalTrainer:
        """The cached trainer for this job's settings."""
        plan = self.plan(call)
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

    def round_data(self, call: Call, fs: FacilityState, deployed: Arrays | None) -> FacilityData:
        """The round's training data; on-policy data first operate ``deployed`` for a day."""
        if call.cfg.testbed.data == "on-policy":
            if deployed is None:
                raise ConfigError("on-policy data need the deployed model")
            window = onpolicy.collect(
                call.store,
                call.cfg,
                call.index,
                call.server_round,
                deployed,
                fresh=fs.rounds == 0,
                history_days=data_days(call),
            )
            call.data = onpolicy.window_data(window, call.cfg.testbed.features)
        return local_data(call)

    def handoff(self, call: Call, fs: FacilityState, received: Arrays) -> None:
        """Re-fit the local tier to a new cluster's model (``cluster-moved``, smoothed rule).

        ``aggregation.handoff-steps`` local steps from the received shared tiers, through the
        same (DP) trainer and ledger as a round; only the local tier is kept.
        """
        steps = call.cfg.strategy.handoff_steps
        config = call.msg.content.config_records.get("config")
        if steps == 0 or config is None or int(config.get("cluster-moved", 0)) != 1:  # type: ignore[arg-type]
            return
        data = local_data(call)
        trainer = self.trainer(call)
        trainer.load(self._full(call, fs, received))
        result = trainer.train(
            data.X_train,
            data.Y_train,
            steps=steps,
            prox_ref=received or None,
            generator=train_generator(call.cfg, call.index, call.server_round, stream=3),
            ledger=fs.ledger,
            server_round=call.server_round,
        )
        new = state_arrays(trainer.model)
        fs.local = {n: new[n] for n in call.tier_map.names(Tier.LOCAL)}
        fs.local_steps += result.steps
        fs.ledger = result.ledger

    def train(self, call: Call) -> RecordDict:
        """Handle a TRAIN message."""
        begun = self.begin_train(call)
        trainer = self.trainer(call)
        trainer.load(begun.start)
        result, extra_records = self.local_round(call, trainer, begun.fs, begun.received)
        return self.finish_train(begun, result, state_arrays(trainer.model), extra_records)

    def begin_train(self, call: Call, evaluate: bool = True) -> TrainRound:
        """A TRAIN message up to the local round: state, received tiers, per-round evaluation.

        ``evaluate=False`` leaves the per-round evaluation to the caller (a bundle simulates
        every job's at once: :func:`round_evaluation_metrics` of
        :func:`~hierfedcea.clients.facility.evaluate_models` on :meth:`deployed`).
        """
        t0 = time.perf_counter()
        fs = call.load_state()
        received = received_parameters(call.msg.content.array_records["arrays"])
        self.handoff(call, fs, received)
        # on-policy days run the received tiers with the facility's own (DP-trained) local
        # tier: a deployment step that is no DP release (Per-FedAvg's plain adaptation step)
        # would make the logged states depend on the data beyond what the ledger counts
        operated = self._full(call, fs, received) if call.cfg.testbed.data == "on-policy" else None
        self.round_data(call, fs, operated)  # sets call.data: the round's window
        metrics: dict[str, float] = {}
        if evaluate and call.cfg.eval.round_hours > 0:
            deployed = self.deployed(call, fs, received)
            evals = evaluate_model(
                call.cfg,
                call.index,
                deployed,
                days=call.cfg.eval.round_hours / 24.0,
                start_day=call.cfg.eval.round_start_day,
                final=False,
            )
            metrics.update(round_evaluation_metrics(evals))
        return TrainRound(call, t0, fs, received, self._full(call, fs, received), metrics)

    def finish_train(
        self,
        begun: TrainRound,
        result: LocalTrainResult,
        new: Mapping[str, NDArray[Any]],
        extra_records: Mapping[str, ArrayRecord] | None = None,
        elapsed: float | None = None,
    ) -> RecordDict:
        """A TRAIN message after the local round: keep the local tier and ledger, reply.

        ``elapsed`` (s): the job's time before this call when its local round ran batched
        with other jobs (``client-seconds`` is then that plus this call's time); None: the
        time since :meth:`begin_train`.  Like every monitoring metric, it goes to the
        facility's store and leaves only with ``privacy.send-metrics=true``.
        """
        t1 = time.perf_counter()
        call, fs, metrics = begun.call, begun.fs, begun.metrics
        fs.local = {n: np.asarray(new[n]) for n in call.tier_map.names(Tier.LOCAL)}
        fs.local_steps += result.steps
        fs.rounds += 1
        fs.ledger = result.ledger
        call.save_state(fs)
        arrays = self._reply_arrays(call, begun.received, new)
        metrics.update(self._train_metrics(call, local_data(call).num_train, fs, result))
        metrics["client-seconds"] = (
            time.perf_counter() - begun.t0
            if elapsed is None
            else elapsed + time.perf_counter() - t1
        )
        return self._content(call, arrays, self._outgoing(call, "train", metrics), extra_records)

    def _outgoing(self, call: Call, kind: str, metrics: Mapping[str, float]) -> dict[str, float]:
        """Write every metric to the facility's store; return the ones the reply may carry.

        By default only :func:`~hierfedcea.clients.observations.public_metrics` leave the
        facility; ``privacy.send-metrics=true`` sends all of them (outside the guarantee).
        """
        try:
            observations.record(call.store, kind, call.server_round, metrics)
        except OSError as err:  # monitoring must not stop a facility's round
            _LOG.warning("facility %d: observations not written (%s)", call.index, err)
        if call.cfg.privacy.send_metrics:
            return dict(metrics)
        return observations.public_metrics(metrics)

    def _privacy_metrics(
        self, call: Call, ledger: PrivacyLedger | None, spend: PrivacySpend | None
    ) -> dict[str, float]:
        """``privacy.*``: the epsilons (joint first), missed rounds counted, the noise's origin."""
        if ledger is None or spend is None:
            return {}
        out = {f"privacy.{k}": float(v) for k, v in spend.as_metrics().items()}
        out["privacy.missed-rounds"] = float(ledger.missed_rounds)
        out["privacy.reproducible-noise"] = float(call.cfg.privacy.reproducible_noise)
        return out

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
        out.update(self._privacy_metrics(call, result.ledger, result.spend))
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
        final = self.begin_evaluate(call)
        metrics = evaluate_model(
            call.cfg,
            call.index,
            final.model,
            days=call.cfg.eval.final_days,
            start_day=call.cfg.eval.final_start_day,
            final=True,
        )
        return self.finish_evaluate(final, metrics)

    def begin_evaluate(self, call: Call) -> FinalEvaluation:
        """The final evaluation up to the simulation: close the ledger, build the model.

        :meth:`evaluate` is ``finish_evaluate(begin_evaluate(call), evaluate_model(...))``;
        a bundled message simulates several jobs' models in one call in between
        (:func:`~hierfedcea.clients.facility.evaluate_models`).
        """
        t0 = time.perf_counter()
        fs = call.load_state(final=True)
        plan = self.plan(call)
        if fs.ledger is not None and plan is not None:  # a lost last round is counted too
            fs.ledger = plan.close_gaps(fs.ledger, through_round=call.server_round)
            call.save_state(fs)
        received = received_parameters(call.msg.content.array_records["arrays"])
        model = self.final_model(call, fs, received)
        return FinalEvaluation(call, t0, fs, plan, model)

    def finish_evaluate(
        self,
        final: FinalEvaluation,
        metrics: dict[str, float],
        elapsed: float | None = None,
    ) -> RecordDict:
        """The EVALUATE reply from the closed-loop ``metrics`` of ``final.model``.

        ``elapsed`` (s): this job's own handling time when its simulation was shared with
        other jobs (``client-seconds`` is then that plus this call's time); None: the time
        since :meth:`begin_evaluate`.
        """
        t1 = time.perf_counter()
        call, fs, plan = final.call, final.fs, final.plan
        metrics = dict(metrics)
        metrics["num-examples"] = float(local_data(call).num_train)
        metrics["local-steps"] = float(fs.local_steps)
        if fs.ledger is not None:
            spend = plan.spend(fs.ledger) if plan is not None else None
            metrics.update(self._privacy_metrics(call, fs.ledger, spend))
            metrics.update(
                run_spend(call.job_states(), job_configs(dict(call.context.run_config)), call.job)
            )
        metrics["client-seconds"] = (
            time.perf_counter() - final.t0
            if elapsed is None
            else elapsed + time.perf_counter() - t1
        )
        facility = facility_of(call.cfg, call.index)
        return RecordDict(
            {
                "metrics": MetricRecord(
                    dict[str, MetricValue](self._outgoing(call, "evaluate", metrics))
                ),
                FACILITY_RECORD: facility_record(facility.facility_id, facility.crop_family),
            }
        )

    def final_model(self, call: Call, fs: FacilityState, received: Arrays) -> Arrays:
        """The model evaluated at the end (the deployed one; personalised if configured)."""
        model = self.deployed(call, fs, received)
        plan = self.plan(call)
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
