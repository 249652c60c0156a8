"""Numba plumbing: shared scalar/array code (``jitable``) and a dependency-aware disk cache.

The simulator writes its step arithmetic once.  A function decorated with :func:`jitable`
stays plain Python (so it runs vectorised on numpy arrays, one lane per element) and is
inlined by numba when a jitted driver calls it (``register_jitable(inline="always")``).

``Real`` annotates such duck-typed arguments: a ``float`` in the jitted per-lane loop, a
``float64`` array over lanes in the numpy path.

:func:`njit_cached` compiles a driver with numba's on-disk cache, keyed not only on the
driver's own source file (numba's default) but on a digest of every module the kernel is
built from: numba cannot see that an inlined helper in another file changed, and would
otherwise load a stale kernel.

The cache lives in one directory per machine and kernel version, independent of where
the sources are (:func:`cache_dir`): ``$NUMBA_CACHE_DIR`` if set, else
``$XDG_CACHE_HOME/hierfedcea/numba`` (``~/.cache/hierfedcea/numba``), in a subdirectory
named by the digest.  numba's default would put it next to the sources, and ``flwr run``
copies the app into each fresh ``FLWR_HOME``: every run would compile again (~1-2 min).
Nothing is set at import time; the directory is chosen when a kernel is first compiled
or loaded, and an unwritable one falls back to numba's own locations.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

from numba.extending import register_jitable

from hierfedcea.caches import NUMBA_CACHE_VARIABLE, node_cache_dir

__all__ = [
    "KERNEL_MODULES",
    "Real",
    "cache_dir",
    "jitable",
    "modules_digest",
    "njit_cached",
    "sources_digest",
]

F = TypeVar("F", bound=Callable[..., Any])

#: A float (numba per-lane path) or a float64 numpy array over lanes (numpy path).
Real = Any


def jitable(func: F) -> F:
    """Mark ``func`` as shared code: plain Python when called from Python, inlined by numba."""
    compiled: F = register_jitable(inline="always")(func)
    return compiled


#: The modules whose code or constants the compiled kernel contains.
KERNEL_MODULES = ("_jit", "_soa", "control", "drivers", "features", "kernel", "layout",
                  "oracle", "physics", "plant", "psychro", "tiles", "vecmath")  # fmt: skip


def modules_digest(names: Iterable[str], salt: str = "") -> str:
    """SHA-256 of ``salt`` and the sources of the :mod:`hierfedcea.sim` modules ``names``.

    The key of every cache of things the simulator computes (kernel, datasets, oracle): a
    change to any of those modules gives a new key.
    """
    h = hashlib.sha256()
    if salt:
        h.update(salt.encode())
    for name in names:
        h.update(name.encode())
        h.update(Path(__file__).with_name(f"{name}.py").read_bytes())
    return h.hexdigest()


@functools.cache
def sources_digest() -> str:
    """SHA-256 of the kernel's source modules (:data:`KERNEL_MODULES`)."""
    return modules_digest(KERNEL_MODULES)


def cache_dir() -> Path:
    """The numba cache directory of this kernel version on this machine (module docstring)."""
    given = os.environ.get(NUMBA_CACHE_VARIABLE)
    base = Path(given) if given else node_cache_dir() / "numba"
    return base / f"kernel-{sources_digest()[:16]}"


def _cache_class() -> Any:
    """A numba FunctionCache whose source stamp includes :func:`sources_digest`."""
    from numba.core import caching  # private API of numba; guarded by the caller

    class _Stamp:
        def get_source_stamp(self) -> Any:
            return (super().get_source_stamp(), sources_digest())  # type: ignore[misc]

    class _Machine(_Stamp, caching.UserProvidedCacheLocator):
        """One directory per machine and kernel digest, wherever the sources are."""

        def __init__(self, py_func: Any, py_file: str) -> None:
            base: Any = super()
            base.__init__(py_func, py_file)
            self._cache_path = str(cache_dir())

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            if not os.path.exists(py_file):
                return None
            self: Any = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError:  # not writable: numba's own locations
                return None
            return self

    class _InTree(_Stamp, caching.InTreeCacheLocator):
        pass

    class _UserWide(_Stamp, caching.UserWideCacheLocator):
        pass

    class _Impl(caching.CompileResultCacheImpl):
        _locator_classes = [_Machine, _InTree, _UserWide]  # noqa: RUF012

    class _Cache(caching.FunctionCache):
        _impl_class = _Impl

    return _Cache


def njit_cached(func: F, **options: Any) -> F:
    """``numba.njit(**options)(func)`` with the dependency-aware on-disk cache.

    Falls back to numba's own ``cache=True`` if its (private) caching classes change.
    """
    import numba

    try:
        dispatcher = numba.njit(**options)(func)
        dispatcher._cache = _cache_class()(func)
    except Exception:  # numba internals moved: plain file-stamp caching
        dispatcher = numba.njit(cache=True, **options)(func)
    return dispatcher  # type: ignore[no-any-return]
