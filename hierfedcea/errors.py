"""Typed errors raised by hierfedcea.

Every error that is caused by a bad value derives from :class:`ValueError` so that
callers that only know the standard library can still catch it, and every message
names the offending value (dp-accounting style: ``"... Found {value!r}"``).
"""

from __future__ import annotations

__all__ = [
    "ConfigError",
    "HierFedCEAError",
    "ReplyRejectedError",
    "TierMapError",
]


class HierFedCEAError(Exception):
    """Base class of all errors raised by hierfedcea."""


class ConfigError(HierFedCEAError, ValueError):
    """A configuration value is invalid (out of range, unknown name, wrong type)."""


class TierMapError(ConfigError):
    """A tier map does not cover a model's parameters exactly once."""


class ReplyRejectedError(HierFedCEAError, ValueError):
    """A facility's reply cannot be used (NaN/Inf, wrong shape, missing or forbidden keys).

    The strategy catches it, logs the reason with the facility's identity and goes on
    with the remaining replies; it never ends a run.
    """
