"""An on-disk cache of facility datasets, shared by every process of a machine.

A facility's local dataset is a pure function of the job's fleet, seed and window and of
the simulator's code; building it runs the closed loop for ``data-days`` (tenths of a
second to seconds per facility).  Flower's simulation engine serves a facility on any
Ray worker and every worker memoises on its own, so without a shared cache each worker
(and each run of a sweep) builds every facility's data again.  :func:`cached_arrays`
keeps the arrays in ``$HIERFEDCEA_DATA_CACHE`` (default
``$XDG_CACHE_HOME/hierfedcea/datasets``, i.e. ``~/.cache/hierfedcea/datasets``), in a
directory named by :data:`CACHE_VERSION` and a digest of the simulator package's
sources, one ``.npz`` per key,
written atomically (a temporary file, then ``os.replace``).  A cache that cannot be read
or written is skipped: the data are built as before.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from numpy.typing import NDArray

from hierfedcea.caches import disk_arrays, node_cache_dir

__all__ = ["CACHE_VERSION", "cached_arrays", "data_cache_dir"]


#: Version of the cached datasets' meaning, part of the cache key beside the sources'
#: digest.  Bump it when the data change for a reason the digest may not see.  2: trace
#: samples no longer draw sensor noise (tracing only observes), so every dataset changed.
CACHE_VERSION = 2


@functools.cache
def _sim_digest() -> str:
    """SHA-256 of :data:`CACHE_VERSION` and every module of :mod:`hierfedcea.sim`."""
    import hierfedcea.sim as sim
    from hierfedcea.sim._jit import modules_digest

    names = sorted(p.stem for p in Path(sim.__file__).parent.glob("*.py"))
    return modules_digest(names, salt=f"datasets-v{CACHE_VERSION}")


def data_cache_dir() -> Path:
    """The dataset cache directory of this simulator version on this machine."""
    given = os.environ.get("HIERFEDCEA_DATA_CACHE")
    base = Path(given) if given else node_cache_dir() / "datasets"
    return base / f"sim-v{CACHE_VERSION}-{_sim_digest()[:16]}"


def cached_arrays(
    key: Mapping[str, Any], build: Callable[[], dict[str, NDArray[Any]]]
) -> dict[str, NDArray[Any]]:
    """The arrays ``build()`` returns for ``key`` (JSON-able), from the disk cache if there."""
    found: dict[str, NDArray[Any]] = disk_arrays(data_cache_dir(), key, build)
    return found
