"""A facility's own node-local store: what a facility keeps on its own disk.

Flower's ``context.state`` lives with the simulation process (or the SuperNode) and dies with
it; a facility also needs to keep things that are too large to ship with every message, or
that must survive a crash of the run. :class:`FacilityStore` is one directory per facility
and job on the facility's side. The server never reads it through Flower: in a deployment it
is on the facility's own machine (``--node-config "store-dir=..."``); in simulation every
node shares the machine, and only the experiment harness (the omniscient observer of a
simulation study) looks into it.

Layout::

    <base>/<facility id>/<job>/<name>.npys     arrays (atomic; see below)
    <base>/<facility id>/<job>/<name>.json     JSON documents (atomic)
    <base>/<facility id>/<job>/<name>.jsonl    append-only JSON lines

:func:`store_base` picks ``<base>``: the node's ``store-dir`` if configured, else
``<output-dir>/facility-store`` of the run, else a per-run directory under the user's cache.
Writes survive a crash of the process (atomic renames, whole lines), not of the machine (no
fsync: it would cost more than a round). Everything here is plain Python and numpy (no Flower
import).

An ``.npys`` file is a sequence of ``.npy`` records (:mod:`numpy.lib.format`): first a
unicode array of the names, then one array per name, in order. It round-trips every array
bit for bit like ``.npz``, but it is written and read without a zip archive. A facility's
on-policy window (10,000 rows), side by side on the 2-core reference machine: save 1.7 ms
instead of 2.3, load 0.7 ms instead of 2.3; every credible-protocol job does both in every
round.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.lib.format import read_array, write_array
from numpy.typing import NDArray

from hierfedcea.caches import node_cache_dir
from hierfedcea.errors import ConfigError
from hierfedcea.results import atomic_write_json

__all__ = ["STORE_DIR_KEY", "FacilityStore", "store_base"]

#: Node-config key of a facility's store directory (deployment).
STORE_DIR_KEY = "store-dir"

_ARRAYS = ".npys"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


def _check_name(kind: str, name: str) -> str:
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"{kind} must be a non-empty name of letters, digits, '.', '_' or '-'. Found {name!r}"
        )
    return name


def store_base(
    node_config: Mapping[str, Any], output_dir: str | os.PathLike[str] | None, run_id: int
) -> Path:
    """The base directory of the facility stores of a run.

    Parameters
    ----------
    node_config : mapping
        The node's configuration; ``store-dir`` (:data:`STORE_DIR_KEY`) wins if present.
    output_dir : path-like or None
        The run's output directory (``output-dir`` of the run config); the stores go in its
        ``facility-store`` sub-directory.
    run_id : int
        Flower's run id, for runs without an output directory.
    """
    given = node_config.get(STORE_DIR_KEY)
    if given:
        return Path(str(given)).expanduser().resolve()
    if output_dir:
        return Path(output_dir).expanduser().resolve() / "facility-store"
    return node_cache_dir() / "facility-store" / f"run-{int(run_id)}"


@dataclass(frozen=True)
class FacilityStore:
    """One facility's directory for one job.

    Parameters
    ----------
    base : Path
        Base directory of the run's stores (:func:`store_base`).
    facility_id : str
        The facility (``"F07"``).
    job : str
        The job's name or index (one directory per job: jobs never share state).
    """

    base: Path
    facility_id: str
    job: str

    def __post_init__(self) -> None:
        _check_name("facility_id", self.facility_id)
        _check_name("job", self.job)

    @property
    def directory(self) -> Path:
        """``<base>/<facility id>/<job>``."""
        return Path(self.base) / self.facility_id / self.job

    def path(self, name: str, suffix: str) -> Path:
        """Path of entry ``name`` with ``suffix`` (``.npys``, ``.json``, ``.jsonl``)."""
        return self.directory / f"{_check_name('entry name', name)}{suffix}"

    # ------------------------------------------------------------------ arrays
    def save_arrays(self, name: str, arrays: Mapping[str, NDArray[Any]]) -> None:
        """Write ``arrays`` as ``<name>.npys`` atomically (temporary file, then rename)."""
        target = self.path(name, _ARRAYS)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                write_array(fh, np.array(list(arrays), dtype=np.str_), allow_pickle=False)
                for value in arrays.values():
                    write_array(fh, np.asarray(value), allow_pickle=False)
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def load_arrays(self, name: str) -> dict[str, NDArray[Any]] | None:
        """The arrays saved as ``name``, or None if there are none."""
        target = self.path(name, _ARRAYS)
        if not target.exists():
            return None
        with target.open("rb") as fh:
            names = read_array(fh, allow_pickle=False)
            return {str(k): read_array(fh, allow_pickle=False) for k in names}

    # ------------------------------------------------------------------ JSON
    def write_json(self, name: str, data: Any) -> None:
        """Write ``data`` as ``<name>.json`` atomically."""
        atomic_write_json(self.path(name, ".json"), data)

    def read_json(self, name: str) -> Any | None:
        """The JSON document ``name``, or None if there is none."""
        target = self.path(name, ".json")
        if not target.exists():
            return None
        return json.loads(target.read_text(encoding="utf-8"))

    def append_jsonl(self, name: str, data: Mapping[str, Any]) -> None:
        """Append one JSON line to ``<name>.jsonl`` (flushed to the OS, not fsynced)."""
        target = self.path(name, ".jsonl")
        target.parent.mkdir(parents=True, exist_ok=True)
        line = json.dumps(dict(data), allow_nan=False, default=_plain)
        with target.open("a", encoding="utf-8") as fh:
            fh.write(line + "\n")

    def read_jsonl(self, name: str) -> Iterator[dict[str, Any]]:
        """The lines of ``<name>.jsonl`` in order; a torn last line (a crash) is skipped."""
        target = self.path(name, ".jsonl")
        if not target.exists():
            return
        with target.open(encoding="utf-8") as fh:
            for line in fh:
                try:
                    yield json.loads(line)
                except json.JSONDecodeError:
                    continue

    def clear(self) -> None:
        """Remove every entry of this facility and job (a fresh start)."""
        if not self.directory.exists():
            return
        for entry in self.directory.iterdir():
            if entry.is_file():
                entry.unlink()


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
