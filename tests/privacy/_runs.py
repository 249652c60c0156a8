"""Helpers of the end-to-end privacy tests: small runs through the real ClientApp, in process."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import dp_accounting
import numpy as np
from flwr.app import ConfigRecord, Error, Message, MessageType, RecordDict

from hierfedcea.bundle import is_bundle, job_message, unpack
from hierfedcea.client_app import app as client_app
from hierfedcea.clients.protocol import shared_record
from hierfedcea.clients.run_privacy import stored_states
from hierfedcea.clients.store import store_base
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.methods import tier_map_for
from hierfedcea.model import state_arrays
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.server_app import run_jobs
from hierfedcea.strategies.records import metrics_to_dict, record_to_arrays
from hierfedcea.strategies.registry import initial_model

#: A small fleet and run: a few facilities, a few rounds, short evaluations.
SMALL: dict[str, Any] = {
    "num-facilities": 3,
    "num-server-rounds": 2,
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.5,
    "eval.final-days": 0.05,
    "engine.checkpoint-every": 0,
}


def small(**extra: Any) -> RunConfig:
    """The small run with flat-key overrides."""
    return with_overrides(RunConfig(), {**SMALL, **extra})


@dataclass
class Reply:
    """One reply as the server received it, with what it answered."""

    job: str
    kind: str
    server_round: int
    node: int
    message: Message

    @property
    def metrics(self) -> dict[str, float]:
        """The reply's metrics (every MetricRecord)."""
        out: dict[str, float] = {}
        for record in self.message.content.metric_records.values():
            out.update(metrics_to_dict(record))
        return out

    @property
    def arrays(self) -> dict[str, np.ndarray]:
        """The reply's ``arrays`` record."""
        return record_to_arrays(self.message.content.array_records["arrays"])


@dataclass
class Spy:
    """Records every reply of an in-process run (the server's view)."""

    replies: list[Reply] = field(default_factory=list)
    _grid: InProcessGrid | None = None

    def __call__(self, node: int, reply: Message) -> Message:
        assert self._grid is not None
        sent = {m.metadata.message_id: m for m in self._grid.pushed}
        msg = sent[reply.metadata.reply_to_message_id]
        if is_bundle(msg.content) and not reply.has_error():  # one reply per job inside
            parts = unpack(msg.content)
            for job, part in unpack(reply.content).items():
                own = job_message(msg, parts[job])  # type: ignore[arg-type]
                one = (
                    Message(part, reply_to=own)
                    if isinstance(part, Error)
                    else job_message(reply, part)
                )
                self._add(own, node, one)
            return reply
        self._add(msg, node, reply)
        return reply

    def _add(self, msg: Message, node: int, reply: Message) -> None:
        config = msg.content.config_records.get("config")
        assert config is not None
        self.replies.append(
            Reply(
                str(config.get("job-name", "")),
                str(msg.metadata.message_type),
                int(config["server-round"]),  # type: ignore[arg-type]
                node,
                reply,
            )
        )

    def of(self, kind: str, job: str | None = None) -> list[Reply]:
        """Replies to ``kind`` messages (of ``job``), in arrival order."""
        return [r for r in self.replies if r.kind == kind and (job is None or r.job == job)]


def run(cfg: RunConfig, out: Path, spy: Spy | None = None) -> InProcessGrid:
    """Run ``cfg`` through the real ClientApp on an in-process grid, outputs under ``out``."""
    cfg = with_overrides(cfg, {"output-dir": str(out)})
    grid = InProcessGrid(
        client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg), tamper=spy
    )
    if spy is not None:
        spy._grid = grid
    run_jobs(grid, cfg, echo=False)
    return grid


def message(
    cfg: RunConfig, node: int, kind: str, server_round: int, job_name: str = "job"
) -> Message:
    """A train or evaluate message as the strategies send it, carrying the round-0 model."""
    arrays = shared_record(state_arrays(initial_model(cfg)), tier_map_for(cfg))
    config = ConfigRecord({"job-index": 0, "job-name": job_name, "server-round": server_round})
    message_type = MessageType.TRAIN if kind == "train" else MessageType.EVALUATE
    return Message(
        RecordDict({"arrays": arrays, "config": config}),
        dst_node_id=node,
        message_type=message_type,
    )


def exchange(grid: InProcessGrid, msg: Message) -> Message:
    """Deliver one message and return its reply (an error reply if the ClientApp raised)."""
    (reply,) = grid.pull_messages(list(grid.push_messages([msg])))
    return reply


def rdp_epsilon(z: float, q: float, steps: int, delta: float) -> float:
    """Reference: dp-accounting's own RDP accountant on ``steps`` Poisson-subsampled Gaussians."""
    acc = dp_accounting.rdp.RdpAccountant()
    event = dp_accounting.PoissonSampledDpEvent(q, dp_accounting.GaussianDpEvent(z))
    acc.compose(dp_accounting.SelfComposedDpEvent(event, steps))
    return float(acc.get_epsilon(delta))


def by_facility(replies: list[Reply]) -> Mapping[int, list[Reply]]:
    """Replies grouped by node, in order."""
    out: dict[int, list[Reply]] = {}
    for r in replies:
        out.setdefault(r.node, []).append(r)
    return out


def ledger_of(out: Path, node: int, job: int = 0) -> PrivacyLedger | None:
    """Node ``node``'s ledger of job ``job``, read from its durable store under ``out``."""
    states = stored_states(store_base({}, str(out), 1), f"F{node - 1:02d}")
    return states[job].ledger if job in states else None
