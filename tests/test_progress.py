"""Progress lines: a steady ETA, progress inside long exchanges, the terminal relay."""

from __future__ import annotations

import io
from types import SimpleNamespace

import pytest

from hierfedcea.console import EXCHANGE_LINE, ROUND_LINE, Relay
from hierfedcea.progress import ReplyProgress, RoundPrinter, steady_eta


def test_eta_ignores_the_first_round_that_prepares_the_facilities():
    assert steady_eta([155.0], remaining=99) is None
    # the run: round 1 took 155 s, the others ~1.5 s: 98 rounds left ~ 2.5 min, not 4 h
    assert steady_eta([155.0, 1.5, 1.5], remaining=98) == pytest.approx(147.0)
    assert steady_eta([155.0, *[1.0] * 20, *[3.0] * 10], remaining=10) == pytest.approx(30.0)
    assert steady_eta([1.0, 1.0], remaining=0) == 0.0


def test_round_lines_say_eta_after_round_two_then_a_steady_one():
    out = io.StringIO()
    printer = RoundPrinter(stream=out)
    job = SimpleNamespace(name="j", failed=None, num_rounds=100, last_summary={})
    printer(1, 100, [job], 155.0)
    printer(2, 100, [job], 2.0)
    first, second = out.getvalue().splitlines()
    assert "ETA after round 2" in first
    assert "ETA 3m16s" in second  # 98 rounds x 2 s
    assert ROUND_LINE.match(second)


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_reply_progress_is_silent_for_short_exchanges_and_names_long_ones():
    clock, out = Clock(), io.StringIO()
    progress = ReplyProgress(30, stream=out, clock=clock)
    progress("prepare", 0, 0, 30)
    clock.now = 4.0
    progress("prepare", 0, 3, 30)
    assert out.getvalue() == ""  # under 5 s: nothing
    clock.now = 6.0
    progress("prepare", 0, 12, 30)
    clock.now = 7.0
    progress("prepare", 0, 13, 30)  # within 5 s of the last line: nothing
    clock.now = 12.0
    progress("prepare", 0, 30, 30)
    lines = out.getvalue().splitlines()
    assert lines == [
        "preparing 30 facilities: 12/30 (6s): each facility simulates its data, "
        "a worker's first compiles the simulator",
        "preparing 30 facilities: 30/30 (12s)",
    ]
    # a later round that takes 1 s prints nothing; the final evaluation counts facilities
    progress("train", 2, 0, 30)
    clock.now = 13.0
    progress("train", 2, 30, 30)
    progress("evaluate", 3, 0, 30)
    clock.now = 50.0
    progress("evaluate", 3, 0, 30)
    clock.now = 85.0
    progress("evaluate", 3, 0, 30)  # no reply for 35 s: a heartbeat line
    clock.now = 90.0
    progress("evaluate", 3, 30, 30)
    assert out.getvalue().splitlines()[2:] == [
        "final evaluation: 0/30 facilities (37s)",
        "final evaluation: 0/30 facilities (1m12s)",
        "final evaluation: 30/30 facilities (1m17s)",
    ]
    assert all(EXCHANGE_LINE.match(line) for line in out.getvalue().splitlines())


def test_reply_progress_of_several_jobs_counts_replies():
    clock, out = Clock(), io.StringIO()
    progress = ReplyProgress(30, num_jobs=35, stream=out, clock=clock)
    progress("prepare", 0, 0, 30)
    clock.now = 6.0
    progress("prepare", 0, 12, 30)  # one query per facility, whatever the number of jobs
    progress("train", 1, 0, 1050)
    clock.now = 12.0
    progress("train", 1, 400, 1050)
    assert out.getvalue().splitlines() == [
        "preparing 30 facilities: 12/30 (6s): each facility simulates its data, "
        "a worker's first compiles the simulator",
        "round 1: 400/1050 replies of 35 jobs (6s)",
    ]


def test_relay_passes_lines_through_when_not_a_terminal():
    out = io.StringIO()
    with Relay(out, live=False) as relay:
        relay.line("INFO : hello\n")
        relay.line("preparing 3 facilities: 1/3 (5s)")
    assert out.getvalue() == "INFO : hello\npreparing 3 facilities: 1/3 (5s)\n"


def test_relay_on_a_terminal_turns_progress_lines_into_a_bar():
    out = io.StringIO()
    with Relay(out, live=True, keep_every=10) as relay:
        relay.line("\x1b[92mINFO \x1b[0m:      hierfedcea: 1 job(s)\n")
        relay.line("preparing 3 facilities: 1/3 (5s)\n")
        for r in range(1, 13):
            relay.line(f"round {r:>4}/12 |   1.00 s | ETA 1s | j: RMSE_VPD 0.050 kPa (worst 0.1)\n")
        relay.line("== hierfedcea: run summary ==\n")
    text = out.getvalue()
    assert "hierfedcea: 1 job(s)" in text
    assert "preparing 3 facilities" not in text  # shown in the bar only
    kept = [r for r in range(1, 13) if f"round {r:>4}/12 |" in text]
    assert kept == [1, 10, 12]
    assert text.rstrip().endswith("== hierfedcea: run summary ==")
