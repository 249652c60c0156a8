"""Progress lines for long runs: one line per round, a per-job table every few rounds."""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from typing import Any, Protocol

__all__ = ["RoundPrinter", "format_seconds"]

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

    def _print(self, text: str) -> None:
        if self.echo:
            print(text, file=self.stream, flush=True)

    def __call__(
        self, server_round: int, max_round: int, jobs: Sequence[_JobLike], seconds: float
    ) -> None:
        """Report the end of ``server_round``."""
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / max(server_round, 1) * (max_round - server_round)
        active = [j for j in jobs if j.failed is None]
        failed = len(jobs) - len(active)
        head = f"round {server_round:>4}/{max_round} | {seconds:6.2f} s | ETA {format_seconds(eta)}"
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

    def final(self, jobs: Sequence[_JobLike]) -> None:
        """Report the end of the run."""
        self._print(f"done in {format_seconds(time.perf_counter() - self.t0)}")
        for job in jobs:
            self._print(f"    {job.name:<40} {'FAILED: ' + job.failed if job.failed else 'ok'}")
