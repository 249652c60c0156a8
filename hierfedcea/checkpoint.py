"""A job's checkpoint: the model the engine holds and the strategy's own state, after a round.

Layout under a job's ``checkpoint/`` directory::

    latest.json              {"round": R, "dir": "round-000R"}  (written last, atomically)
    round-000R/arrays.npz    the job's current ArrayRecord (what the next configure_train gets)
    round-000R/strategy/     the strategy's own files (``Checkpointable.save_state``), if any

A checkpoint is written into a fresh temporary directory, renamed to ``round-<R>``, and only
then does ``latest.json`` point at it; older round directories are removed afterwards.  A
crash at any moment therefore leaves ``latest.json`` naming a complete checkpoint (or none).
Every strategy gets the first part (Flower's stateless FedAvg family needs no more); the
ones with state of their own (HierFedCEA's tiers and clusters, SCAFFOLD's control variate)
implement :class:`Checkpointable`.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from flwr.app import ArrayRecord
from flwr.serverapp.strategy import Strategy

from hierfedcea.errors import HierFedCEAError
from hierfedcea.results import atomic_write_json
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays

__all__ = [
    "Checkpointable",
    "checkpoint_arrays",
    "latest_round",
    "load_checkpoint",
    "save_checkpoint",
]

_LATEST = "latest.json"


@runtime_checkable
class Checkpointable(Protocol):
    """A strategy whose whole state can be saved and restored."""

    def save_state(self, directory: Path) -> None:
        """Save the state under ``directory``."""

    def load_state(self, directory: Path) -> int:
        """Restore the state saved under ``directory``; return the last completed round."""


def save_checkpoint(
    directory: Path, server_round: int, arrays: ArrayRecord, strategy: Strategy
) -> None:
    """Write the checkpoint of ``server_round`` under ``directory`` (see the module docstring)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    name = f"round-{server_round:06d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=directory))
    try:
        with (tmp / "arrays.npz").open("wb") as fh:
            np.savez(fh, **record_to_arrays(arrays))  # type: ignore[arg-type]
            fh.flush()
            os.fsync(fh.fileno())
        if isinstance(strategy, Checkpointable):
            strategy.save_state(tmp / "strategy")
        target = directory / name
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_json(directory / _LATEST, {"round": server_round, "dir": name})
    for old in directory.iterdir():
        if old.is_dir() and old.name != name:
            shutil.rmtree(old, ignore_errors=True)


def latest_round(directory: Path) -> int:
    """The round of the checkpoint under ``directory`` (0: none)."""
    path = Path(directory) / _LATEST
    if not path.exists():
        return 0
    return int(json.loads(path.read_text(encoding="utf-8"))["round"])


def checkpoint_arrays(directory: Path) -> tuple[int, ArrayRecord, Path] | None:
    """The round, the arrays and the folder of the checkpoint under ``directory`` (or None).

    Raises
    ------
    HierFedCEAError
        If ``latest.json`` names a checkpoint without its arrays.
    """
    directory = Path(directory)
    path = directory / _LATEST
    if not path.exists():
        return None
    meta = json.loads(path.read_text(encoding="utf-8"))
    server_round, folder = int(meta["round"]), directory / str(meta["dir"])
    if not (folder / "arrays.npz").exists():
        raise HierFedCEAError(f"checkpoint {folder} is incomplete (no arrays.npz)")
    with np.load(folder / "arrays.npz", allow_pickle=False) as data:
        arrays = arrays_to_record({k: data[k] for k in data.files})
    return server_round, arrays, folder


def load_checkpoint(directory: Path, strategy: Strategy) -> tuple[int, ArrayRecord] | None:
    """Restore ``strategy`` from the checkpoint under ``directory``.

    Returns
    -------
    (int, ArrayRecord) or None
        The checkpoint's round and the job's arrays; None if there is no checkpoint.

    Raises
    ------
    HierFedCEAError
        If ``latest.json`` names a checkpoint that is incomplete, or the strategy's saved
        round disagrees with it.
    """
    found = checkpoint_arrays(directory)
    if found is None:
        return None
    server_round, arrays, folder = found
    if isinstance(strategy, Checkpointable):
        saved = strategy.load_state(folder / "strategy")
        if saved != server_round:
            raise HierFedCEAError(
                f"checkpoint {folder}: the strategy's state is of round {saved}, not {server_round}"
            )
    return server_round, arrays
