"""Where a node keeps what it can compute again but should not have to: a stable cache.

A deployed facility's ClientApp runs in a fresh process for every message (Flower 1.42's
SuperNode starts one per message), and a fresh ``FLWR_HOME`` extracts the app into a new
directory: in-memory memos and numba's default (source-location) cache are lost each time.
What is worth keeping on disk goes under one directory per machine:

``numba/``
    the compiled simulator kernel (numba's ``$NUMBA_CACHE_DIR``, which the deployment sets
    per node; see :mod:`hierfedcea.sim._jit`);
``datasets/``
    facilities' generated datasets (:mod:`hierfedcea.clients.datacache`);
``oracle/``
    the tuned oracle's multipliers (:mod:`hierfedcea.sim.tuning`);
``rdp/``
    per-step Renyi-DP curves of the subsampled Gaussian (:mod:`hierfedcea.privacy.rdp_steps`);
``facility-store/``
    the facility stores of runs without an output directory (:mod:`hierfedcea.clients.store`).

(A facility's dataset and privacy plan are memoised in memory; the warm ClientApp executor
of a deployment, :mod:`hierfedcea.deploy.warm`, keeps them from one message to the next.)

The directory is ``$HIERFEDCEA_CACHE_DIR``, else ``$XDG_CACHE_HOME/hierfedcea``, else
``~/.cache/hierfedcea``.  Everything here is a cache: deleting it loses only time.  This
module imports nothing heavy (the launcher uses it).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

__all__ = ["CACHE_DIR_VARIABLE", "NUMBA_CACHE_VARIABLE", "disk_arrays", "node_cache_dir"]

#: Environment variable of the node's cache directory.
CACHE_DIR_VARIABLE = "HIERFEDCEA_CACHE_DIR"
#: numba's environment variable of its cache directory.
NUMBA_CACHE_VARIABLE = "NUMBA_CACHE_DIR"


def node_cache_dir() -> Path:
    """The node's cache directory (see the module docstring)."""
    given = os.environ.get(CACHE_DIR_VARIABLE)
    if given:
        return Path(given).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "hierfedcea"


def disk_arrays(
    directory: Path, key: Mapping[str, Any], build: Callable[[], dict[str, Any]]
) -> Any:
    """The arrays ``build()`` returns for ``key`` (JSON-able), from ``directory`` if there.

    One ``.npz`` per key (a digest of its JSON), written atomically (a temporary file, then
    ``os.replace``), so that every process of the machine shares it; an entry that cannot be
    read or written is skipped (built, and returned as built).  Arrays round-trip exactly.
    """
    import numpy as np  # lazily: the launcher imports this module

    name = hashlib.sha256(json.dumps(dict(key), sort_keys=True).encode()).hexdigest()[:32]
    path = Path(directory) / f"{name}.npz"
    try:
        with np.load(path) as f:
            return {k: f[k] for k in f.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile):  # missing or damaged
        pass
    arrays = build()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        savez: Any = np.savez
        try:
            with os.fdopen(fd, "wb") as f:
                savez(f, **arrays)
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError:
        pass
    return arrays
