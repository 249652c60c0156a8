"""Local-Only: every facility trains on its own data; nothing is aggregated or shared.

It still runs through Flower's simulation engine, with the same local training, rounds and
closed-loop evaluation as the federated methods, so that the comparison differs only in
what is shared (nothing). Messages carry an empty ArrayRecord; facilities keep their whole
model in their own state.
"""

from __future__ import annotations

from collections.abc import Iterable
from logging import INFO

from flwr.app import ArrayRecord, ConfigRecord, Message, MessageType, MetricRecord, RecordDict
from flwr.serverapp import Grid
from flwr.serverapp.strategy import Strategy
from flwr.serverapp.strategy.strategy_utils import sample_nodes
from flwr.supercore import log

from hierfedcea.errors import ConfigError
from hierfedcea.strategies.records import weighted_metrics

__all__ = ["LocalOnly"]


class LocalOnly(Strategy):
    """Tell every facility to train locally; aggregate only metrics.

    Parameters
    ----------
    min_available_nodes : int
        Wait for at least this many connected nodes.
    """

    def __init__(self, min_available_nodes: int = 1) -> None:
        if min_available_nodes < 1:
            raise ConfigError(f"min_available_nodes must be >= 1. Found {min_available_nodes!r}")
        self.min_available_nodes = min_available_nodes

    def summary(self) -> None:
        """Log the configuration."""
        log(INFO, "\t└──> Local-Only: no parameters are shared")

    def _messages(self, config: ConfigRecord, grid: Grid, kind: str) -> list[Message]:
        total = len(list(grid.get_node_ids()))
        node_ids, _ = sample_nodes(grid, self.min_available_nodes, total)
        return [
            Message(
                content=RecordDict({"arrays": ArrayRecord(), "config": ConfigRecord(dict(config))}),
                message_type=kind,
                dst_node_id=n,
            )
            for n in sorted(node_ids)
        ]

    def configure_train(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """Every node trains locally."""
        config["server-round"] = server_round
        return self._messages(config, grid, MessageType.TRAIN)

    def aggregate_train(
        self, server_round: int, replies: Iterable[Message]
    ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        """No parameters; example-weighted mean of the metrics."""
        metrics = weighted_metrics([m.content for m in replies if not m.has_error()])
        return None, (MetricRecord(dict(metrics)) if metrics else None)

    def configure_evaluate(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """Every node evaluates its own model."""
        config["server-round"] = server_round
        return self._messages(config, grid, MessageType.EVALUATE)

    def aggregate_evaluate(
        self, server_round: int, replies: Iterable[Message]
    ) -> MetricRecord | None:
        """Example-weighted mean of the metrics."""
        metrics = weighted_metrics([m.content for m in replies if not m.has_error()])
        return MetricRecord(dict(metrics)) if metrics else None
