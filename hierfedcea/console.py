"""The launcher's console: Flower's streamed log relayed, with a progress bar on a terminal.

``flwr run --stream`` prints what the ServerApp writes (plain lines: Flower captures its
standard output, which is no terminal) and Flower's own log lines. :class:`Relay` passes them
on unchanged when our output is not a terminal (CI logs, files, pipes). On a terminal it
turns the progress lines of :mod:`hierfedcea.progress` into a rich progress bar at the
bottom of the screen (rounds, and the replies of a long exchange: facility preparation, the
final evaluation) and prints every other line above it; round lines are kept every tenth
round. The bar is removed when the run ends, so the run's summary stays the last output.
"""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Iterable
from types import TracebackType
from typing import Any, TextIO

__all__ = ["Relay", "is_terminal", "relay"]

#: ``round   12/100 | 1.62 s | ETA 2m30s | <job>: RMSE_VPD ...`` (hierfedcea.progress).
ROUND_LINE = re.compile(r"^round\s+(\d+)/(\d+) \|[^|]*\| ([^|]*?)\s*(?:\| (.*))?$")
#: ``preparing 30 facilities: 12/30 (1m05s)``, ``final evaluation: 3/30 facilities (5s)``.
EXCHANGE_LINE = re.compile(r"^(preparing \d+ facilities|final evaluation|round \d+): (\d+)/(\d+)")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


def is_terminal(stream: Any) -> bool:
    """Whether ``stream`` is an interactive terminal that can show a live progress bar."""
    isatty = getattr(stream, "isatty", None)
    return bool(isatty and isatty()) and os.environ.get("TERM", "") != "dumb"


class Relay:
    """Relays lines to ``out`` (a live progress bar when ``live``; plain lines otherwise).

    Parameters
    ----------
    out : TextIO
        Where the lines go (default stdout).
    live : bool, optional
        Show a progress bar (default: when ``out`` is a terminal).
    keep_every : int
        On a terminal, keep every this many rounds' line above the bar.
    """

    def __init__(
        self, out: TextIO | None = None, *, live: bool | None = None, keep_every: int = 10
    ) -> None:
        self.out = out or sys.stdout
        self.live = is_terminal(self.out) if live is None else live
        self.keep_every = keep_every
        self._progress: Any = None
        self._rounds: Any = None
        self._exchange: Any = None

    def __enter__(self) -> Relay:
        if self.live:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
            from rich.table import Column

            console = Console(file=self.out, highlight=False, soft_wrap=True)
            self._progress = Progress(
                TextColumn("{task.description}"),
                BarColumn(bar_width=24),
                MofNCompleteColumn(),
                TextColumn("{task.fields[info]}", table_column=Column(no_wrap=True)),
                console=console,
                transient=True,
            )
            self._progress.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None

    def _print(self, line: str) -> None:
        from rich.text import Text

        self._progress.console.print(Text.from_ansi(line))

    def line(self, line: str) -> None:
        """Relay one line (with or without its newline)."""
        if self._progress is None:
            self.out.write(line if line.endswith("\n") else line + "\n")
            self.out.flush()
            return
        text = line.rstrip("\n")
        plain = _ANSI.sub("", text).strip()
        if (m := ROUND_LINE.match(plain)) is not None:
            self._round(text, int(m.group(1)), int(m.group(2)), m.group(3), m.group(4) or "")
        elif (m := EXCHANGE_LINE.match(plain)) is not None:
            self._exchange_progress(m.group(1), int(m.group(2)), int(m.group(3)))
        else:
            self._print(text)

    def _round(self, text: str, done: int, total: int, eta: str, info: str) -> None:
        progress = self._progress
        if self._exchange is not None:
            progress.remove_task(self._exchange)
            self._exchange = None
        if self._rounds is None:
            self._rounds = progress.add_task("rounds", total=total, info="")
        metric = info.split(": ", 1)[-1] if info.count(": ") == 1 else info  # one job: no name
        progress.update(self._rounds, completed=done, total=total, info=f"{eta}  {metric}")
        if done == 1 or done == total or done % self.keep_every == 0:
            self._print(text)

    def _exchange_progress(self, what: str, done: int, total: int) -> None:
        progress = self._progress
        if self._exchange is None:
            self._exchange = progress.add_task(what, total=total, info="")
        progress.update(self._exchange, description=what, completed=done, total=total)


def relay(lines: Iterable[str], out: TextIO | None = None, log: TextIO | None = None) -> None:
    """Relay ``lines`` to ``out`` (see :class:`Relay`), and write them unchanged to ``log``."""
    with Relay(out) as r:
        for line in lines:
            if log is not None:
                log.write(line)
            r.line(line)
