"""A disk cache of facility datasets, shared by every process of a machine (opt-in).

Building a facility's dataset simulates its data window (about 0.2 s per facility and
10-day window); every Ray worker that serves a facility builds it again, and a sweep of 35
seeds over 30 facilities has 1,050 datasets. With ``fleet.dataset-cache`` set to a
directory, the first process to build a dataset writes it there (``<key>.npz``, written to
a temporary name and renamed, so concurrent writers are safe) and every other process loads
it. The key is the dataset's arguments only: the directory is scratch space for runs of one
code version (e.g. one benchmark invocation), not a store to keep across changes of the
simulator.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

__all__ = ["cached_arrays"]


def cached_arrays(
    directory: str,
    key: tuple[object, ...],
    build: Callable[[], dict[str, np.ndarray]],
) -> dict[str, np.ndarray]:
    """``build()``'s arrays, from ``directory`` if a process already built them for ``key``."""
    digest = hashlib.sha256(repr(key).encode()).hexdigest()[:32]
    path = Path(directory) / f"{digest}.npz"
    if path.exists():
        with np.load(path) as stored:
            return {name: stored[name] for name in stored.files}
    arrays = build()
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            np.savez(handle, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return arrays
