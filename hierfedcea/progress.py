"""Progress lines for long runs: one line per round, and progress inside long exchanges.

The ServerApp's standard output is not a terminal: Flower captures it and streams it to
``flwr run --stream`` (and to ``flwr log``) as text, so these are plain lines, one per event.
The launcher (:mod:`hierfedcea.console`) turns them into a progress bar when *its* output is
a terminal; the formats below are what it recognises.

* after each round: ``round   12/100 | 1.62 s | ETA 2m30s | <job>: RMSE_VPD ...``; the ETA
  comes from the steady rounds (not the first, which still warms the workers up);
* inside a long exchange (at most one line per :attr:`ReplyProgress.every` seconds, none for
  a short one): ``preparing 30 facilities: 12/30 (1m05s)`` before round 1 (the preparation phase),
  ``final evaluation: 12/30 facilities (45s)`` at the end, ``round 37: 12/30 replies (20s)``
  otherwise; with several jobs the counts are replies of all jobs.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from collections.abc import Sequence
from typing import Any, Protocol

__all__ = ["ReplyProgress", "RoundPrinter", "format_seconds", "steady_eta"]

#: Fleet metric shown in progress lines (mean over facilities of the per-round evaluation).
HEADLINE = "rmse_vpd_kpa"


class _JobLike(Protocol):
    name: str
    failed: str | None
    num_rounds: int
    last_summary: dict[str, float]


def format_seconds(seconds: float) -> str:
    """``75.0 -> '1m15s'``; ``3700 -> '1h01m'``."""
    s = round(seconds)
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


def steady_eta(round_seconds: Sequence[float], remaining: int) -> float | None:
    """Seconds left for ``remaining`` rounds from the steady rounds' mean duration.

    ``round_seconds`` are the durations of the rounds run so far, first round included; the
    first is dropped (it prepares every facility: data, JIT compilation, actor warm-up) and
    the mean is taken over the last ten of the others. None until a steady round is known.
    """
    steady = list(round_seconds[1:])[-10:]
    if remaining <= 0:
        return 0.0
    if not steady:
        return None
    return sum(steady) / len(steady) * remaining


def _metric(job: _JobLike) -> str:
    mean = job.last_summary.get(f"{HEADLINE}.mean")
    worst = job.last_summary.get(f"{HEADLINE}.max")
    if mean is None:
        return "RMSE_VPD    n/a"
    return f"RMSE_VPD {mean:.3f} kPa (worst {worst:.3f})"


class RoundPrinter:
    """Prints progress after each round (callable as the runner's ``progress`` hook).

    Parameters
    ----------
    echo : bool
        Print at all.
    table_every : int
        With several jobs, print one line per job every this many rounds.
    stream : Any
        Where to print (default stdout).
    """

    def __init__(self, echo: bool = True, table_every: int = 10, stream: Any = None) -> None:
        self.echo = echo
        self.table_every = table_every
        self.stream = stream or sys.stdout
        self.t0 = time.perf_counter()
        self.round_seconds: list[float] = []

    def _print(self, text: str) -> None:
        if self.echo:
            print(text, file=self.stream, flush=True)

    def __call__(
        self, server_round: int, max_round: int, jobs: Sequence[_JobLike], seconds: float
    ) -> None:
        """Report the end of ``server_round`` (which took ``seconds``)."""
        self.round_seconds.append(seconds)
        eta = steady_eta(self.round_seconds, max_round - server_round)
        eta_text = "ETA after round 2" if eta is None else f"ETA {format_seconds(eta)}"
        active = [j for j in jobs if j.failed is None]
        failed = len(jobs) - len(active)
        head = f"round {server_round:>4}/{max_round} | {seconds:6.2f} s | {eta_text}"
        if len(jobs) == 1:
            self._print(f"{head} | {jobs[0].name}: {_metric(jobs[0])}")
            return
        self._print(
            f"{head} | {len(active)} jobs running" + (f", {failed} failed" if failed else "")
        )
        if server_round % self.table_every == 0 or server_round == max_round:
            for job in jobs:
                state = "FAILED" if job.failed else _metric(job)
                self._print(f"    {job.name:<40} {state}")


class ReplyProgress:
    """Progress inside an exchange (callable as the runner's ``on_replies`` hook).

    Parameters
    ----------
    num_facilities : int
        Facilities of the run.
    num_jobs : int
        Jobs of the run.
    echo : bool
        Print at all.
    after, every, heartbeat : float
        First line once an exchange has run ``after`` seconds, then one per ``every``
        seconds while replies arrive (or per ``heartbeat`` seconds while none does), and a
        last one when all replies are in.
    stream : Any
        Where to print (default stdout).
    clock : callable
        Seconds (monotonic); for tests.
    """

    def __init__(
        self,
        num_facilities: int,
        num_jobs: int = 1,
        *,
        echo: bool = True,
        after: float = 5.0,
        every: float = 5.0,
        heartbeat: float = 30.0,
        stream: Any = None,
        clock: Any = time.monotonic,
    ) -> None:
        self.num_facilities = num_facilities
        self.num_jobs = num_jobs
        self.echo = echo
        self.after = after
        self.every = every
        self.heartbeat = heartbeat
        self.stream = stream or sys.stdout
        self.clock = clock
        self._key: tuple[str, int] | None = None
        self._start = 0.0
        self._last: float | None = None
        self._last_count = -1
        self.lines: deque[str] = deque(maxlen=100)

    def label(self, stage: str, server_round: int, received: int, expected: int) -> str:
        """The progress text of an exchange."""
        counts = f"{received}/{expected}"
        if self.num_jobs > 1:
            counts += f" replies of {self.num_jobs} jobs"
        if stage == "evaluate":
            if self.num_jobs == 1:
                counts += " facilities"
            return f"final evaluation: {counts}"
        if stage == "prepare":
            return f"preparing {self.num_facilities} facilities: {received}/{expected}"
        if self.num_jobs == 1:
            counts += " replies"
        return f"round {server_round}: {counts}"

    def __call__(self, stage: str, server_round: int, received: int, expected: int) -> None:
        """Called repeatedly while an exchange collects replies."""
        now = self.clock()
        key = (stage, server_round)
        if key != self._key:
            self._key, self._start, self._last, self._last_count = key, now, None, -1
        elapsed = now - self._start
        done = received >= expected
        if self._last is None:
            due = elapsed >= self.after
        else:
            since = now - self._last
            changed = received != self._last_count
            due = (changed and (done or since >= self.every)) or since >= self.heartbeat
        if not due:
            return
        first_line = self._last is None
        self._last, self._last_count = now, received
        text = f"{self.label(stage, server_round, received, expected)} ({format_seconds(elapsed)})"
        if first_line and stage == "prepare":
            text += ": each facility simulates its data, a worker's first compiles the simulator"
        self.lines.append(text)
        if self.echo:
            print(text, file=self.stream, flush=True)
