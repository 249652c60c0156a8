"""A facility's state on its own disk, by round: what lets a killed run resume exactly.

Flower's ``context.state`` dies with the simulation process (and with a SuperNode).  When the
run has a place for facility stores (the node's ``store-dir``, or the run's ``output-dir``;
:func:`~hierfedcea.clients.store.store_base`), each facility writes its
:class:`~hierfedcea.clients.state.FacilityState` for a job after every round it trains, as
one file per round in its :class:`~hierfedcea.clients.store.FacilityStore`::

    <base>/<facility id>/<job name>/state-r<round>.npz

(local tier, algorithm state such as SCAFFOLD's ``c_k``, cumulative steps, rounds, the
privacy ledger, and the run key).  The server never reads it.

Loading for round ``t`` takes the newest version of a round ``< t`` (``<= T`` for the final
evaluation after round T): in an uninterrupted run that is simply the last one; after a crash
and a resume from the server's checkpoint of round R, it is the facility's state as of R,
whatever the facility did in the rounds that were lost.  The privacy ledger, however, always
comes from the newest version: updates released in lost rounds left the facility, so they
stay counted (epsilon never resets; a resumed run reports at least what an uninterrupted one
would, more when releases were lost).

Versions kept: the newest, and the newest of a round ``<= checkpoint-round`` (the round of
the server's last checkpoint, sent with every message once there is one); older ones are
removed, so a store holds at most two versions per job.  A version whose run key differs
from the message's belongs to another run (a node-local store outlives runs): it is cleared.
"""

from __future__ import annotations

import json
import re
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

_VERSION = re.compile(r"^state-r(\d{6})\.npz$")


def _name(server_round: int) -> str:
    return f"state-r{server_round:06d}"


def _pack(fs: FacilityState, server_round: int, run_key: str) -> dict[str, NDArray[Any]]:
    meta = {
        "round": int(server_round),
        "local_steps": int(fs.local_steps),
        "rounds": int(fs.rounds),
        "ledger": fs.ledger.to_dict() if fs.ledger is not None else None,
        "run_key": run_key,
    }
    out: dict[str, NDArray[Any]] = {
        "__meta__": np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)
    }
    out.update({f"local:{k}": np.asarray(v) for k, v in fs.local.items()})
    out.update({f"extra:{k}": np.asarray(v) for k, v in fs.extra.items()})
    return out


def _meta(arrays: Mapping[str, NDArray[Any]]) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(arrays["__meta__"].tobytes().decode("utf-8"))
    return data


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

    def load(self, up_to_round: int, run_key: str = "") -> FacilityState | None:
        """The state as of round ``up_to_round`` (None: nothing saved for a round that early).

        The ledger is the newest saved one.  A store of another run (``run_key`` given and
        different) is cleared first.
        """
        versions = self.versions()
        if not versions:
            return None
        newest = self.store.load_arrays(_name(versions[-1]))
        if newest is None:
            return None
        if run_key and _meta(newest).get("run_key") != run_key:
            self.store.clear()
            return None
        ledger_data = _meta(newest).get("ledger")
        ledger = PrivacyLedger.from_dict(ledger_data) if ledger_data else None
        early = [r for r in versions if r <= up_to_round]
        if not early:
            return FacilityState(ledger=ledger)
        arrays = newest if early[-1] == versions[-1] else self.store.load_arrays(_name(early[-1]))
        if arrays is None:
            return FacilityState(ledger=ledger)
        meta = _meta(arrays)
        return FacilityState(
            local={k[6:]: v for k, v in arrays.items() if k.startswith("local:")},
            extra={k[6:]: v for k, v in arrays.items() if k.startswith("extra:")},
            local_steps=int(meta["local_steps"]),
            rounds=int(meta["rounds"]),
            ledger=ledger,
        )

    def save(
        self, fs: FacilityState, server_round: int, keep_from: int = 0, run_key: str = ""
    ) -> None:
        """Save ``fs`` as the state after ``server_round``; prune (see the module docstring)."""
        self.store.save_arrays(_name(server_round), _pack(fs, server_round, run_key))
        versions = self.versions()
        keep = {versions[-1]}
        early = [r for r in versions if r <= keep_from]
        if early:
            keep.add(early[-1])
        for r in versions:
            if r not in keep:
                self.store.path(_name(r), ".npz").unlink(missing_ok=True)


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
