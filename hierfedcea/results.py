"""Writing and reading run outputs: resolved config, per-round lines, final per-facility metrics.

Layout of one job's directory::

    config.json          the resolved RunConfig (flat run_config keys) and run metadata
    rounds.jsonl         one JSON object per round, appended and flushed as the round ends
    final.json           final per-facility metrics and the fleet summary
    checkpoint/          the strategy's saved state (when it has one)

Appending and flushing each round means a crash of the run loses at most the round in flight;
``final.json`` and ``config.json`` are written atomically (temporary file, then rename).
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "JobRecorder",
    "atomic_write_json",
    "fleet_summary",
    "read_final",
    "read_rounds",
]


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None  # JSON has no NaN/Inf; None marks "not available"
    return value


def atomic_write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` via a temporary file and ``os.replace``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            json.dump(_jsonable(data), fh, indent=1)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def fleet_summary(
    per_facility: Mapping[str, Mapping[str, float]], keys: Sequence[str] = ()
) -> dict[str, float]:
    """Mean, worst (max) and count over facilities for each metric key.

    Parameters
    ----------
    per_facility : mapping
        ``{facility_id: {metric: value}}``.
    keys : sequence of str
        Metrics to summarise (default: every key of the first facility).
    """
    if not per_facility:
        return {}
    names = list(keys) or list(next(iter(per_facility.values())))
    out: dict[str, float] = {"num-facilities": float(len(per_facility))}
    for key in names:
        values = np.array(
            [m[key] for m in per_facility.values() if key in m and m[key] is not None], dtype=float
        )
        values = values[np.isfinite(values)]
        if values.size:
            out[f"{key}.mean"] = float(values.mean())
            out[f"{key}.max"] = float(values.max())
    return out


@dataclass
class JobRecorder:
    """Append-only recorder of one job's outputs.

    Parameters
    ----------
    directory : Path
        The job's output directory (created).
    """

    directory: Path
    _rounds: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        self.directory.mkdir(parents=True, exist_ok=True)

    def write_config(self, data: Mapping[str, Any]) -> None:
        """Write ``config.json``."""
        atomic_write_json(self.directory / "config.json", data)

    def append_round(self, data: Mapping[str, Any]) -> None:
        """Append one round to ``rounds.jsonl`` and flush it to the OS.

        Flushed, not fsynced: a crash of the run loses nothing already written; only a crash
        of the machine itself could (an fsync per round would cost more than the round).
        """
        if self._rounds is None:
            self._rounds = (self.directory / "rounds.jsonl").open("a", encoding="utf-8")
        self._rounds.write(json.dumps(_jsonable(data)) + "\n")
        self._rounds.flush()

    def truncate_rounds_after(self, last_round: int) -> None:
        """Drop lines of rounds after ``last_round`` (used when resuming from a checkpoint)."""
        path = self.directory / "rounds.jsonl"
        if not path.exists():
            return
        kept = [r for r in read_rounds(self.directory) if int(r.get("round", 0)) <= last_round]
        with path.open("w", encoding="utf-8") as fh:
            for r in kept:
                fh.write(json.dumps(r) + "\n")

    def write_final(self, data: Mapping[str, Any]) -> None:
        """Write ``final.json``."""
        atomic_write_json(self.directory / "final.json", data)

    def close(self) -> None:
        """Close the per-round file."""
        if self._rounds is not None:
            self._rounds.close()
            self._rounds = None


def read_rounds(directory: Path) -> list[dict[str, Any]]:
    """Read ``rounds.jsonl`` (a torn last line from a crash is skipped)."""
    path = Path(directory) / "rounds.jsonl"
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def read_final(directory: Path) -> dict[str, Any]:
    """Read ``final.json``."""
    data: dict[str, Any] = json.loads((Path(directory) / "final.json").read_text(encoding="utf-8"))
    return data
