"""Typed access to numba: ``jitable`` marks shared scalar/array code, ``lazy_njit`` compiles.

The simulator writes its step arithmetic once.  A function decorated with :func:`jitable`
stays plain Python (so it runs vectorised on numpy arrays, one lane per element) and is
compiled inline by numba when a jitted driver calls it (``numba.extending.register_jitable``).

``Real`` annotates such duck-typed arguments: a ``float`` in the jitted per-lane loop, a
``float64`` array over lanes in the numpy path.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from numba.extending import register_jitable

__all__ = ["Real", "jitable"]

F = TypeVar("F", bound=Callable[..., Any])

#: A float (numba per-lane path) or a float64 numpy array over lanes (numpy path).
Real = Any


def jitable(func: F) -> F:
    """Mark ``func`` as shared code: plain Python when called from Python, inlined by numba."""
    compiled: F = register_jitable(func)
    return compiled
