"""HierFedCEA as a Flower Message-API strategy (paper Algorithm 1, server side).

The strategy is a thin shell over :mod:`hierfedcea.core`: it turns Flower messages into
:class:`~hierfedcea.core.Reply` objects, calls :func:`~hierfedcea.core.aggregate_round`, and
turns the resulting state back into one message per facility (global tier + that facility's
cluster tier; Flower's stock strategies send the same content to everyone).

Drop-in use in another Flower project::

    strategy = HierFedCEA(tier_map, reference=my_reference_update)
    strategy.start(grid, initial_arrays=ArrayRecord(model.state_dict()), num_rounds=50)

The project's ClientApp must

* load the received arrays, whose keys are ``"global/<name>"`` and ``"cluster/<name>"``
  (:func:`hierfedcea.tiers.parse_record_key`), keep its local-tier parameters itself, train,
  and reply with the *parameters* of the shared tiers under the same keys;
* put ``num-examples`` and ``local-steps`` (cumulative local steps) in its MetricRecord and
  ``facility-id`` and ``crop-family`` in a ConfigRecord named ``"facility"``;
* answer a ``query`` message with that ConfigRecord (the server asks facilities that join
  after round 1 for their crop family before it sends them a cluster model).

See :mod:`hierfedcea.clients.protocol` for helpers that do each of these.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from logging import ERROR, INFO, WARNING
from pathlib import Path
from traceback import format_exc
from typing import Any

import numpy as np
from flwr.app import (
    ArrayRecord,
    ConfigRecord,
    Message,
    MessageType,
    MetricRecord,
    RecordDict,
)
from flwr.serverapp import Grid
from flwr.serverapp.strategy import Strategy
from flwr.supercore import log
from numpy.typing import NDArray

from hierfedcea.core import (
    CROP_FAMILY,
    FACILITY_ID,
    HierFedCEAParams,
    Reply,
    RoundReport,
    StrategyState,
    aggregate_round,
    arrays_for,
    skip_round,
)
from hierfedcea.core.clustering import flip_backs
from hierfedcea.errors import ConfigError
from hierfedcea.strategies.records import (
    FACILITY_RECORD,
    arrays_to_record,
    config_str,
    record_to_arrays,
    weighted_metrics,
)
from hierfedcea.strategies.sampling import PURPOSE_EVALUATE, PURPOSE_TRAIN, sample_node_ids
from hierfedcea.tiers import Tier, TierMap

__all__ = ["HierFedCEA", "ReferenceFn"]

#: ``reference(global_tier, cluster_tiers, server_round) -> global-tier update direction``
#: (a vector in the layout order of the global tier): FLTrust's g_ref.
ReferenceFn = Callable[
    [Mapping[str, NDArray[np.floating]], Mapping[str, Mapping[str, NDArray[np.floating]]], int],
    NDArray[np.floating],
]

_STATE_FILE = "hierfedcea-state.npz"


def _describe_moves(moves: Iterable[Any], show: int = 6) -> str:
    """One line for a round's cluster moves: how many, and who went where (first few)."""
    moves = list(moves)
    who = ", ".join(f"{m.facility} {m.source}->{m.target}" for m in moves[:show])
    more = f", +{len(moves) - show} more" if len(moves) > show else ""
    return f"{len(moves)} cluster move{'s' if len(moves) != 1 else ''}: {who}{more}"


class HierFedCEA(Strategy):
    """Hierarchical federated averaging with trust-weighted global tier and cluster tiers.

    Parameters
    ----------
    tier_map : TierMap or mapping of str to str
        ``{parameter name: "global" | "cluster" | "local"}`` for the project's model.
    reference : ReferenceFn, optional
        Computes the trust reference g_ref each round; required when ``params.trust``.
        :class:`hierfedcea.strategies.reference.PhysicsReference` is the default of the
        CEA app.
    params : HierFedCEAParams, optional
        tau, minimum cluster size, refinement cadence, warm-up, trust on/off, mu.
    fraction_train : float
        Share of connected nodes sampled for training each round, in (0, 1].
    fraction_evaluate : float
        Share of nodes sampled by ``configure_evaluate``, in [0, 1].
    min_available_nodes : int
        Wait for at least this many connected nodes before sampling (also the smallest
        sample).
    seed : int
        Seed of the node samples (:func:`~hierfedcea.strategies.sampling.sample_node_ids`):
        the same seed samples the same nodes every run.
    query_timeout : float
        Seconds to wait for newcomers' identity replies.
    arrayrecord_key, configrecord_key : str
        Keys of the ArrayRecord and ConfigRecord in messages (Flower's defaults).
    """

    def __init__(
        self,
        tier_map: TierMap | Mapping[str, str],
        *,
        reference: ReferenceFn | None = None,
        params: HierFedCEAParams | None = None,
        fraction_train: float = 1.0,
        fraction_evaluate: float = 1.0,
        min_available_nodes: int = 2,
        seed: int = 0,
        query_timeout: float = 60.0,
        arrayrecord_key: str = "arrays",
        configrecord_key: str = "config",
    ) -> None:
        self.tier_map = tier_map if isinstance(tier_map, TierMap) else TierMap.from_dict(tier_map)
        self.params = params or HierFedCEAParams()
        if self.params.trust and reference is None:
            raise ConfigError(
                "trust weighting needs a reference update: pass reference=... "
                "(e.g. PhysicsReference) or params with trust=False"
            )
        if not 0.0 < fraction_train <= 1.0:
            raise ConfigError(f"fraction_train must be in (0, 1]. Found {fraction_train!r}")
        if not 0.0 <= fraction_evaluate <= 1.0:
            raise ConfigError(f"fraction_evaluate must be in [0, 1]. Found {fraction_evaluate!r}")
        if min_available_nodes < 1:
            raise ConfigError(f"min_available_nodes must be >= 1. Found {min_available_nodes!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ConfigError(f"seed must be an int >= 0. Found {seed!r}")
        self.reference = reference
        self.fraction_train = fraction_train
        self.fraction_evaluate = fraction_evaluate
        self.min_available_nodes = min_available_nodes
        self.seed = seed
        self.query_timeout = query_timeout
        self.arrayrecord_key = arrayrecord_key
        self.configrecord_key = configrecord_key
        self.state: StrategyState | None = None
        self.nodes: dict[int, tuple[str, str]] = {}  # node id -> (facility id, crop family)
        self._report: RoundReport | None = None

    # ------------------------------------------------------------------ Strategy API
    def summary(self) -> None:
        """Log the configuration."""
        sizes = {t.value: len(self.tier_map.names(t)) for t in Tier}
        log(INFO, "\t├──> HierFedCEA: tensors per tier %s", sizes)
        log(INFO, "\t└──> params %s", self.params.to_dict())

    def configure_train(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """One message per sampled node: global tier + that node's cluster tier."""
        self._ensure_state(arrays)
        node_ids = self._sample(grid, self.fraction_train, server_round, PURPOSE_TRAIN)
        if server_round > 1:
            self._identify(grid, [n for n in node_ids if n not in self.nodes], config)
        cfg = dict(config)
        cfg.update({"server-round": server_round, "proximal-mu": self.params.proximal_mu})
        return self._messages(node_ids, cfg, MessageType.TRAIN)

    def aggregate_train(
        self, server_round: int, replies: Iterable[Message]
    ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        """Aggregate tier 1 (trust-weighted) and tier 2 (per cluster); refine clusters."""
        state = self._require_state()
        core_replies: list[Reply] = []
        contents: dict[str, RecordDict] = {}
        for msg in replies:
            if msg.has_error():
                log(
                    WARNING,
                    "node %s replied with an error: %s",
                    msg.metadata.src_node_id,
                    msg.error.reason,
                )
                continue
            reply = self._to_reply(msg)
            core_replies.append(reply)
            fid = reply.metrics.get(FACILITY_ID)
            if isinstance(fid, str):
                contents[fid] = msg.content
        while state.round < server_round - 1:  # rounds whose aggregation never ran here
            state, _ = skip_round(state, f"round {state.round + 1} was not aggregated")
        try:
            g_ref = self._reference(state, server_round)
            new_state, report = aggregate_round(state, core_replies, g_ref, self.params)
        except Exception as err:  # one round's failure must not end the job: keep the state
            log(ERROR, "round %d: aggregation failed, state kept:\n%s", server_round, format_exc())
            new_state, report = skip_round(state, f"{type(err).__name__}: {err}")
        self.state, self._report = new_state, report
        for outcome in report.outcomes:
            if not outcome.accepted:
                log(WARNING, "round %d: %s", server_round, outcome.reason)
        if report.moves:
            log(INFO, "round %d: %s", server_round, _describe_moves(report.moves))
        accepted = [contents[f] for f in report.accepted if f in contents]
        metrics = self._round_metrics(report, accepted)
        return self._snapshot(), metrics

    def configure_evaluate(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """Send each sampled facility its current tiers for evaluation."""
        if self.fraction_evaluate == 0.0:
            return []
        self._ensure_state(arrays)
        node_ids = self._sample(grid, self.fraction_evaluate, server_round, PURPOSE_EVALUATE)
        self._identify(grid, [n for n in node_ids if n not in self.nodes], config)
        cfg = dict(config)
        cfg["server-round"] = server_round
        return self._messages(node_ids, cfg, MessageType.EVALUATE)

    def aggregate_evaluate(
        self, server_round: int, replies: Iterable[Message]
    ) -> MetricRecord | None:
        """Example-weighted mean of the facilities' evaluation metrics."""
        good = [m.content for m in replies if not m.has_error() and m.has_content()]
        metrics = weighted_metrics(good)
        return MetricRecord(dict(metrics)) if metrics else None

    # ------------------------------------------------------------------ state
    def save_state(self, directory: Path) -> None:
        """Save the whole state (round, tiers, cluster models, assignment) atomically."""
        Path(directory).mkdir(parents=True, exist_ok=True)
        self._require_state().save(Path(directory) / _STATE_FILE)

    def load_state(self, directory: Path) -> int:
        """Restore a saved state; return the last completed round."""
        self.state = StrategyState.load(Path(directory) / _STATE_FILE)
        self.tier_map = self.state.layout.tier_map
        return int(self.state.round)

    def last_report(self) -> dict[str, Any]:
        """What the last ``aggregate_train`` did (trust scores, clusters, moves, rejections).

        ``moves_total`` and ``flip_backs_total`` count the run's refinement moves so far and
        those that returned a facility to the cluster it had last left.
        """
        if self._report is None:
            return {}
        history = self._require_state().history
        flips = sum(
            len(flip_backs([m for e in history[:i] for m in e.moves], h.moves))
            for i, h in enumerate(history)
        )
        moves = sum(len(h.moves) for h in history)
        return {**self._report.to_dict(), "moves_total": moves, "flip_backs_total": flips}

    # ------------------------------------------------------------------ helpers
    def _ensure_state(self, arrays: ArrayRecord) -> None:
        if self.state is not None:
            return
        tiers = {t.value for t in Tier}
        named: dict[str, NDArray[np.floating]] = {}
        for key, value in record_to_arrays(arrays).items():
            prefix, sep, rest = key.partition("/")
            named[rest if sep and prefix in tiers else key] = np.asarray(value)
        self.state = StrategyState.initial(self.tier_map, named)

    def _reference(self, state: StrategyState, server_round: int) -> NDArray[np.float64] | None:
        """g_ref of the round; NaNs (``no-reference``) if the reference itself fails."""
        if not (self.params.trust and self.reference is not None):
            return None
        size = state.layout.size(Tier.GLOBAL)
        try:
            return np.asarray(
                self.reference(state.global_tier, state.cluster_tiers, server_round),
                dtype=np.float64,
            )
        except Exception as err:  # a poisoned model must not end the job: no trust this round
            log(WARNING, "round %d: the trust reference failed (%s)", server_round, err)
            return np.full(size, np.nan)

    def _require_state(self) -> StrategyState:
        if self.state is None:
            raise ConfigError("HierFedCEA has no state yet: configure_train must run first")
        return self.state

    def _sample(self, grid: Grid, fraction: float, server_round: int, purpose: int) -> list[int]:
        total = len(list(grid.get_node_ids()))
        size = max(int(total * fraction), min(self.min_available_nodes, total) or 1)
        return sample_node_ids(
            grid,
            size=size,
            min_available_nodes=self.min_available_nodes,
            seed=self.seed,
            server_round=server_round,
            purpose=purpose,
        )

    def _identify(self, grid: Grid, node_ids: list[int], config: ConfigRecord) -> None:
        """Ask facilities not seen yet who they are (facility id, crop family)."""
        if not node_ids:
            return
        queries = [
            Message(
                content=RecordDict({self.configrecord_key: ConfigRecord(dict(config))}),
                message_type=MessageType.QUERY,
                dst_node_id=n,
            )
            for n in node_ids
        ]
        for reply in grid.send_and_receive(queries, timeout=self.query_timeout):
            if reply.has_error() or not reply.has_content():
                continue
            fac = reply.content.config_records.get(FACILITY_RECORD)
            fid, family = config_str(fac, FACILITY_ID), config_str(fac, CROP_FAMILY)
            if fid is not None and family is not None:
                self.nodes[reply.metadata.src_node_id] = (fid, family)

    def _movers(self, kind: str) -> set[str]:
        """Facilities to hand off (smoothed rule): those the last refinement moved."""
        if kind != MessageType.TRAIN or self.params.refinement != "smoothed":
            return set()
        return {m.facility for m in self._report.moves} if self._report is not None else set()

    def _messages(self, node_ids: list[int], cfg: dict[str, Any], kind: str) -> list[Message]:
        """One message per node; members of a cluster share one content (as FedAvg's do).

        Under the smoothed refinement rule a facility moved by the last refinement gets
        ``cluster-moved = 1`` in its config (it re-fits its local tier: the handoff).
        """
        state = self._require_state()
        movers = self._movers(kind)
        configs = {False: ConfigRecord(cfg), True: ConfigRecord({**cfg, "cluster-moved": 1})}
        contents: dict[object, RecordDict] = {}
        messages = []
        for node_id in node_ids:
            fid, family = self.nodes.get(node_id, (None, None))
            moved = fid in movers
            key: tuple[str, str | None, bool] = ("new", family, moved)
            if fid is not None and fid in state.registry:
                key = ("known", state.registry[fid].cluster, moved)
            if key not in contents:
                arrays = arrays_for(state, fid, family, params=self.params)
                contents[key] = RecordDict(
                    {
                        self.arrayrecord_key: arrays_to_record(arrays),
                        self.configrecord_key: configs[moved],
                    }
                )
            messages.append(Message(content=contents[key], message_type=kind, dst_node_id=node_id))
        return messages

    def _to_reply(self, msg: Message) -> Reply:
        content = msg.content
        source = f"node {msg.metadata.src_node_id}"
        arrays: dict[str, object] = {}
        for arec in content.array_records.values():
            arrays.update(record_to_arrays(arec, strict=False))
        metrics: dict[str, object] = {}
        for mrec in content.metric_records.values():
            metrics.update(dict(mrec))
        fac = content.config_records.get(FACILITY_RECORD)
        for key in (FACILITY_ID, CROP_FAMILY):
            value = config_str(fac, key)
            if value is not None:
                metrics[key] = value
        fid, family = metrics.get(FACILITY_ID), metrics.get(CROP_FAMILY)
        if isinstance(fid, str) and isinstance(family, str):
            self.nodes.setdefault(msg.metadata.src_node_id, (fid, family))
        return Reply(arrays=arrays, metrics=metrics, source=source)

    def _round_metrics(self, report: RoundReport, accepted: list[RecordDict]) -> MetricRecord:
        scores = [o.trust_score for o in report.outcomes if o.trust_score is not None]
        out: dict[str, int | float | list[int] | list[float]] = {
            "accepted": len(report.accepted),
            "rejected": len(report.rejected),
            "clusters": sum(1 for s in report.cluster_sizes.values() if s > 0),
            "moves": len(report.moves),
            "flip-backs": len(report.flip_backs),
            "global-kept": int(report.global_kept),
        }
        totals = self.last_report()
        out["moves-total"] = int(totals.get("moves_total", 0))
        out["flip-backs-total"] = int(totals.get("flip_backs_total", 0))
        if scores:
            out["trust-mean"] = float(np.mean(scores))
            out["trust-min"] = float(np.min(scores))
        out.update(weighted_metrics(accepted))
        return MetricRecord(out)

    def _snapshot(self) -> ArrayRecord:
        """Global tier and every cluster model (``"cluster:<id>/<name>"``), for Result.arrays."""
        state = self._require_state()
        arrays: dict[str, NDArray[np.floating]] = {
            f"{Tier.GLOBAL.value}/{n}": a for n, a in state.global_tier.items()
        }
        for cid, tier in state.cluster_tiers.items():
            arrays.update({f"cluster:{cid}/{n}": a for n, a in tier.items()})
        return arrays_to_record(arrays)
