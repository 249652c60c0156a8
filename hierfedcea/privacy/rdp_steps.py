"""The per-step Renyi-DP curve of the subsampled Gaussian, computed once per machine.

dp-accounting computes the RDP of one q-Poisson-subsampled Gaussian step of multiplier z at
each of the accountant's orders (:data:`hierfedcea.privacy.accounting.RDP_ORDERS`, 152 of
them) with a series per order: 30-110 ms per ``(q, z)`` on this project's settings.  A
facility's epsilons need it for every ``(q, z)`` its ledger holds, every round; on-policy
data (``testbed.data = "on-policy"``) change the sampling rate ``q = B / n_t`` every few
rounds, so each facility of each job keeps meeting new pairs, and Flower's simulation
serves a facility on any worker, so each worker (and each run of a sweep) would compute
them again.  :func:`rdp_step` memoises the curve in the process and in ``rdp/`` of the
node's cache directory (:func:`hierfedcea.caches.node_cache_dir`; ``$HIERFEDCEA_RDP_CACHE``
if set), keyed by the exact bits
of ``q`` and ``z``, the orders and dp-accounting's version: the stored curve is the one
dp-accounting computed, bit for bit (``.npz`` round-trips float64 exactly), so every
epsilon stays dp-accounting's figure.  :func:`rdp_of` sums a ledger's segments, caching
the sum over its closed segments (all but the last, which grows every round).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from functools import cache, lru_cache
from importlib import metadata
from pathlib import Path
from typing import Any

import dp_accounting
import numpy as np
from dp_accounting.rdp import rdp_privacy_accountant as rdp_lib

from hierfedcea.caches import disk_arrays, node_cache_dir
from hierfedcea.privacy.ledger import Segments, check_segments

__all__ = ["RDP_ORDERS", "compute_rdp_step", "dp_event", "rdp_cache_dir", "rdp_of", "rdp_step"]

#: RDP orders: dp-accounting's defaults from 1.5 up. Its series for the fractional orders
#: 1.1-1.4 does not converge at small noise multipliers (it then drops them itself, logging a
#: warning per order and per call); the epsilon bound is a minimum over orders, so a subset
#: of orders is still a valid bound, and those orders only matter for epsilons far above any
#: this project uses.
RDP_ORDERS: tuple[float, ...] = tuple(float(a) for a in rdp_lib.DEFAULT_RDP_ORDERS if a >= 1.5)
#: Version of the cached curves' meaning (bump if what :func:`compute_rdp_step` means changes).
_FORMAT = 1


def dp_event(noise_multiplier: float, segments: Iterable[tuple[float, int]]) -> Any:
    """The dp-accounting event of ``segments`` of ``(sampling rate, steps)`` at multiplier z."""
    events = []
    for q, steps in check_segments(segments):
        step: Any = dp_accounting.GaussianDpEvent(noise_multiplier)
        if q < 1.0:
            step = dp_accounting.PoissonSampledDpEvent(q, step)
        events.append(dp_accounting.SelfComposedDpEvent(step, steps))
    return dp_accounting.ComposedDpEvent(events)


def compute_rdp_step(q: float, z: float) -> np.ndarray:
    """dp-accounting's RDP at :data:`RDP_ORDERS` of one q-subsampled Gaussian step (q = 1: plain).

    Exactly what its accountant adds for the step: the event :func:`dp_event` of ``((q, 1),)``.
    """
    acc = rdp_lib.RdpAccountant(orders=RDP_ORDERS)
    acc.compose(dp_event(z, ((q, 1),)))
    return np.array(acc.rdp, dtype=np.float64)


@cache
def _version() -> str:
    try:
        return metadata.version("dp-accounting")
    except metadata.PackageNotFoundError:  # pragma: no cover - installed with the package
        return "unknown"


def rdp_cache_dir() -> Path:
    """``$HIERFEDCEA_RDP_CACHE``, else ``rdp/`` of the node's cache directory."""
    given = os.environ.get("HIERFEDCEA_RDP_CACHE")
    return Path(given) if given else node_cache_dir() / "rdp"


@lru_cache(maxsize=16384)
def rdp_step(q: float, z: float) -> np.ndarray:
    """:func:`compute_rdp_step` of ``(q, z)``, memoised in the process and on disk (read-only)."""
    key = {
        "format": _FORMAT,
        "dp_accounting": _version(),
        "orders": [a.hex() for a in RDP_ORDERS],
        "q": float(q).hex(),
        "z": float(z).hex(),
    }
    found = disk_arrays(rdp_cache_dir(), key, lambda: {"rdp": compute_rdp_step(q, z)})
    vec = np.asarray(found.get("rdp", ()), dtype=np.float64)
    if vec.shape != (len(RDP_ORDERS),):  # a damaged entry: not this key's curve
        vec = compute_rdp_step(q, z)
    vec.setflags(write=False)
    return vec


@lru_cache(maxsize=8192)
def _rdp_closed(z: float, segments: Segments) -> np.ndarray:
    """RDP of ``segments`` at multiplier z, summed left to right from zero.

    Keyed by a ledger's closed segments (all but its last, which grows every round), so a
    new round costs one addition; the sum is the same left fold whether cached or not.
    """
    if not segments:
        return np.zeros(len(RDP_ORDERS))
    if len(segments) > 256:  # no deep recursion: the same fold, uncached
        rdp = np.zeros(len(RDP_ORDERS))
        for q, steps in segments:
            rdp = rdp + steps * rdp_step(q, z)
        return rdp
    q, steps = segments[-1]
    vec: np.ndarray = _rdp_closed(z, segments[:-1]) + steps * rdp_step(q, z)
    vec.setflags(write=False)
    return vec


def rdp_of(z: float, segments: Segments) -> np.ndarray:
    """RDP at :data:`RDP_ORDERS` of ``segments`` of ``(q, steps)`` at multiplier z.

    ``sum(steps * rdp_step(q, z))`` from zero in the segments' order: the sum dp-accounting's
    accountant forms for the composed event, to the bit.
    """
    if not segments:
        return np.zeros(len(RDP_ORDERS))
    q, steps = segments[-1]
    total: np.ndarray = _rdp_closed(z, segments[:-1]) + steps * rdp_step(q, z)
    return total
