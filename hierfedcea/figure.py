"""The figure of one job: per-round fleet RMSE, final RMSE by crop family, epsilon over rounds.

Drawn with matplotlib's object API (a :class:`matplotlib.figure.Figure`, no pyplot state),
so it is safe in the ServerApp process and in tests. :func:`build_figure` returns the figure
(its Axes hold the plotted data), :func:`write_figure` saves it as ``summary.png``.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

from hierfedcea.outcome import JobOutcome, crop_families

__all__ = ["FIGURE_NAME", "build_figure", "write_figure"]

#: File name of a job's figure, in its output directory.
FIGURE_NAME = "summary.png"

_MODE = {"sample": "example-level DP-SGD", "facility": "facility-level DP", "none": "no DP"}


def _style(ax: Any, xlabel: str, ylabel: str) -> None:
    """Labels, integer round ticks, a light grid and a legend."""
    from matplotlib.ticker import MaxNLocator

    ax.set_xlabel(xlabel)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def _rounds_panel(ax: Any, job: JobOutcome) -> None:
    s = job.series
    x = s.model_rounds
    ax.plot(x, s.mean, color="C0", lw=2.0, label="fleet mean")
    ax.plot(x, s.median, color="C2", lw=1.2, label="median facility")
    ax.plot(x, s.worst, color="C3", lw=1.2, ls="--", label="worst facility")
    finite = [v for v in (*s.median, *s.worst) if math.isfinite(v) and v > 0]
    if finite and max(finite) > 5 * min(finite):  # one bad facility would flatten the others
        from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FormatStrFormatter("%.2g"))
        ax.yaxis.set_minor_formatter(NullFormatter())
    hours = job.cfg.eval.round_hours
    ax.set_title(f"per-round evaluation ({hours:g} h window)", fontsize=9)
    _style(ax, "model round (aggregations)", "RMSE of VPD (kPa)")


def _final_panel(ax: Any, job: JobOutcome) -> None:
    families = crop_families(job.cfg)
    by_family: dict[str, list[tuple[str, float]]] = {}
    for fid, value in sorted(job.final_rmse.items()):
        by_family.setdefault(families.get(fid, "?"), []).append((fid, value))
    names = sorted(by_family)
    for i, family in enumerate(names):
        points = by_family[family]
        n = len(points)
        xs = [i + (k - (n - 1) / 2) * min(0.6 / max(n, 1), 0.12) for k in range(n)]
        ax.scatter(xs, [v for _, v in points], s=18, color=f"C{i}", label=family, zorder=3)
        median = statistics.median(v for _, v in points)
        ax.hlines(median, i - 0.35, i + 0.35, color="k", lw=1.0, zorder=2)
    ax.set_xticks(range(len(names)), [n.replace("_", " ") for n in names], fontsize=8)
    days, start = job.cfg.eval.final_days, job.cfg.eval.final_start_day
    ax.set_title(f"final evaluation ({days:g} days from day {start}), per facility", fontsize=9)
    ax.set_ylabel("RMSE of VPD (kPa)")
    ax.grid(alpha=0.3, axis="y")
    if not job.final_rmse:
        ax.text(0.5, 0.5, "no final evaluation", ha="center", transform=ax.transAxes)


def _privacy_panel(ax: Any, job: JobOutcome) -> None:
    p = job.cfg.privacy
    s = job.series
    if p.mode == "none" or all(math.isnan(e) for e in s.epsilon_rdp):
        ax.text(0.5, 0.5, "no DP guarantee\n(privacy.mode = none)", ha="center", va="center")
        ax.set_axis_off()
        return
    ax.plot(s.rounds, s.epsilon_rdp, color="C4", lw=2.0, label="joint, RDP")
    if "pld" in job.epsilon and s.rounds:
        ax.plot([s.rounds[-1]], [job.epsilon["pld"]], "s", color="C5", label="joint, PLD (final)")
    ax.set_title(f"{_MODE.get(p.mode, p.mode)}: epsilon at delta {p.delta:g}", fontsize=9)
    _style(ax, "server round", "joint epsilon (largest over facilities)")


def build_figure(job: JobOutcome) -> Any:
    """The job's figure: three panels (a :class:`matplotlib.figure.Figure`)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(13.0, 4.0), dpi=100, layout="constrained")
    axes = fig.subplots(1, 3)
    _rounds_panel(axes[0], job)
    _final_panel(axes[1], job)
    _privacy_panel(axes[2], job)
    title = f"{job.name}: {job.cfg.strategy.name}, {job.cfg.fleet.num_facilities} facilities"
    fig.suptitle(title + (f" (FAILED: {job.failed})" if job.failed else ""), fontsize=10)
    return fig


def write_figure(job: JobOutcome, path: Path | None = None) -> Path:
    """Save the job's figure (default ``<job dir>/summary.png``); return its path."""
    path = Path(path) if path is not None else job.directory / FIGURE_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    build_figure(job).savefig(path)
    return path
