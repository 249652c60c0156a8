"""Logging of the app's processes: each event once, no DEBUG lines from a stray root handler."""

from __future__ import annotations

import logging
import subprocess
import sys
from types import SimpleNamespace

import pytest

from hierfedcea.logs import OncePerTemplate, configure_app_logging, drop_import_time_root_handler
from hierfedcea.strategies.hierfedcea import _describe_moves


@pytest.mark.slow
def test_opacus_import_adds_the_root_handler_we_remove():
    code = (
        "import logging, opacus\n"
        "from hierfedcea.logs import drop_import_time_root_handler\n"
        "before = len(logging.getLogger().handlers)\n"
        "print(before, drop_import_time_root_handler(), len(logging.getLogger().handlers))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout.split()
    assert out == ["1", "1", "0"]


def test_only_that_handler_is_removed():
    root = logging.Logger("fake-root")
    theirs = logging.StreamHandler()
    theirs.setFormatter(
        logging.Formatter("%(asctime)s:%(levelname)s:%(message)s", datefmt="%m/%d/%Y %H:%M:%S")
    )
    ours = logging.StreamHandler()
    ours.setFormatter(logging.Formatter("%(asctime)s:%(levelname)s:%(message)s"))
    root.addHandler(theirs)
    root.addHandler(ours)
    assert drop_import_time_root_handler(root) == 1
    assert root.handlers == [ours]


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def test_flowers_shutdown_chatter_and_accountant_warnings_are_filtered():
    configure_app_logging()
    configure_app_logging()  # idempotent: one filter each
    flwr, absl = logging.getLogger("flwr"), logging.getLogger("absl")
    assert len(flwr.filters) == 1
    records = _Records()
    flwr.addHandler(records)
    absl.addHandler(records)
    try:
        flwr.warning("Manually terminating %s", "ClientAppActor")
        flwr.info("")
        flwr.info("hierfedcea: %d job(s)", 1)
        for sigma in (0.5, 0.6, 0.7):
            absl.warning("_compute_log_a_frac failed to converge with sigma=%f", sigma)
        absl.error("a real accounting error")
    finally:
        flwr.removeHandler(records)
        absl.removeHandler(records)
    assert records.messages == ["hierfedcea: 1 job(s)", "a real accounting error"]


def test_once_per_template_lets_each_template_through_once():
    once = OncePerTemplate()
    records = [
        logging.LogRecord("x", logging.WARNING, __file__, 1, msg, (s,), None)
        for msg, s in (("sigma=%f", 0.5), ("sigma=%f", 0.6), ("other %s", "a"))
    ]
    assert [once.filter(r) for r in records] == [True, False, True]


def test_cluster_moves_are_one_line_per_round():
    moves = [SimpleNamespace(facility=f"F{i:02d}", source="a", target="b") for i in range(8)]
    assert _describe_moves(moves[:1]) == "1 cluster move: F00 a->b"
    line = _describe_moves(moves)
    assert line.startswith("8 cluster moves: F00 a->b, F01 a->b")
    assert line.endswith("F05 a->b, +2 more")
