"""The end of a run: its figure(s) and a summary of at most ~12 lines, printed last.

:func:`finish_run` is the one call the ServerApp makes when its jobs are done: it reads each
job's outputs (:func:`hierfedcea.outcome.read_outcome`), writes each job's figure
(:func:`hierfedcea.figure.write_figure`) and prints :func:`summary_lines`. For one job::

    == hierfedcea: run summary ==
    job        hierfedcea-full-seed0: hierfedcea, 30 facilities, 100/100 rounds, 7m43s
    RMSE VPD   0.073 kPa fleet mean, final evaluation over 180 days from day 10
               median facility 0.065 kPa, worst 0.142 kPa (F17)
    energy     2.21 kWh/m2/day fleet mean (final evaluation)
    epsilon    joint 17.31 (RDP) / 15.90 (PLD) at delta 1e-05, example-level DP-SGD, ...
    traffic    up 1.24 MB, down 1.37 MB over 100 rounds (sized in 12 rounds)
    outputs    /.../outputs/main
    figure     /.../outputs/main/summary.png

With several jobs, one line per job (the first eight) replaces the job's detail lines.
:func:`write_markdown` writes the same facts as ``summary.md`` (``hierfedcea-report <run>``).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hierfedcea.figure import FIGURE_NAME, write_figure
from hierfedcea.outcome import JobOutcome, read_outcome
from hierfedcea.privacy.config import REPRODUCIBLE_NOISE_WARNING
from hierfedcea.progress import format_seconds

__all__ = [
    "HEADER",
    "REPRODUCIBLE_NOISE_NOTE",
    "finish_run",
    "is_run_dir",
    "job_dirs",
    "job_facts",
    "summary_lines",
    "write_markdown",
    "write_run_report",
]

#: First line of every summary.
HEADER = "== hierfedcea: run summary =="

#: Said whenever the run's DP noise was reproducible from the run's seed.
REPRODUCIBLE_NOISE_NOTE = REPRODUCIBLE_NOISE_WARNING

#: Jobs listed one per line in a multi-job summary.
MAX_JOB_LINES = 8

_MODE = {"sample": "example-level DP-SGD", "facility": "facility-level DP"}


def _num(value: float | None, digits: int = 3) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _bytes(value: float | None) -> str:
    if value is None:
        return "n/a"
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if value >= size:
            return f"{value / size:.2f} {unit}"
    return f"{value:.0f} B"


def reproducible_noise(job: JobOutcome) -> bool:
    """Whether the job's DP noise could be regenerated from its configuration.

    ``privacy.reproducible-noise`` says so where it exists; before it, noise was seeded from
    the run's seed unless ``privacy.secure-rng`` drew it from the OS.
    """
    p = job.cfg.privacy
    return bool(p.accounted and p.reproducible_noise)  # clip-only and none have no epsilon


def _epsilon_facts(job: JobOutcome) -> list[tuple[str, str]]:
    p = job.cfg.privacy
    if p.mode == "none":
        return [("epsilon", "none: no differential privacy (privacy.mode = none)")]
    if p.clip_only:
        return [("epsilon", "none: clip-only control, per-example clipping without noise")]
    if not job.epsilon:
        return [("epsilon", f"not reported ({p.mode}-level DP configured)")]
    spent = " / ".join(
        f"{job.epsilon[a]:.2f} ({a.upper()})" for a in ("rdp", "pld") if a in job.epsilon
    )
    facts = [
        (
            "epsilon",
            f"joint {spent} at delta {p.delta:g}, {_MODE.get(p.mode, p.mode)}, "
            "largest over facilities",
        )
    ]
    if reproducible_noise(job):
        facts.append(("", REPRODUCIBLE_NOISE_NOTE))
    return facts


def job_facts(job: JobOutcome, wall_seconds: float | None) -> list[tuple[str, str]]:
    """``(label, text)`` rows of one job's summary (label "" continues the row above)."""
    cfg = job.cfg
    wall = f", {format_seconds(wall_seconds)}" if wall_seconds is not None else ""
    facts = [
        (
            "job",
            f"{job.name}: {cfg.strategy.name}, {cfg.fleet.num_facilities} facilities, "
            f"{job.rounds_done}/{cfg.num_server_rounds} rounds{wall}",
        )
    ]
    if job.failed:
        facts.append(("FAILED", job.failed))
    ev = cfg.eval
    if job.final_rmse:
        missing = f", {job.missing_replies} missing" if job.missing_replies else ""
        facts += [
            (
                "RMSE VPD",
                f"{_num(job.final_stat('mean'))} kPa fleet mean, final evaluation over "
                f"{ev.final_days:g} days from day {ev.final_start_day}{missing}",
            ),
            (
                "",
                f"median facility {_num(job.final_stat('median'))} kPa, worst "
                f"{_num(job.final_stat('max'))} kPa ({job.worst_facility()})",
            ),
        ]
    else:
        facts.append(("RMSE VPD", "no final evaluation"))
    if job.final_energy:
        energy = sum(job.final_energy.values()) / len(job.final_energy)
        facts.append(("energy", f"{energy:.2f} kWh/m2/day fleet mean (final evaluation)"))
    facts += _epsilon_facts(job)
    if job.bytes_up is not None:
        facts.append(
            (
                "traffic",
                f"up {_bytes(job.bytes_up)}, down {_bytes(job.bytes_down)} over "
                f"{job.rounds_done} rounds (sized in {job.sized_rounds} rounds)",
            )
        )
    return facts


def _lines(facts: Sequence[tuple[str, str]]) -> list[str]:
    return [f"{label:<10} {text}" for label, text in facts]


def _multi(jobs: Sequence[JobOutcome], wall_seconds: float) -> list[str]:
    cfg = jobs[0].cfg
    ev = cfg.eval
    failed = sum(1 for j in jobs if j.failed)
    lines = [
        f"jobs       {len(jobs)} ({failed} failed), {cfg.fleet.num_facilities} facilities, "
        f"{format_seconds(wall_seconds)}; final RMSE VPD over {ev.final_days:g} days (kPa)",
        f"{'':<2}{'job':<36} {'mean':>6} {'median':>6} {'worst':>6}  joint eps RDP/PLD",
    ]
    for job in jobs[:MAX_JOB_LINES]:
        if job.failed:
            lines.append(f"  {job.name:<36} FAILED: {job.failed}"[:100])
            continue
        eps = "/".join(_num(job.epsilon.get(a), 2) for a in ("rdp", "pld"))
        if job.cfg.privacy.mode == "none":
            eps = "no DP"
        lines.append(
            f"  {job.name:<36} {_num(job.final_stat('mean')):>6} "
            f"{_num(job.final_stat('median')):>6} {_num(job.final_stat('max')):>6}  {eps}"
        )
    if len(jobs) > MAX_JOB_LINES:
        lines.append(f"  ... and {len(jobs) - MAX_JOB_LINES} more jobs (run.json lists them)")
    if any(reproducible_noise(j) and j.cfg.privacy.mode != "none" for j in jobs):
        lines.append(f"note       {REPRODUCIBLE_NOISE_NOTE}")
    return lines


def summary_lines(
    jobs: Sequence[JobOutcome], *, root: Path, wall_seconds: float, figures: Sequence[Path]
) -> list[str]:
    """The summary of a run of ``jobs`` whose outputs are under ``root``.

    ``figures`` are the figures written; with several jobs and none written the last line
    says how to draw them.
    """
    if not jobs:
        return [HEADER, "no jobs", f"outputs    {root}"]
    if len(jobs) == 1:
        body = _lines(job_facts(jobs[0], wall_seconds))
    else:
        body = _multi(jobs, wall_seconds)
    if len(figures) == 1:
        where = f"figure     {figures[0]}"
    elif figures:
        where = f"figures    {root}/<job>/{FIGURE_NAME} ({len(figures)})"
    elif len(jobs) > 1:
        where = f"figures    hierfedcea-report {root} draws one per job"
    else:
        where = "figure     not written"
    return [HEADER, *body, f"outputs    {root}", where]


def write_markdown(job: JobOutcome, figure: Path | None, path: Path | None = None) -> Path:
    """Write ``summary.md`` (the summary's facts and the figure) beside the job's outputs."""
    path = Path(path) if path is not None else job.directory / "summary.md"
    cfg = job.cfg
    rows = [f"| {label} | {text} |" for label, text in job_facts(job, _wall_seconds(job.directory))]
    text = [
        f"# {job.name}",
        "",
        f"`{cfg.strategy.name}` on {cfg.fleet.num_facilities} facilities (heterogeneity "
        f"`{cfg.fleet.heterogeneity}`, seed {cfg.seed}). Written by `hierfedcea-report` from "
        "this directory's `config.json`, `rounds.jsonl` and `final.json`.",
        "",
        "| | |",
        "|---|---|",
        *rows,
        "",
    ]
    if figure is not None:
        text += [f"![{job.name}]({_relative(Path(figure), path.parent)})", ""]
    path.write_text("\n".join(text), encoding="utf-8")
    return path


def _relative(path: Path, start: Path) -> str:
    import os

    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def _wall_seconds(directory: Path) -> float | None:
    for candidate in (directory, directory.parent):
        run = candidate / "run.json"
        if run.exists():
            data: dict[str, Any] = json.loads(run.read_text(encoding="utf-8"))
            if "wall_seconds" in data:
                return float(data["wall_seconds"])
    return None


def is_run_dir(directory: Path) -> bool:
    """Whether ``directory`` holds a run's outputs (one job, or a ``run.json`` over jobs)."""
    directory = Path(directory)
    return (directory / "config.json").exists() or (directory / "run.json").exists()


def job_dirs(directory: Path) -> list[Path]:
    """The job directories of a run directory (itself for a one-job run)."""
    directory = Path(directory)
    if (directory / "config.json").exists():
        return [directory]
    run = directory / "run.json"
    if run.exists():
        jobs = json.loads(run.read_text(encoding="utf-8")).get("jobs", {})
        found = [Path(info.get("dir") or directory / name) for name, info in jobs.items()]
        local = [directory / p.name for p in found]
        return [p if (p / "config.json").exists() else q for p, q in zip(found, local, strict=True)]
    return sorted(p.parent for p in directory.glob("*/config.json"))


def finish_run(
    root: Path,
    directories: Sequence[Path],
    wall_seconds: float,
    *,
    echo: bool = True,
    stream: Any = None,
    max_figures: int = MAX_JOB_LINES,
) -> list[str]:
    """Write each job's figure and print the run's summary (last); return its lines.

    A run of more than ``max_figures`` jobs (the experiments multiplex up to 64) gets no
    figures here (each costs ~0.5 s of the run's machine); ``hierfedcea-report`` draws them.
    """
    draw = len(directories) <= max_figures
    jobs: list[JobOutcome] = []
    figures: list[Path] = []
    notes: list[str] = []
    for directory in directories:
        try:
            job = read_outcome(directory)
        except (OSError, ValueError, KeyError) as err:
            notes.append(f"cannot read {directory}: {err}")
            continue
        jobs.append(job)
        if not draw:
            continue
        try:
            figures.append(write_figure(job))
        except Exception as err:  # a plotting failure must not hide the results
            notes.append(f"figure of {job.name} not written: {type(err).__name__}: {err}")
    lines = summary_lines(jobs, root=root, wall_seconds=wall_seconds, figures=figures)
    # e.g. send-metrics (reproducible noise has its own note in the summary)
    extra = {n for j in jobs for n in j.cfg.privacy.notes() if n != REPRODUCIBLE_NOISE_WARNING}
    lines += [f"privacy: {n}" for n in sorted(extra)]
    lines += notes[:2]
    if echo:
        out = stream or sys.stdout
        print("\n".join(lines), file=out, flush=True)
    return lines


def write_run_report(directory: Path) -> Path:
    """``hierfedcea-report <run dir>``: ``summary.md`` and ``summary.png`` of a run's outputs.

    A one-job run gets both in its directory. A multi-job run gets them in every job's
    directory and, in its own, a ``summary.md`` with the console summary and links to the
    jobs'. Returns the run's ``summary.md``.

    Raises
    ------
    FileNotFoundError
        If ``directory`` holds no job outputs.
    """
    directory = Path(directory).resolve()
    dirs = [d for d in job_dirs(directory) if (d / "config.json").exists()]
    if not dirs:
        raise FileNotFoundError(f"no run outputs (config.json, run.json) in {directory}")
    jobs = [read_outcome(d) for d in dirs]
    figures = [write_figure(job) for job in jobs]
    pages = [write_markdown(job, fig) for job, fig in zip(jobs, figures, strict=True)]
    if len(jobs) == 1 and dirs[0] == directory:
        return pages[0]
    wall = _wall_seconds(directory) or 0.0
    lines = summary_lines(jobs, root=directory, wall_seconds=wall, figures=figures)
    text = [
        f"# {directory.name}",
        "",
        "Written by `hierfedcea-report` from the jobs' outputs below.",
        "",
        "```",
        *lines,
        "```",
        "",
        *[
            f"* [{job.name}]({_relative(page, directory)})"
            for job, page in zip(jobs, pages, strict=True)
        ],
        "",
    ]
    path = directory / "summary.md"
    path.write_text("\n".join(text), encoding="utf-8")
    return path
