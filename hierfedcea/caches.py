"""Where a node keeps what it can compute again but should not have to: a stable cache.

A deployed facility's ClientApp runs in a fresh process for every message (Flower 1.42's
SuperNode starts one per message), and a fresh ``FLWR_HOME`` extracts the app into a new
directory: in-memory memos and numba's default (source-location) cache are lost each time.
What is worth keeping goes under one directory per machine:

``numba/``
    the compiled simulator kernel (``$HIERFEDCEA_NUMBA_CACHE_DIR``; see
    :mod:`hierfedcea.sim._jit`);
``memo/<kind>/<key>.npz``
    pure results keyed by a digest of their inputs (:func:`cached_arrays`): a facility's
    dataset, a privacy plan's noise multipliers.

The directory is ``$HIERFEDCEA_CACHE_DIR``, else ``$XDG_CACHE_HOME/hierfedcea``, else
``~/.cache/hierfedcea``.  Everything here is a cache: deleting it loses only time.  This
module imports nothing heavy (the launcher uses it).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "CACHE_DIR_VARIABLE",
    "NUMBA_CACHE_VARIABLE",
    "cached_arrays",
    "memo_key",
    "node_cache_dir",
]

#: Environment variable of the node's cache directory.
CACHE_DIR_VARIABLE = "HIERFEDCEA_CACHE_DIR"
#: Environment variable of the stable numba kernel cache.
NUMBA_CACHE_VARIABLE = "HIERFEDCEA_NUMBA_CACHE_DIR"


def node_cache_dir() -> Path:
    """The node's cache directory (see the module docstring)."""
    given = os.environ.get(CACHE_DIR_VARIABLE)
    if given:
        return Path(given).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hierfedcea"


def memo_key(*parts: Any) -> str:
    """A digest of JSON-serialisable ``parts`` (with the package version)."""
    from hierfedcea import __version__

    text = json.dumps([__version__, *parts], sort_keys=True, default=repr)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:32]


def cached_arrays(
    kind: str, key: str, compute: Callable[[], Mapping[str, NDArray[Any]]]
) -> dict[str, NDArray[Any]]:
    """``compute()``'s arrays, from ``memo/<kind>/<key>.npz`` when they are there.

    A missing or unreadable file is computed and written (atomically: temporary file, then
    rename; a write that fails is only a lost cache).
    """
    path = node_cache_dir() / "memo" / kind / f"{key}.npz"
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError):
        pass
    arrays = {k: np.asarray(v) for k, v in compute().items()}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, path)
    except OSError:
        pass
    return arrays
