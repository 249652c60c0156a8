"""Ending every process a launch started, including those that left its process group.

Stopping a SuperLink's process group ends the SuperLink, its SuperExec and the simulation,
but not everything they started: Ray's ``ray::DashboardAgent`` and ``ray::RuntimeEnvAgent``
can leave the group (parent pid 1 after a crash) and may ignore SIGTERM.  So every launch
puts a unique tag in the environment of what it starts (:data:`TAG_VARIABLE`); children
inherit it, whatever group or session they move to.  :func:`end_tagged` finds the processes
whose *initial* environment (``/proc/<pid>/environ``) carries the tag — only processes of
this user can be read, and only those with this launch's tag match, so nothing of anyone
else's is touched — and ends them: SIGTERM, a grace period, then SIGKILL.

A command that starts such processes stops them on a signal too: inside
:func:`signals_raise`, SIGINT, SIGTERM and SIGHUP raise :class:`Stopped` (once: later signals
are ignored while it unwinds), so its ``with`` blocks and ``finally`` clauses end what they
started; :func:`signals_deferred` holds a signal back while a stop is under way.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path

__all__ = [
    "STOP_SIGNALS",
    "TAG_VARIABLE",
    "Stopped",
    "command_of",
    "descendants",
    "end_processes",
    "end_tagged",
    "new_tag",
    "signals_deferred",
    "signals_raise",
    "tagged_processes",
]

#: Environment variable holding a launch's tag.
TAG_VARIABLE = "HIERFEDCEA_LAUNCH_TAG"


def new_tag() -> str:
    """A fresh, unique launch tag."""
    return uuid.uuid4().hex


def tagged_processes(tag: str) -> list[int]:
    """Pids (other than this process) whose initial environment holds ``tag``."""
    needle = f"{TAG_VARIABLE}={tag}".encode()
    own = os.getpid()
    found: list[int] = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == own:
            continue
        try:
            environ = (entry / "environ").read_bytes()
        except OSError:  # gone, or another user's
            continue
        if needle in environ.split(b"\0"):
            found.append(int(entry.name))
    return found


def descendants(roots: Iterable[int]) -> list[int]:
    """Every living descendant of ``roots`` (by parent pid, read from ``/proc``).

    Ray's dashboard and runtime-env agents start with an environment of their own (without
    the launch tag) and outlive their raylet: they are found as descendants, before anything
    is killed.
    """
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    found: list[int] = []
    stack = list(roots)
    while stack:
        for child in children.get(stack.pop(), []):
            if child not in found:
                found.append(child)
                stack.append(child)
    return found


def command_of(pid: int) -> list[str]:
    """The command line of ``pid`` (empty if it is gone or not ours to read)."""
    try:
        raw = (Path("/proc") / str(pid) / "cmdline").read_bytes()
    except OSError:
        return []
    return [part.decode(errors="replace") for part in raw.split(b"\0") if part]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie is dead for our purposes (its parent reaps it)
    with contextlib.suppress(OSError):
        stat = Path(f"/proc/{pid}/stat").read_text()
        return stat.rsplit(")", 1)[-1].split()[0] != "Z"
    return True


def end_processes(pids: Iterable[int], grace: float = 5.0) -> list[int]:
    """SIGTERM ``pids``, wait up to ``grace`` s, SIGKILL the rest; return those killed so."""
    pids = [p for p in pids if _alive(p)]
    for pid in pids:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGTERM)
    deadline = time.monotonic() + grace
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    stubborn = [p for p in pids if _alive(p)]
    for pid in stubborn:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    return stubborn


def end_tagged(tag: str, grace: float = 5.0) -> list[int]:
    """End every process carrying ``tag`` and their descendants; return their pids.

    The descendants are listed before anything is killed: Ray's agents carry no tag and would
    otherwise be orphaned when their raylet dies (:func:`descendants`).
    """
    tagged = tagged_processes(tag)
    pids = list(dict.fromkeys([*tagged, *descendants(tagged)]))
    end_processes(pids, grace)
    return pids


#: The signals that stop a command (:func:`signals_raise`).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Stopped(BaseException):
    """A stop signal arrived (:func:`signals_raise`): unwind, ending what was started.

    A ``BaseException``, so that ``except Exception`` clauses let it through.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        """``128 + signum``, the shell's code for a process ended by the signal."""
        return 128 + self.signum


class _SignalState:
    """The stop handler's state: raised already, deferred, a signal held back."""

    def __init__(self) -> None:
        self.raised = False
        self.deferred = 0
        self.pending: int | None = None

    def handler(self, signum: int, frame: object) -> None:
        if self.raised:  # already unwinding: a second signal must not cut the stop short
            return
        if self.deferred:
            self.pending = signum
            return
        self.raised = True
        raise Stopped(signum)


_STATE = _SignalState()


@contextlib.contextmanager
def signals_raise() -> Iterator[None]:
    """While inside, the first of :data:`STOP_SIGNALS` raises :class:`Stopped`.

    Later signals are ignored (the stop is under way).  Outside the main thread (where Python
    cannot install handlers) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _STATE.raised, _STATE.deferred, _STATE.pending = False, 0, None
    old = {s: signal.signal(s, _STATE.handler) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def signals_deferred() -> Iterator[None]:
    """Inside :func:`signals_raise`, hold a stop signal back until the block is left.

    For the stop itself (e.g. :meth:`hierfedcea.launch.LocalSuperLink.stop`): interrupted
    half-way, it would leave processes running.  A signal that arrived inside raises
    :class:`Stopped` on leaving (unless a stop is under way already).
    """
    _STATE.deferred += 1
    try:
        yield
    finally:
        _STATE.deferred -= 1
        signum, _STATE.pending = _STATE.pending, None
        if signum is not None and not _STATE.deferred and not _STATE.raised:
            _STATE.raised = True
            raise Stopped(signum)
