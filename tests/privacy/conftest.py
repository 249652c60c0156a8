"""Fixtures of the privacy tests."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread() -> Iterator[None]:
    """Run on one intra-op thread, as a facility process should (benchmarks/dp_step.py).

    On a 2-core machine shared with other work, two OpenMP threads make every tiny op wait
    for a descheduled thread; restored after the module.
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
