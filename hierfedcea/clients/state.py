"""What a facility remembers between rounds, per job, in Flower's ``context.state``.

``context.state`` is a RecordDict that Flower keeps per node and run (in simulation it is
shipped to the Ray worker on every call, so it stays small). For job ``j`` it holds:

``job<j>.local``    ConfigRecord — the local-tier parameters (never sent to the server)
``job<j>.extra``    ConfigRecord — algorithm state (SCAFFOLD's control variate c_k)
``job<j>.meta``     ConfigRecord — cumulative local steps, rounds taken part in, privacy ledger

Arrays are stored as flat float lists with their shapes (a ConfigRecord of lists is ~8x
cheaper to build than an ArrayRecord, which serialises every array with ``np.save``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from flwr.app import ConfigRecord, Context, RecordDict
from numpy.typing import NDArray

from hierfedcea.privacy.ledger import PrivacyLedger

__all__ = ["FacilityState", "load_state", "save_state"]

Arrays = dict[str, NDArray[Any]]


@dataclass
class FacilityState:
    """A facility's memory for one job.

    Attributes
    ----------
    local : dict of str to ndarray
        Local-tier parameters (empty before the first round).
    extra : dict of str to ndarray
        Algorithm state (e.g. SCAFFOLD's c_k).
    local_steps : int
        Cumulative local training steps (reported to the server for cold start).
    rounds : int
        Rounds this facility has trained in.
    ledger : PrivacyLedger or None
        What it has released so far (DP modes).
    """

    local: Arrays = field(default_factory=dict)
    extra: Arrays = field(default_factory=dict)
    local_steps: int = 0
    rounds: int = 0
    ledger: PrivacyLedger | None = None


def _key(job: int, part: str) -> str:
    return f"job{job}.{part}"


def _pack(arrays: Arrays) -> ConfigRecord:
    record: dict[str, Any] = {}
    for name, a in arrays.items():
        arr = np.asarray(a, dtype=np.float32)
        record[f"{name}:data"] = [float(v) for v in arr.ravel()]
        record[f"{name}:shape"] = [int(d) for d in arr.shape]
    return ConfigRecord(record)


def _unpack(record: ConfigRecord | None) -> Arrays:
    if record is None:
        return {}
    out: Arrays = {}
    for key in record:
        name, _, part = str(key).rpartition(":")
        if part == "data":
            shape = tuple(int(d) for d in record[f"{name}:shape"])  # type: ignore[union-attr]
            out[name] = np.asarray(record[key], dtype=np.float32).reshape(shape)
    return out


def _config(state: RecordDict, key: str) -> ConfigRecord | None:
    """``state[key]`` if it is a ConfigRecord, in one lookup.

    ``state.config_records`` rebuilds a view of every record: O(jobs) per call when the
    state holds many jobs' records.
    """
    record = state.get(key)
    return record if isinstance(record, ConfigRecord) else None


def load_state(context: Context, job: int) -> FacilityState:
    """The facility's state for ``job`` (empty on first contact)."""
    state = context.state
    local = _config(state, _key(job, "local"))
    extra = _config(state, _key(job, "extra"))
    meta = _config(state, _key(job, "meta"))
    ledger = None
    if meta is not None and str(meta.get("ledger", "")):
        ledger = PrivacyLedger.from_dict(json.loads(str(meta["ledger"])))
    return FacilityState(
        local=_unpack(local),
        extra=_unpack(extra),
        local_steps=int(meta["local-steps"]) if meta is not None else 0,  # type: ignore[arg-type]
        rounds=int(meta["rounds"]) if meta is not None else 0,  # type: ignore[arg-type]
        ledger=ledger,
    )


def save_state(context: Context, job: int, fs: FacilityState) -> None:
    """Store ``fs`` as the facility's state for ``job``."""
    context.state[_key(job, "local")] = _pack(fs.local)
    context.state[_key(job, "extra")] = _pack(fs.extra)
    meta: dict[str, Any] = {
        "local-steps": int(fs.local_steps),
        "rounds": int(fs.rounds),
        "ledger": json.dumps(fs.ledger.to_dict()) if fs.ledger is not None else "",
    }
    context.state[_key(job, "meta")] = ConfigRecord(meta)
