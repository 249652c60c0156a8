"""Run a :class:`~hierfedcea.experiments.spec.Plan`: few ``flwr run`` s, a manifest, resume.

Federated jobs are multiplexed into ``flwr run`` s of at most ``max_jobs_per_run`` jobs each
(one Ray start, one message exchange per round for all of them; every job of a run must have
the run's number of facilities).  The cap bounds what each SuperNode's ``context.state``
carries (a few hundred bytes per job, shipped to the Ray worker with every message).
Pooled baselines run in-process (:func:`hierfedcea.experiments.pooled.run_pooled`).

Everything is recorded in ``<output_dir>/manifest.json``, rewritten after every run: each
job's overrides, directory and status, each run's jobs and wall time, and each experiment's
rows.  With ``resume`` a job whose configuration is unchanged and whose ``final.json`` exists
and is complete (no failure, no final-evaluation reply missing) is not run again, so an
interrupted reproduction continues where it stopped.

A stop signal (SIGINT, SIGTERM, SIGHUP) ends everything the runner started — the current
``flwr run``'s whole tree (:meth:`hierfedcea.launch.LocalSuperLink.stop`: the ServerApp at
once, then the SuperLink, Ray and whatever carries the launch's tag) and the pooled
baselines' worker processes — records the jobs and runs in flight as interrupted (``resume``
runs them again) and raises :class:`hierfedcea.processes.Stopped`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hierfedcea.config import LaunchConfig, RunConfig, to_run_config, with_overrides
from hierfedcea.errors import ConfigError, HierFedCEAError
from hierfedcea.experiments.pooled import run_pooled
from hierfedcea.experiments.run import run_federated
from hierfedcea.experiments.spec import JobSpec, Plan
from hierfedcea.processes import Stopped, command_of, descendants, end_processes, signals_raise
from hierfedcea.progress import format_seconds
from hierfedcea.results import atomic_write_json

__all__ = ["MANIFEST", "RunnerOptions", "execute", "group_jobs", "read_manifest"]

MANIFEST = "manifest.json"


@dataclass(frozen=True)
class RunnerOptions:
    """How a plan is executed.

    Parameters
    ----------
    max_jobs_per_run : int
        Federated jobs multiplexed in one ``flwr run``.
    max_datasets_per_run : int
        Facility datasets (fleets x facilities) one ``flwr run`` may touch (see
        :func:`group_jobs`).
    pooled_workers : int
        Processes of the pooled baselines.
    resume : bool
        Skip jobs already finished with the same configuration.
    echo : bool
        Print progress (the runs' round lines and per-job tables, one line per run).
    num_cpus_per_client : int
        CPUs Ray reserves per ClientApp actor.
    overlap_pooled : bool
        Run the pooled baselines in the background while the federated runs go on.
    engine : {"flwr", "inprocess"}
        ``flwr``: each group is one ``flwr run`` through Flower's simulation engine (Ray);
        ``inprocess``: the same ServerApp code (:func:`hierfedcea.server_app.run_jobs`) over
        :class:`hierfedcea.inprocess.InProcessGrid`, in this process (tests, debugging).
    rerun : tuple of str
        Experiments whose jobs run again even if finished (e.g. after an engine fix):
        ``"table2"`` (all its jobs) or ``"table2:federated"`` (only its federated ones); the
        runs that made the old results stay listed in the manifest.
    """

    max_jobs_per_run: int = 64
    max_datasets_per_run: int = 240
    pooled_workers: int = 2
    resume: bool = True
    echo: bool = True
    num_cpus_per_client: int = 1
    overlap_pooled: bool = True
    engine: str = "flwr"
    rerun: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.engine not in ("flwr", "inprocess"):
            raise ConfigError(f"engine must be 'flwr' or 'inprocess'. Found {self.engine!r}")
        if self.max_jobs_per_run < 1:
            raise ConfigError(f"max_jobs_per_run must be >= 1. Found {self.max_jobs_per_run!r}")
        if self.pooled_workers < 1:
            raise ConfigError(f"pooled_workers must be >= 1. Found {self.pooled_workers!r}")


def read_manifest(output_dir: Path) -> dict[str, Any]:
    """The manifest of ``output_dir`` (empty if none)."""
    path = Path(output_dir) / MANIFEST
    if not path.exists():
        return {}
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def _fleet_key(job: JobSpec) -> tuple[str, int]:
    cfg = job.config
    return cfg.fleet.heterogeneity, cfg.seed


def group_jobs(
    jobs: Sequence[JobSpec], max_jobs: int, max_datasets: int = 240
) -> list[list[JobSpec]]:
    """Federated jobs in runs of one facility count, ``max_jobs`` and ``max_datasets`` at most.

    ``max_datasets`` counts facility datasets: distinct fleets x facilities.  Jobs are packed
    fleet by fleet (heterogeneity, seed), in their order of appearance.  The dataset cap keeps
    every dataset a run needs inside each Ray worker's memo of datasets
    (:func:`hierfedcea.clients.facility.facility_data` keeps 256): a run whose jobs touch
    more datasets than that would regenerate them on every message.
    """
    by_k: dict[int, dict[tuple[str, int], list[JobSpec]]] = {}
    for job in jobs:
        fleets = by_k.setdefault(job.config.fleet.num_facilities, {})
        fleets.setdefault(_fleet_key(job), []).append(job)
    groups: list[list[JobSpec]] = []
    for k, fleets in by_k.items():
        per_run = max(1, max_datasets // k)
        current: list[JobSpec] = []
        seen: set[tuple[str, int]] = set()
        for key, members in fleets.items():
            for job in members:
                if current and (
                    len(current) >= max_jobs or (key not in seen and len(seen) >= per_run)
                ):
                    groups.append(current)
                    current, seen = [], set()
                current.append(job)
                seen.add(key)
        if current:
            groups.append(current)
    return groups


def _done(output_dir: Path, entry: dict[str, Any] | None, job: JobSpec) -> bool:
    if not entry or entry.get("status") != "done":
        return False
    if entry.get("overrides") != dict(job.overrides):
        return False
    # re-checked, not trusted: a manifest written by an older version may call done what
    # this one does not (a final evaluation with missing replies)
    return _job_status(output_dir / str(entry["dir"])) == "done"


def _forced_jobs(plan: Plan, rerun: Sequence[str]) -> set[str]:
    """Jobs named by ``rerun``: ``<experiment>`` (all its jobs) or ``<experiment>:<kind>``."""
    kinds = {j.name: j.kind for j in plan.jobs}
    names = {e.name for e in plan.experiments}
    forced: set[str] = set()
    for item in rerun:
        experiment, _, kind = item.partition(":")
        if experiment not in names or kind not in ("", "federated", "pooled"):
            raise ConfigError(
                "rerun entries are <experiment> or <experiment>:federated|pooled with an "
                f"experiment of the plan {sorted(names)}. Found {item!r}"
            )
        forced |= {r.job for r in plan.rows_of(experiment) if not kind or kinds.get(r.job) == kind}
    return forced


def _job_status(directory: Path) -> str:
    """``done``, or why not: no ``final.json``, a failure, or final replies missing."""
    final = directory / "final.json"
    if not final.exists():
        return "missing: no final.json"
    data = json.loads(final.read_text(encoding="utf-8"))
    if data.get("failed"):
        return f"failed: {data['failed']}"
    lost = int(data.get("missing_replies", 0) or 0)
    if lost:
        return f"incomplete: {lost} facilities' final-evaluation replies missing"
    return "done"


class _Tail:
    """Print the progress lines of a growing log file (round lines and job tables)."""

    def __init__(self, path: Path, keep: Callable[[str], bool]) -> None:
        self.path, self.keep = path, keep
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self.path.exists() and not self.stop.is_set():
            time.sleep(0.2)
        if not self.path.exists():
            return
        with self.path.open(encoding="utf-8", errors="replace") as fh:
            while True:
                line = fh.readline()
                if line:
                    if self.keep(line):
                        print(line.rstrip(), flush=True)
                elif self.stop.is_set():
                    return
                else:
                    time.sleep(0.2)

    def __enter__(self) -> _Tail:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop.set()
        self.thread.join(timeout=5)


def _progress_line(line: str) -> bool:
    """Our RoundPrinter's lines, not Flower's per-strategy INFO lines."""
    text = line.lstrip()
    return (
        text.startswith(("round ", "preparing ", "final evaluation: "))
        or (line.startswith("    ") and ("RMSE_VPD" in line or line.rstrip().endswith(" ok")))
        or "FAILED" in line
        or "Traceback" in line
    )


class _Manifest:
    """The manifest being written (see the module docstring)."""

    def __init__(
        self,
        output_dir: Path,
        plan: Plan,
        profile: str,
        previous: dict[str, Any],
        forced: set[str] | frozenset[str] = frozenset(),
    ):
        self.output_dir = output_dir
        self.lock = threading.RLock()
        self.closed = False  # after a stop: what threads still report is not recorded
        self.data: dict[str, Any] = {
            "profile": profile,
            "started_at": time.time(),
            "experiments": {
                e.name: {
                    "title": e.title,
                    "analysis": dict(e.analysis),
                    "seeds": list(e.seeds),
                    "protocols": {p: dict(o) for p, o in e.protocols},
                    "rows": [r.to_dict() for r in plan.rows_of(e.name)],
                }
                for e in plan.experiments
            },
            "jobs": {},
            "runs": dict(previous.get("runs", {})),
        }
        for name, info in self.data["runs"].items():
            if info.get("status") == "running":  # its runner died without recording it
                lost = "interrupted: the runner ended without recording it"
                self.data["runs"][name] = info | {"status": "interrupted", "error": lost}
        old_jobs = previous.get("jobs", {})
        for job in plan.jobs:
            entry = old_jobs.get(job.name)
            if job.name not in forced and _done(output_dir, entry, job):
                self.data["jobs"][job.name] = dict(entry or {}) | {"reused": True}
            else:
                self.data["jobs"][job.name] = {
                    "overrides": dict(job.overrides),
                    "kind": job.kind,
                    "status": "pending",
                    "dir": None,
                    "run": None,
                }

    def pending(self, jobs: Sequence[JobSpec]) -> list[JobSpec]:
        return [j for j in jobs if self.data["jobs"][j.name]["status"] != "done"]

    def reserve(self, kinds: Sequence[str]) -> list[str]:
        """Names of the next runs (``<kind>-NN``, numbered after the runs already recorded)."""
        start = len(self.data["runs"])
        return [f"{kind}-{start + i:02d}" for i, kind in enumerate(kinds)]

    def begin(
        self, name: str, jobs: Sequence[JobSpec], directory: Path, info: dict[str, Any]
    ) -> None:
        """``jobs`` are running in run ``name`` (recorded at once: its name is taken)."""
        with self.lock:
            for job in jobs:
                self.data["jobs"][job.name].update(
                    {
                        "status": "running",
                        "dir": str(
                            _job_dir(directory, job.name, len(jobs)).relative_to(self.output_dir)
                        ),
                        "run": name,
                        "reused": False,
                    }
                )
            self.data["runs"][name] = dict(info)  # a copy: the caller goes on filling info
            self.write()

    def record_run(self, name: str, info: dict[str, Any]) -> None:
        with self.lock:
            if self.closed:
                return
            self.data["runs"][name] = info
            self.write()

    def interrupt(self, signum: int) -> None:
        """Record the jobs and runs in flight as interrupted, write, and record no more."""
        why = f"interrupted: stopped by signal {signum}"
        with self.lock:
            for entry in self.data["jobs"].values():
                if entry["status"] == "running":
                    entry["status"] = why
            for info in self.data["runs"].values():
                if info.get("status") == "running":
                    info["status"], info["error"] = "interrupted", why
                    info["wall_seconds"] = time.time() - float(info["started_at"])
            self.data["interrupted"] = {"signal": signum, "at": time.time()}
            self.write()
            self.closed = True

    def record_job(self, job: JobSpec, run: str, directory: Path) -> str:
        status = _job_status(directory)
        with self.lock:
            if self.closed:
                return status
            self.data["jobs"][job.name].update(
                {
                    "status": status,
                    "dir": str(directory.relative_to(self.output_dir)),
                    "run": run,
                    "reused": False,
                }
            )
        return status

    def write(self) -> None:
        with self.lock:
            if self.closed:
                return
            self.data["ended_at"] = time.time()
            atomic_write_json(self.output_dir / MANIFEST, self.data)


def _run_config(jobs: Sequence[JobSpec], num_facilities: int) -> RunConfig:
    entries = [{"name": j.name, **dict(j.overrides)} for j in jobs]
    return with_overrides(
        RunConfig(), {"num-facilities": num_facilities, "jobs": json.dumps(entries)}
    )


def _run_inprocess(cfg: RunConfig, root: Path, *, echo: bool) -> None:
    """The ServerApp's job loop over an in-process Grid (no Ray, no SuperLink)."""
    from hierfedcea.client_app import app as client_app
    from hierfedcea.inprocess import InProcessGrid
    from hierfedcea.server_app import run_jobs

    cfg = dataclasses.replace(cfg, output_dir=str(root))
    grid = InProcessGrid(
        client_app, num_nodes=cfg.fleet.num_facilities, run_config=to_run_config(cfg)
    )
    run_jobs(grid, cfg, echo=echo)


def _job_dir(root: Path, name: str, count: int) -> Path:
    return root / name if count > 1 else root


def _run_group(
    manifest: _Manifest, name: str, group: Sequence[JobSpec], options: RunnerOptions
) -> str | None:
    """One ``flwr run`` (or in-process run) of ``group``; returns the error, if any."""
    say = _say(options)
    root = manifest.output_dir / "runs" / name
    k = group[0].config.fleet.num_facilities
    say(
        f"[{name}] {len(group)} federated jobs x {k} facilities "
        f"({', '.join(j.name for j in group[:4])}{', ...' if len(group) > 4 else ''})"
    )
    info: dict[str, Any] = {
        "kind": "federated",
        "jobs": [j.name for j in group],
        "num_facilities": k,
        "started_at": time.time(),
        "status": "running",
        "error": None,
    }
    manifest.begin(name, group, root, info)
    t0 = time.perf_counter()
    try:
        if options.engine == "inprocess":
            _run_inprocess(_run_config(group, k), root, echo=options.echo)
        else:
            launch = LaunchConfig(num_cpus_per_client=options.num_cpus_per_client, echo=False)
            with (
                _Tail(root / "flwr-run.log", _progress_line)
                if options.echo
                else contextlib.nullcontext()
            ):
                run_federated(_run_config(group, k), launch, output_dir=root)
    except HierFedCEAError as err:
        info["error"] = str(err)
    info["wall_seconds"] = time.perf_counter() - t0
    info["status"] = "finished"
    run_json = root / "run.json"
    if run_json.exists():
        info["engine_seconds"] = json.loads(run_json.read_text())["wall_seconds"]
    for job in group:
        status = manifest.record_job(job, name, _job_dir(root, job.name, len(group)))
        if status != "done":
            say(f"[{name}] job {job.name}: {status}")
    manifest.record_run(name, info)
    say(f"[{name}] finished in {format_seconds(info['wall_seconds'])}")
    return None if info["error"] is None else f"{name}: {info['error']}"


def _run_pooled_jobs(
    manifest: _Manifest, name: str, pooled: Sequence[JobSpec], options: RunnerOptions
) -> str | None:
    """The pooled baselines in one process pool; returns the error, if any."""
    say = _say(options)
    root = manifest.output_dir / "runs" / name
    say(f"[{name}] pooled baselines: {len(pooled)} jobs, {options.pooled_workers} workers")
    info: dict[str, Any] = {"kind": "pooled", "jobs": [j.name for j in pooled], "error": None}
    info["started_at"], info["status"] = time.time(), "running"
    manifest.begin(name, pooled, root, info)
    t0 = time.perf_counter()
    entries = [{"name": j.name, **dict(j.overrides)} for j in pooled]
    cfg = with_overrides(RunConfig(), {"strategy": "centralized", "jobs": json.dumps(entries)})
    try:
        run_pooled(cfg, output_dir=root, workers=options.pooled_workers, echo=options.echo)
    except Exception as err:  # recorded in the manifest and reported by execute()
        info["error"] = f"{type(err).__name__}: {err}"
    if manifest.closed:  # stopped: its workers were ended under it
        return None
    info["wall_seconds"] = time.perf_counter() - t0
    info["status"] = "finished"
    for job in pooled:
        manifest.record_job(job, name, _job_dir(root, job.name, len(pooled)))
    manifest.record_run(name, info)
    say(f"[{name}] finished in {format_seconds(info['wall_seconds'])}")
    return None if info["error"] is None else f"{name}: {info['error']}"


def _say(options: RunnerOptions) -> Callable[[str], None]:
    def say(text: str) -> None:
        if options.echo:
            print(text, flush=True)

    return say


def execute(
    plan: Plan, output_dir: Path, *, profile: str, options: RunnerOptions | None = None
) -> dict[str, Any]:
    """Run every job of ``plan`` not already done; return the manifest.

    The pooled baselines run in a background thread (their own process pool) while the
    federated runs go on (``overlap_pooled``): a ``flwr run`` leaves the cores partly idle
    between its polls, and the pooled work fills them.

    Raises
    ------
    HierFedCEAError
        If a ``flwr run`` or the pooled run fails (recorded in the manifest first); jobs that
        failed inside a run are recorded as failed and do not stop the others.
    Stopped
        On SIGINT, SIGTERM or SIGHUP, after every process the runner started is ended and the
        jobs in flight are recorded as interrupted (see the module docstring).
    """
    options = options or RunnerOptions()
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    previous = read_manifest(output_dir) if options.resume else {}
    forced = _forced_jobs(plan, options.rerun)
    manifest = _Manifest(output_dir, plan, profile, previous, forced)
    manifest.write()
    t_start = time.perf_counter()
    with signals_raise():
        try:
            errors = _run_plan(manifest, plan, options)
        except Stopped as stop:
            _stop(manifest, stop.signum, options)
            raise
    manifest.data["wall_seconds"] = time.perf_counter() - t_start
    manifest.write()
    failures = [e for e in errors if e]
    if failures:
        raise HierFedCEAError("; ".join(failures))
    return manifest.data


def _run_plan(manifest: _Manifest, plan: Plan, options: RunnerOptions) -> list[str | None]:
    """Run the pending jobs of ``plan`` (the pooled ones in the background); their errors."""
    output_dir = manifest.output_dir
    federated = manifest.pending([j for j in plan.jobs if j.kind == "federated"])
    pooled = manifest.pending([j for j in plan.jobs if j.kind == "pooled"])
    groups = group_jobs(federated, options.max_jobs_per_run, options.max_datasets_per_run)
    reused = len(plan.jobs) - len(federated) - len(pooled)
    _say(options)(
        f"{len(plan.jobs)} jobs ({reused} already done): {len(federated)} federated in "
        f"{len(groups)} flwr run(s), {len(pooled)} pooled; output {output_dir}"
    )
    names = manifest.reserve(["pooled"] * bool(pooled) + ["flwr"] * len(groups))
    errors: list[str | None] = []
    background: threading.Thread | None = None
    if pooled:
        pooled_name = names.pop(0)

        def work() -> None:
            errors.append(_run_pooled_jobs(manifest, pooled_name, pooled, options))

        if options.overlap_pooled and options.engine == "flwr":
            background = threading.Thread(target=work, name="pooled", daemon=True)
            background.start()
        else:
            work()
    for name, group in zip(names, groups, strict=True):
        errors.append(_run_group(manifest, name, group, options))
    if background is not None:
        background.join()
    return errors


def _stop(manifest: _Manifest, signum: int, options: RunnerOptions) -> None:
    """After a stop signal: record what was in flight, end every process still running.

    The current ``flwr run``'s tree is already ended (leaving ``run_federated``'s ``with``
    block stops its SuperLink); what is left are the pooled baselines' workers (children of
    this process), listed with their own children before any is ended.  Multiprocessing's
    resource tracker is left alone: it ends when this process does (its pipe closes), and
    ended before, it would be started again to unregister the pool's semaphores.
    """
    manifest.interrupt(signum)
    left = [
        pid
        for pid in descendants([os.getpid()])
        if not any("multiprocessing.resource_tracker" in part for part in command_of(pid))
    ]
    end_processes(left, grace=1.0)
    _say(options)(f"stopped by signal {signum}; the manifest records the interrupted jobs")
