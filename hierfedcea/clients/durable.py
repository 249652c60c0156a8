"""A facility's state on its own disk, by round: what lets a killed run resume exactly.

Flower's ``context.state`` dies with the simulation process (and with a SuperNode).  When the
run has a place for facility stores (the node's ``store-dir``, or the run's ``output-dir``;
:func:`~hierfedcea.clients.store.store_base`), each facility writes its
:class:`~hierfedcea.clients.state.FacilityState` for a job after every round it trains, as
one file per round in its :class:`~hierfedcea.clients.store.FacilityStore`::

    <base>/<facility id>/<job name>/state-r<round>.json

(local tier, algorithm state such as SCAFFOLD's ``c_k``, cumulative steps, rounds, the
privacy ledger, and the run key; arrays as lists of floats with their shapes and dtypes,
exact for float32 and float64).  Written atomically (temporary file, then rename), not
fsynced: it survives a crash of the process, as the rounds it records do.  The server never
reads it.

Loading for round ``t`` takes the newest version of a round ``< t`` (``<= T`` for the final
evaluation after round T): in an uninterrupted run that is simply the last one; after a crash
and a resume from the server's checkpoint of round R, it is the facility's state as of R,
whatever the facility did in the rounds that were lost.  The privacy ledger, however, always
comes from the newest version: updates released in lost rounds left the facility, so they
stay counted (epsilon never resets; a resumed run reports at least what an uninterrupted one
would, more when releases were lost).

Versions kept: the one just saved, and the newest of a round ``<= checkpoint-round`` (the
round of the server's last checkpoint, sent with every message once there is one); the
others are removed — older ones, and those of later rounds, which belong to rounds that were
lost and are being run again (their ledger was carried into the one just saved) — so a store
holds at most two versions per job.  A version whose run key differs
from the message's belongs to another run (a node-local store outlives runs): it is cleared.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.clients.state import FacilityState
from hierfedcea.clients.store import STORE_DIR_KEY, FacilityStore, store_base
from hierfedcea.privacy.ledger import PrivacyLedger

__all__ = ["DurableState", "durable_state"]

_VERSION = re.compile(r"^state-r(\d{6})\.json$")


def _name(server_round: int) -> str:
    return f"state-r{server_round:06d}"


def _encode(arrays: Mapping[str, NDArray[Any]]) -> dict[str, Any]:
    out = {}
    for name, a in arrays.items():
        arr = np.asarray(a)
        out[name] = {
            "dtype": str(arr.dtype),
            "shape": list(arr.shape),
            "data": arr.ravel().tolist(),
        }
    return out


def _decode(data: Mapping[str, Any]) -> dict[str, NDArray[Any]]:
    return {
        name: np.asarray(v["data"], dtype=np.dtype(v["dtype"])).reshape(v["shape"])
        for name, v in data.items()
    }


@dataclass(frozen=True)
class DurableState:
    """One facility's versioned state for one job (see the module docstring)."""

    store: FacilityStore

    def versions(self) -> list[int]:
        """Rounds with a saved version, ascending."""
        d = self.store.directory
        if not d.is_dir():
            return []
        found = (_VERSION.match(p.name) for p in d.iterdir())
        return sorted(int(m.group(1)) for m in found if m)

    def _read(self, server_round: int) -> dict[str, Any] | None:
        try:
            data: dict[str, Any] = json.loads(
                self.store.path(_name(server_round), ".json").read_text(encoding="utf-8")
            )
        except (OSError, json.JSONDecodeError):
            return None
        return data

    def load(self, up_to_round: int, run_key: str = "") -> FacilityState | None:
        """The state as of round ``up_to_round`` (None: nothing saved for a round that early).

        The ledger is the newest saved one.  A store of another run (``run_key`` given and
        different) is cleared first.
        """
        versions = self.versions()
        newest = self._read(versions[-1]) if versions else None
        if newest is None:
            return None
        if run_key and newest.get("run_key") != run_key:
            self.store.clear()
            return None
        ledger = PrivacyLedger.from_dict(newest["ledger"]) if newest.get("ledger") else None
        early = [r for r in versions if r <= up_to_round]
        data = None
        if early:
            data = newest if early[-1] == versions[-1] else self._read(early[-1])
        if data is None:
            return FacilityState(ledger=ledger)
        return FacilityState(
            local=_decode(data["local"]),
            extra=_decode(data["extra"]),
            local_steps=int(data["local_steps"]),
            rounds=int(data["rounds"]),
            ledger=ledger,
        )

    def save(
        self, fs: FacilityState, server_round: int, keep_from: int = 0, run_key: str = ""
    ) -> None:
        """Save ``fs`` as the state after ``server_round``; prune (see the module docstring)."""
        data = {
            "round": int(server_round),
            "local": _encode(fs.local),
            "extra": _encode(fs.extra),
            "local_steps": int(fs.local_steps),
            "rounds": int(fs.rounds),
            "ledger": fs.ledger.to_dict() if fs.ledger is not None else None,
            "run_key": run_key,
        }
        target = self.store.path(_name(server_round), ".json")
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                json.dump(data, fh)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        versions = self.versions()
        keep = {int(server_round)}  # versions of later rounds are of rounds being re-run
        early = [r for r in versions if r <= keep_from]
        if early:
            keep.add(early[-1])
        for r in versions:
            if r not in keep:
                self.store.path(_name(r), ".json").unlink(missing_ok=True)


def durable_state(
    node_config: Mapping[str, Any],
    output_dir: str,
    run_id: int,
    facility_id: str,
    job_name: str,
) -> DurableState | None:
    """The facility's durable state store for a job, or None where the run has no place for it.

    There is one when the node has a ``store-dir`` or the run an ``output-dir``; otherwise
    (tests, throwaway runs) the facility keeps its state in ``context.state`` only.
    """
    if not node_config.get(STORE_DIR_KEY) and not output_dir:
        return None
    base = store_base(node_config, output_dir or None, run_id)
    return DurableState(FacilityStore(Path(base), facility_id, job_name))
