"""Run the configured mutants (scripts/mutants.toml) and print the survivors.

Each mutant is one textual change (``find`` -> ``replace``, which must occur exactly once in
``file``) applied alone to a private copy of the tree (``.mutation/tree-<k>``, synced from
the working tree, never the working tree itself), then that mutant's ``tests`` are run with
pytest in the copy. A mutant is *killed* when pytest fails (or times out), *survived* when
it passes. Before any mutant, every test selection is run once unmutated: a selection that
fails there would kill everything and prove nothing, so the run stops.

Usage: ``scripts/mutation.sh [--only ID ...] [--jobs N] [--list]``; exits 1 if a mutant
survived or a mutant's ``find`` text is not in its file exactly once.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import tomllib

ROOT = Path(__file__).resolve().parents[1]
WORK = ROOT / ".mutation"
CONFIG = ROOT / "scripts" / "mutants.toml"
T = TypeVar("T")


@dataclass(frozen=True)
class Mutant:
    """One configured mutant."""

    id: str
    file: str
    find: str
    replace: str
    tests: tuple[str, ...]
    why: str


@dataclass(frozen=True)
class Outcome:
    """What the tests said about a mutant."""

    mutant: Mutant
    status: str  # "killed", "survived", "timeout", "error" (pytest exit >= 2), "bad-pattern"
    seconds: float
    detail: str = ""


def load(path: Path) -> list[Mutant]:
    """The mutants of ``path`` (ids unique, every field present)."""
    data = tomllib.loads(path.read_text())
    out = [
        Mutant(m["id"], m["file"], m["find"], m["replace"], tuple(m["tests"]), m.get("why", ""))
        for m in data["mutant"]
    ]
    ids = [m.id for m in out]
    dupes = sorted({i for i in ids if ids.count(i) > 1})
    if dupes:
        raise SystemExit(f"duplicate mutant ids in {path}: {dupes}")
    return out


def tracked_files() -> list[str]:
    """Files of the working tree git knows or would add (tracked + untracked, not ignored)."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        check=True,
        capture_output=True,
    ).stdout.decode()
    return [f for f in listed.split("\0") if f and (ROOT / f).is_file()]


def sync(copy: Path, files: list[str]) -> None:
    """Make ``copy`` hold the working tree's current ``files`` (copies only what changed)."""
    for rel in files:
        src, dst = ROOT / rel, copy / rel
        st = src.stat()
        if dst.exists():
            dt = dst.stat()
            if dt.st_size == st.st_size and dt.st_mtime == st.st_mtime:
                continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)


def env_for(copy: Path) -> dict[str, str]:
    """The environment of a test run in ``copy``: its sources first on the path."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(copy), str(copy / "examples" / "dropin")])
    env["PYTHONHASHSEED"] = "0"
    env["PYTHONDONTWRITEBYTECODE"] = "1"  # a mutant's .pyc must never outlive it
    env.setdefault("FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION", "1")
    return env


def pytest(copy: Path, tests: tuple[str, ...], timeout: float) -> tuple[int | None, str]:
    """Run ``tests`` in ``copy``: (exit code or None on timeout, last lines of output)."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    try:
        done = subprocess.run(
            cmd, cwd=copy, env=env_for(copy), capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return None, f"timeout after {timeout:.0f} s"
    tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-3:])
    return done.returncode, tail


def check_copy(copy: Path) -> None:
    """Refuse to run if ``hierfedcea`` would not be imported from ``copy``."""
    probe = subprocess.run(
        [sys.executable, "-c", "import hierfedcea, sys; sys.stdout.write(hierfedcea.__file__)"],
        cwd=copy,
        env=env_for(copy),
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    if not Path(probe).resolve().is_relative_to(copy.resolve()):
        raise SystemExit(f"hierfedcea is imported from {probe}, not from the copy {copy}")


def run_one(copy: Path, mutant: Mutant, timeout: float) -> Outcome:
    """Apply ``mutant`` in ``copy``, run its tests, restore the file."""
    path = copy / mutant.file
    original = path.read_text()
    count = original.count(mutant.find)
    if count != 1:
        return Outcome(mutant, "bad-pattern", 0.0, f"`find` occurs {count} times")
    t0 = time.perf_counter()
    try:
        path.write_text(original.replace(mutant.find, mutant.replace))
        code, tail = pytest(copy, mutant.tests, timeout)
    finally:
        path.write_text(original)
        shutil.copystat(ROOT / mutant.file, path)  # the copy is in sync again
    seconds = time.perf_counter() - t0
    if code is None:
        return Outcome(mutant, "timeout", seconds, tail)
    status = {0: "survived", 1: "killed"}.get(code, "error")  # 1: tests failed
    return Outcome(mutant, status, seconds, tail)


def main(argv: list[str] | None = None) -> int:
    """Run the mutants; print each outcome and the survivors."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", nargs="*", default=None, help="run only these mutant ids")
    parser.add_argument("--jobs", type=int, default=1, help="mutants run at once (one copy each)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per test run")
    parser.add_argument("--list", action="store_true", help="list the mutants and stop")
    parser.add_argument("--config", type=Path, default=CONFIG)
    args = parser.parse_args(argv)
    mutants = load(args.config)
    if args.only is not None:
        unknown = sorted(set(args.only) - {m.id for m in mutants})
        if unknown:
            raise SystemExit(f"unknown mutant ids: {unknown}")
        mutants = [m for m in mutants if m.id in args.only]
    if args.list:
        for m in mutants:
            print(f"{m.id:32s} {m.file:38s} {' '.join(m.tests)}")
        return 0
    jobs = max(1, min(args.jobs, len(mutants)))
    copies = [WORK / f"tree-{k}" for k in range(jobs)]
    files = tracked_files()
    for copy in copies:
        sync(copy, files)
        check_copy(copy)
    free = list(copies)

    def on_a_copy(fn: Callable[[Path], T]) -> T:
        copy = free.pop()  # one thread per copy: list.pop/append are atomic
        try:
            return fn(copy)
        finally:
            free.append(copy)

    # the unmutated baseline of every test selection must pass
    selections = sorted({m.tests for m in mutants})
    print(f"baseline: {len(selections)} test selection(s), unmutated", flush=True)
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        results = pool.map(lambda t: on_a_copy(lambda c: pytest(c, t, args.timeout)), selections)
        for tests, (code, tail) in zip(selections, results, strict=True):
            if code != 0:
                print(f"baseline FAILED for {' '.join(tests)}:\n{tail}")
                return 2
    print(f"running {len(mutants)} mutant(s) on {jobs} copy(ies)", flush=True)
    outcomes: list[Outcome] = []
    with ThreadPoolExecutor(max_workers=jobs) as pool:
        done = pool.map(lambda m: on_a_copy(lambda c: run_one(c, m, args.timeout)), mutants)
        for outcome in done:
            outcomes.append(outcome)
            m = outcome.mutant
            print(f"{outcome.status:11s} {outcome.seconds:6.1f}s  {m.id:32s} {m.file}", flush=True)
    survivors = [o for o in outcomes if o.status in ("survived", "bad-pattern")]
    errors = [o for o in outcomes if o.status == "error"]
    killed = sum(o.status in ("killed", "timeout") for o in outcomes)
    print(f"\n{killed} of {len(outcomes)} mutants killed by failing tests")
    if errors:  # pytest could not run: the mutant (or the selection) is broken, not caught
        print("ERRORS (pytest exit >= 2: check that the mutant is valid code):")
        for o in errors:
            print(f"  {o.mutant.id} ({o.mutant.file}): {o.detail}")
    if survivors:
        print("SURVIVORS:")
        for o in survivors:
            print(f"  {o.mutant.id} ({o.status}, {o.mutant.file}): {o.mutant.why} {o.detail}")
    return 1 if survivors or errors else 0


if __name__ == "__main__":
    raise SystemExit(main())
