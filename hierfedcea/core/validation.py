"""Checks on what enters the core: facility replies and configuration values.

A *reply* is untrusted: it comes over the network from a facility that may be faulty or
malicious.  :func:`validate_reply` turns a raw :class:`Reply` into a :class:`ValidReply` or
raises :class:`InvalidReplyError` (a :class:`~hierfedcea.errors.ReplyRejectedError`) whose
message names the facility and the reason and whose ``code`` is one of :data:`REJECTION_CODES`.

Checks, in this order: identity metrics (``facility-id``, ``crop-family``), counts
(``num-examples`` a finite number > 0, ``local-steps`` an integer >= 0), then the arrays: no
local-tier key (the local tier never leaves a facility), every expected ``"<tier>/<name>"`` key
of the shared tiers present, no other key, each value a numpy array of floating dtype, the
exact shape, all finite.  Other metrics (epsilon spent, evaluation figures) are allowed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from numbers import Integral, Real
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.errors import ConfigError, ReplyRejectedError, TierMapError
from hierfedcea.tiers import SHARED_TIERS, Tier, TierLayout, parse_record_key, record_key

__all__ = [
    "CROP_FAMILY",
    "FACILITY_ID",
    "LOCAL_STEPS",
    "NUM_EXAMPLES",
    "REJECTION_CODES",
    "InvalidReplyError",
    "Reply",
    "ValidReply",
    "require_bool",
    "require_choice",
    "require_int",
    "require_real",
    "validate_reply",
]

#: Metric keys a facility reports (see docs/architecture.md, "Facility identity").
FACILITY_ID = "facility-id"
CROP_FAMILY = "crop-family"
NUM_EXAMPLES = "num-examples"
LOCAL_STEPS = "local-steps"

#: Machine-readable reasons of a rejection (the last two are given by the influence bounds,
#: :mod:`hierfedcea.core.bounds`, in ``"reject"`` mode).
REJECTION_CODES = (
    "facility-id",
    "crop-family",
    "num-examples",
    "local-steps",
    "local-tier-key",
    "missing-key",
    "unexpected-key",
    "not-floating",
    "wrong-shape",
    "non-finite",
    "duplicate",
    "norm-bound",
    "num-examples-bound",
)


class InvalidReplyError(ReplyRejectedError):
    """A reply was rejected; ``facility`` and ``code`` say whose and why."""

    def __init__(self, facility: str, code: str, detail: str) -> None:
        self.facility = facility
        self.code = code
        self.detail = detail
        super().__init__(f"reply from facility {facility!r} rejected ({code}): {detail}")


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class Reply:
    """A raw, unchecked facility reply.

    Attributes
    ----------
    arrays : mapping of str to object
        ``{"<tier>/<name>": parameter array}`` as received: the trained *parameters* of the
        shared tiers (not deltas).
    metrics : mapping of str to object
        At least :data:`FACILITY_ID`, :data:`CROP_FAMILY`, :data:`NUM_EXAMPLES` and
        :data:`LOCAL_STEPS` (cumulative local training steps).
    source : str
        Where it came from (e.g. ``"node 7"``), used when ``facility-id`` is missing.
    """

    arrays: Mapping[str, object]
    metrics: Mapping[str, object]
    source: str = ""

    @classmethod
    def make(
        cls,
        facility_id: str,
        crop_family: str,
        num_examples: float,
        local_steps: int,
        arrays: Mapping[str, object],
        **extra_metrics: object,
    ) -> Reply:
        """Build a reply from its parts (tests, in-process callers)."""
        metrics: dict[str, object] = {
            FACILITY_ID: facility_id,
            CROP_FAMILY: crop_family,
            NUM_EXAMPLES: num_examples,
            LOCAL_STEPS: local_steps,
        }
        metrics.update(extra_metrics)
        return cls(arrays=dict(arrays), metrics=metrics)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class ValidReply:
    """A checked reply; ``vectors`` holds each shared tier flattened (layout order, float64)."""

    facility_id: str
    crop_family: str
    num_examples: float
    local_steps: int
    vectors: Mapping[Tier, NDArray[np.float64]] = field(repr=False)


def _finite_real(value: object) -> float | None:
    """``float(value)`` for a finite real number (not a bool), else None."""
    if isinstance(value, bool) or not isinstance(value, Real):
        return None
    f = float(value)
    return f if math.isfinite(f) else None


def _integral(value: object) -> int | None:
    """``int(value)`` for an integer or an integral float (not a bool), else None."""
    if isinstance(value, Integral) and not isinstance(value, bool):
        return int(value)
    f = _finite_real(value)
    return int(f) if f is not None and f.is_integer() else None


def _identity(reply: Reply) -> tuple[str, str]:
    fid = reply.metrics.get(FACILITY_ID)
    if not isinstance(fid, str) or not fid:
        who = reply.source or "<unknown>"
        raise InvalidReplyError(
            who, "facility-id", f"metric {FACILITY_ID!r} must be a non-empty string. Found {fid!r}"
        )
    family = reply.metrics.get(CROP_FAMILY)
    if not isinstance(family, str) or not family:
        raise InvalidReplyError(
            fid,
            "crop-family",
            f"metric {CROP_FAMILY!r} must be a non-empty string. Found {family!r}",
        )
    return fid, family


def validate_reply(reply: Reply, layout: TierLayout) -> ValidReply:
    """Check ``reply`` against ``layout`` and return its typed, flattened form.

    Raises
    ------
    InvalidReplyError
        Naming the facility (or ``reply.source``), with ``code`` in :data:`REJECTION_CODES`.
    """
    fid, family = _identity(reply)
    raw_n = reply.metrics.get(NUM_EXAMPLES)
    n = _finite_real(raw_n)
    if n is None or not n > 0:
        raise InvalidReplyError(
            fid, "num-examples", f"{NUM_EXAMPLES!r} must be a finite number > 0. Found {raw_n!r}"
        )
    raw_steps = reply.metrics.get(LOCAL_STEPS)
    steps = _integral(raw_steps)
    if steps is None or steps < 0:
        raise InvalidReplyError(
            fid, "local-steps", f"{LOCAL_STEPS!r} must be an integer >= 0. Found {raw_steps!r}"
        )

    expected = {
        record_key(t, name): (t, name) for t in SHARED_TIERS for name in layout.tier_map.names(t)
    }
    leaked: list[str] = []
    unexpected: list[str] = []
    for key in reply.arrays:
        if key in expected:
            continue
        try:
            tier, _ = parse_record_key(key)
        except TierMapError:
            unexpected.append(key)
            continue
        (leaked if tier is Tier.LOCAL else unexpected).append(key)
    if leaked:
        raise InvalidReplyError(
            fid, "local-tier-key", f"the local tier must never be sent: {sorted(leaked)!r}"
        )
    missing = sorted(set(expected) - set(reply.arrays))
    if missing:
        raise InvalidReplyError(fid, "missing-key", f"missing arrays {missing!r}")
    if unexpected:
        raise InvalidReplyError(fid, "unexpected-key", f"unexpected arrays {sorted(unexpected)!r}")

    named: dict[Tier, dict[str, NDArray[Any]]] = {t: {} for t in SHARED_TIERS}
    for key, (tier, name) in expected.items():
        value = reply.arrays[key]
        if not isinstance(value, np.ndarray) or not np.issubdtype(value.dtype, np.floating):
            kind = value.dtype if isinstance(value, np.ndarray) else type(value).__name__
            raise InvalidReplyError(
                fid, "not-floating", f"{key!r} must be a floating numpy array. Found {kind}"
            )
        if value.shape != layout.shapes[name]:
            raise InvalidReplyError(
                fid,
                "wrong-shape",
                f"{key!r} has shape {value.shape}, expected {layout.shapes[name]}",
            )
        if not np.isfinite(value).all():
            bad = int(np.size(value) - np.count_nonzero(np.isfinite(value)))
            raise InvalidReplyError(fid, "non-finite", f"{key!r} has {bad} NaN/Inf values")
        named[tier][name] = value
    vectors = {t: layout.flatten(t, named[t]) for t in SHARED_TIERS}
    return ValidReply(fid, family, n, steps, vectors)


# ---------------------------------------------------------------------- config values
def require_int(name: str, value: object, minimum: int) -> int:
    """Return ``value`` if it is an int (not bool) >= ``minimum``, else raise ConfigError."""
    if not isinstance(value, Integral) or isinstance(value, bool) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}. Found {value!r}")
    return int(value)


def require_real(name: str, value: object, low: float = -math.inf, high: float = math.inf) -> float:
    """Return ``value`` if it is a finite real number in [low, high], else raise ConfigError."""
    f = _finite_real(value)
    if f is None or not low <= f <= high:
        if low > -math.inf and high < math.inf:
            bound = f" in [{low}, {high}]"
        elif low > -math.inf:
            bound = f" >= {low}"
        elif high < math.inf:
            bound = f" <= {high}"
        else:
            bound = ""
        raise ConfigError(f"{name} must be a finite number{bound}. Found {value!r}")
    return f


def require_bool(name: str, value: object) -> bool:
    """Return ``value`` if it is a bool, else raise ConfigError."""
    if not isinstance(value, bool):
        raise ConfigError(f"{name} must be true or false. Found {value!r}")
    return value


def require_choice(name: str, value: object, choices: tuple[str, ...]) -> str:
    """Return ``value`` if it is one of ``choices``, else raise ConfigError."""
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"{name} must be one of {list(choices)}. Found {value!r}")
    return value
