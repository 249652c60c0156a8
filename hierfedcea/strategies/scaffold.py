"""SCAFFOLD (Karimireddy et al., ICML 2020), server side, as a Flower Message-API strategy.

Flower ships no SCAFFOLD. The server keeps the global model ``x`` and the server control
variate ``c``, sends both, and receives each facility's trained parameters ``y_k`` and its
control-variate change ``Δc_k`` (option II of the paper: ``c_k^+ = c_k - c + (x - y_k)/(K η)``,
computed on the facility, which keeps ``c_k`` in its own state). Aggregation, with global
step size 1:

    x <- x + Σ_k w_k (y_k - x),        c <- c + (|S| / N) Σ_k w_k Δc_k

with ``w_k = n_k / Σ n`` (the paper uses the unweighted mean; example weights make round 1
— where every control variate is 0 — equal to FedAvg exactly, which a test checks). With
``use_control_variates=False`` the facilities get ``c = 0`` and send ``Δc = 0``: FedAvg.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from logging import INFO, WARNING
from pathlib import Path
from typing import Any

import numpy as np
from flwr.app import ArrayRecord, ConfigRecord, Message, MessageType, MetricRecord, RecordDict
from flwr.serverapp import Grid
from flwr.serverapp.strategy import Strategy
from flwr.supercore import log
from numpy.typing import NDArray

from hierfedcea.core.aggregation import weighted_mean
from hierfedcea.errors import ConfigError, ReplyRejectedError
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays, weighted_metrics
from hierfedcea.strategies.sampling import PURPOSE_EVALUATE, PURPOSE_TRAIN, sample_node_ids

__all__ = ["CONTROL_RECORD", "DELTA_CONTROL_RECORD", "Scaffold", "scaffold_update"]

#: ArrayRecord carrying the server control variate c (same keys as the model arrays).
CONTROL_RECORD = "scaffold-c"
#: ArrayRecord of a reply carrying the facility's control-variate change Δc_k.
DELTA_CONTROL_RECORD = "scaffold-dc"

Arrays = dict[str, NDArray[Any]]

_STATE_FILE = "scaffold-state.npz"


def scaffold_update(
    x: Mapping[str, NDArray[Any]],
    c: Mapping[str, NDArray[Any]],
    y: Sequence[Mapping[str, NDArray[Any]]],
    dc: Sequence[Mapping[str, NDArray[Any]]],
    num_examples: Sequence[float],
    num_total: int,
) -> tuple[Arrays, Arrays]:
    """One SCAFFOLD server step (pure numpy).

    Parameters
    ----------
    x, c : mapping of str to ndarray
        Global model and server control variate.
    y, dc : list of mappings
        Each participating facility's trained parameters and control-variate change.
    num_examples : list of float
        n_k of each participant (aggregation weights).
    num_total : int
        N, facilities in the federation (the ``|S|/N`` factor of the control update).
    """
    if not y or len(y) != len(dc) or len(y) != len(num_examples):
        raise ConfigError(
            f"need matching non-empty y, dc, n. Found {len(y)}, {len(dc)}, {len(num_examples)}"
        )
    new_x: Arrays = {}
    new_c: Arrays = {}
    share = len(y) / num_total
    for key, xk in x.items():
        new_x[key] = (
            weighted_mean(np.stack([yk[key] for yk in y]).reshape(len(y), -1), num_examples)
            .reshape(xk.shape)
            .astype(xk.dtype)
        )
        mean_dc = weighted_mean(np.stack([d[key] for d in dc]).reshape(len(dc), -1), num_examples)
        new_c[key] = (
            np.asarray(c[key], dtype=np.float64) + share * mean_dc.reshape(xk.shape)
        ).astype(xk.dtype)
    return new_x, new_c


class Scaffold(Strategy):
    """SCAFFOLD with full participation by default.

    Parameters
    ----------
    min_available_nodes : int
        Wait for at least this many connected nodes.
    fraction_train : float
        Share of nodes sampled each round, in (0, 1].
    use_control_variates : bool
        False sends c = 0 and ignores Δc (reduces to FedAvg).
    seed : int
        Seed of the node samples (:func:`~hierfedcea.strategies.sampling.sample_node_ids`).
    """

    def __init__(
        self,
        min_available_nodes: int = 2,
        fraction_train: float = 1.0,
        use_control_variates: bool = True,
        seed: int = 0,
    ) -> None:
        if not 0.0 < fraction_train <= 1.0:
            raise ConfigError(f"fraction_train must be in (0, 1]. Found {fraction_train!r}")
        self.min_available_nodes = min_available_nodes
        self.fraction_train = fraction_train
        self.use_control_variates = use_control_variates
        self.seed = seed
        self.control: Arrays | None = None
        self.num_total = 0
        self.round = 0

    def summary(self) -> None:
        """Log the configuration."""
        log(INFO, "\t└──> SCAFFOLD (control variates: %s)", self.use_control_variates)

    def _messages(
        self, arrays: ArrayRecord, config: ConfigRecord, grid: Grid, kind: str, server_round: int
    ) -> list[Message]:
        x = record_to_arrays(arrays)
        if self.control is None:
            self.control = {k: np.zeros_like(v) for k, v in x.items()}
        total = len(list(grid.get_node_ids()))
        self.num_total = total
        size = max(1, int(total * self.fraction_train))
        purpose = PURPOSE_TRAIN if kind == MessageType.TRAIN else PURPOSE_EVALUATE
        node_ids = sample_node_ids(
            grid,
            size=size,
            min_available_nodes=self.min_available_nodes,
            seed=self.seed,
            server_round=server_round,
            purpose=purpose,
        )
        c = (
            self.control
            if self.use_control_variates
            else {k: np.zeros_like(v) for k, v in x.items()}
        )
        content = RecordDict(
            {
                "arrays": arrays,
                CONTROL_RECORD: arrays_to_record(c),
                "config": ConfigRecord(dict(config)),
            }
        )
        return [
            Message(content=content, message_type=kind, dst_node_id=n) for n in sorted(node_ids)
        ]

    def configure_train(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """Send x and c to the sampled facilities."""
        config["server-round"] = server_round
        self._x = record_to_arrays(arrays)
        return self._messages(arrays, config, grid, MessageType.TRAIN, server_round)

    def aggregate_train(
        self, server_round: int, replies: Iterable[Message]
    ) -> tuple[ArrayRecord | None, MetricRecord | None]:
        """Set x to the weighted mean of y_k and c += |S|/N mean Δc_k; skip bad replies."""
        assert self.control is not None
        self.round = server_round
        ys, dcs, ns, contents = [], [], [], []
        for msg in replies:
            if msg.has_error():
                continue
            try:
                y, dc, n = self._parse(msg)
            except ReplyRejectedError as err:
                log(
                    WARNING,
                    "SCAFFOLD: reply from node %s rejected: %s",
                    msg.metadata.src_node_id,
                    err,
                )
                continue
            ys.append(y)
            dcs.append(dc)
            ns.append(n)
            contents.append(msg.content)
        if not ys:
            return None, None
        new_x, new_c = scaffold_update(self._x, self.control, ys, dcs, ns, self.num_total)
        if self.use_control_variates:
            self.control = new_c
        metrics = weighted_metrics(contents)
        return arrays_to_record(new_x), MetricRecord(dict(metrics)) if metrics else None

    def _parse(self, msg: Message) -> tuple[Arrays, Arrays, float]:
        content = msg.content
        if (
            "arrays" not in content.array_records
            or DELTA_CONTROL_RECORD not in content.array_records
        ):
            raise ReplyRejectedError("missing 'arrays' or 'scaffold-dc'")
        y = record_to_arrays(content.array_records["arrays"])
        dc = record_to_arrays(content.array_records[DELTA_CONTROL_RECORD])
        for name, part in (("arrays", y), ("scaffold-dc", dc)):
            if set(part) != set(self._x):
                raise ReplyRejectedError(f"{name} keys {sorted(part)} != {sorted(self._x)}")
            for k, v in part.items():
                if v.shape != self._x[k].shape or not np.isfinite(v).all():
                    raise ReplyRejectedError(
                        f"{name}[{k!r}] has a wrong shape or non-finite values"
                    )
        metrics = next(iter(content.metric_records.values()), None)
        raw = metrics.get("num-examples", 0.0) if metrics is not None else 0.0
        n = float(raw) if isinstance(raw, int | float) else 0.0
        if not (np.isfinite(n) and n > 0):
            raise ReplyRejectedError(f"num-examples must be > 0. Found {n!r}")
        return y, dc, n

    def save_state(self, directory: Path) -> None:
        """Save the server control variate ``c`` and the round (a checkpoint)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        control = self.control or {}
        keys = json.dumps(list(control)).encode("utf-8")
        arrays = {f"c{i}": v for i, v in enumerate(control.values())}
        with (directory / _STATE_FILE).open("wb") as fh:
            np.savez(
                fh,
                __keys__=np.frombuffer(keys, dtype=np.uint8),
                __round__=np.array(self.round),
                **arrays,  # type: ignore[arg-type]
            )

    def load_state(self, directory: Path) -> int:
        """Restore what :meth:`save_state` saved; return its round."""
        with np.load(Path(directory) / _STATE_FILE, allow_pickle=False) as data:
            keys = json.loads(data["__keys__"].tobytes().decode("utf-8"))
            self.control = {k: data[f"c{i}"] for i, k in enumerate(keys)} or None
            self.round = int(data["__round__"])
        return self.round

    def configure_evaluate(
        self, server_round: int, arrays: ArrayRecord, config: ConfigRecord, grid: Grid
    ) -> Iterable[Message]:
        """Send the global model to every facility for evaluation."""
        config["server-round"] = server_round
        return self._messages(arrays, config, grid, MessageType.EVALUATE, server_round)

    def aggregate_evaluate(
        self, server_round: int, replies: Iterable[Message]
    ) -> MetricRecord | None:
        """Example-weighted mean of the metrics."""
        metrics = weighted_metrics([m.content for m in replies if not m.has_error()])
        return MetricRecord(dict(metrics)) if metrics else None
