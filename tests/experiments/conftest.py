"""Fixtures of the experiment tests: the privacy tests' one-thread fixture."""

from __future__ import annotations

from tests.privacy.conftest import one_torch_thread

__all__ = ["one_torch_thread"]
