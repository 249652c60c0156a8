"""Fixtures shared by the whole suite."""

from __future__ import annotations

import pytest

from hierfedcea.summary import finish_run


@pytest.fixture
def no_run_figures(monkeypatch: pytest.MonkeyPatch) -> None:
    """End-of-run summaries without the per-job figure (``summary.png``).

    Drawing it costs ~1-3 s per job on the 2-core machine (``savefig`` draws twice), the
    largest part of a small in-process run; tests that check nothing of the figure take the
    summary's own path for runs of many jobs (figures left to ``hierfedcea-report``).  The
    figure itself is checked in ``tests/test_summary.py``.
    """
    kwdefaults = finish_run.__kwdefaults__
    assert kwdefaults is not None
    assert "max_figures" in kwdefaults
    monkeypatch.setitem(kwdefaults, "max_figures", 0)
