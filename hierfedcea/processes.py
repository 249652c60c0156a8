"""Ending every process a launch started, including those that left its process group.

Stopping a SuperLink's process group ends the SuperLink, its SuperExec and the simulation,
but not everything they started: Ray's ``ray::DashboardAgent`` and ``ray::RuntimeEnvAgent``
can leave the group (parent pid 1 after a crash) and may ignore SIGTERM.  So every launch
puts a unique tag in the environment of what it starts (:data:`TAG_VARIABLE`); children
inherit it, whatever group or session they move to.  :func:`end_tagged` finds the processes
whose *initial* environment (``/proc/<pid>/environ``) carries the tag — only processes of
this user can be read, and only those with this launch's tag match, so nothing of anyone
else's is touched — and ends them: SIGTERM, a grace period, then SIGKILL.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
import uuid
from collections.abc import Iterable
from pathlib import Path

__all__ = [
    "TAG_VARIABLE",
    "command_of",
    "descendants",
    "end_processes",
    "end_tagged",
    "new_tag",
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
