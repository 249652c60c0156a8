"""The facility side of the baselines that change the local round: SCAFFOLD and Per-FedAvg.

Both reuse :class:`~hierfedcea.clients.algorithms.TieredClient`'s skeleton and override the
local round (Per-FedAvg also the deployed model); the arithmetic is in
:mod:`hierfedcea.training.baselines`.
"""

from __future__ import annotations

from flwr.app import ArrayRecord

from hierfedcea.clients.algorithms import (
    Arrays,
    Call,
    TieredClient,
    local_data,
    trainer_for,
)
from hierfedcea.clients.facility import train_generator
from hierfedcea.clients.protocol import received_parameters
from hierfedcea.clients.state import FacilityState
from hierfedcea.config import RunConfig
from hierfedcea.model import state_arrays
from hierfedcea.strategies.records import arrays_to_record
from hierfedcea.strategies.scaffold import CONTROL_RECORD, DELTA_CONTROL_RECORD
from hierfedcea.tiers import Tier, record_key
from hierfedcea.training import LocalTrainer, LocalTrainResult
from hierfedcea.training.baselines import perfedavg_round, scaffold_round

__all__ = ["PerFedAvgClient", "ScaffoldClient"]


# ---------------------------------------------------------------------------- SCAFFOLD
class ScaffoldClient(TieredClient):
    """SCAFFOLD option II (:func:`hierfedcea.training.baselines.scaffold_round`)."""

    def local_round(
        self, call: Call, trainer: LocalTrainer, fs: FacilityState, received: Arrays
    ) -> tuple[LocalTrainResult, dict[str, ArrayRecord]]:
        """E corrected steps; the reply also carries Δc_k; c_k stays in the facility's state."""
        data = local_data(call)
        c_rec = call.msg.content.array_records.get(CONTROL_RECORD)
        result, new_c_k, delta_c = scaffold_round(
            trainer,
            data.X_train,
            data.Y_train,
            x=received,
            c=received_parameters(c_rec) if c_rec is not None else {},
            c_k=fs.extra or None,
            steps=call.cfg.training.local_steps,
            generator=train_generator(call.cfg, call.index, call.server_round),
            ledger=fs.ledger,
            server_round=call.server_round,
        )
        fs.extra = dict(new_c_k)
        record = arrays_to_record({record_key(Tier.GLOBAL, n): v for n, v in delta_c.items()})
        return result, {DELTA_CONTROL_RECORD: record}


# ---------------------------------------------------------------------------- Per-FedAvg
class PerFedAvgClient(TieredClient):
    """Per-FedAvg, first order (:func:`hierfedcea.training.baselines.perfedavg_round`)."""

    def private_steps(self, cfg: RunConfig) -> int:
        """2E: each of the E meta-steps takes two private gradient steps (inner and outer)."""
        return 2 * cfg.training.local_steps

    def local_round(
        self, call: Call, trainer: LocalTrainer, fs: FacilityState, received: Arrays
    ) -> tuple[LocalTrainResult, dict[str, ArrayRecord]]:
        """E meta-steps, each two private gradient steps."""
        data = local_data(call)
        result = perfedavg_round(
            trainer,
            data.X_train,
            data.Y_train,
            steps=call.cfg.training.local_steps,
            generator=train_generator(call.cfg, call.index, call.server_round),
            ledger=fs.ledger,
            server_round=call.server_round,
        )
        return result, {}

    def deployed(self, call: Call, fs: FacilityState, received: Arrays) -> Arrays:
        """The received model after one plain gradient step on local data (not released)."""
        data = local_data(call)
        adapt = trainer_for(
            call.tier_map, None, call.cfg.training.batch_size, call.cfg.training.lr, 0.0
        )
        adapt.load(super().deployed(call, fs, received))
        adapt.train(
            data.X_train,
            data.Y_train,
            steps=1,
            generator=train_generator(call.cfg, call.index, call.server_round, stream=1),
            account_spend=False,
        )
        return dict(state_arrays(adapt.model))
