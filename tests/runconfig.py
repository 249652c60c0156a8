"""Run configurations for tests: the one place that makes a run bit-reproducible.

DP noise and batch sampling are secret (OS entropy) by default once the run config has the
``privacy.reproducible-noise`` switch; a test that compares two runs bit for bit, or a run
with an independent recomputation, builds its config with :func:`reproducible`, which turns
that switch on wherever the config has it. Nothing else in the tests needs to know about it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hierfedcea.config import RunConfig, to_run_config, with_overrides

__all__ = ["REPRODUCIBLE", "reproducible", "small_config"]

#: Overrides that make DP noise and sampling seeded (the key exists once the privacy work
#: lands; until then noise is always seeded and this adds nothing).
REPRODUCIBLE: dict[str, Any] = {
    key: True for key in ("privacy.reproducible-noise",) if key in to_run_config(RunConfig())
}


def reproducible(overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """``overrides`` plus :data:`REPRODUCIBLE` (an explicit setting in ``overrides`` wins)."""
    return {**REPRODUCIBLE, **(overrides or {})}


def small_config(base: Mapping[str, Any], **extra: Any) -> RunConfig:
    """``RunConfig()`` with ``base`` and ``extra`` (flat run-config keys), reproducible."""
    return with_overrides(RunConfig(), reproducible({**base, **extra}))
