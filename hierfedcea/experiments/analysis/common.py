"""What every analysis shares: the summary record, what was simulated, paired samples, plots."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hierfedcea.experiments.collect import JobOutput, Outputs, RowOutput
from hierfedcea.experiments.stats import mean_ci, paired_difference, paired_wilcoxon
from hierfedcea.sim.plant import DT_S

__all__ = [
    "Summary",
    "begin",
    "by_method_seed",
    "ci_fields",
    "finite",
    "mean_curve",
    "paired_facility_values",
    "paired_fields",
    "seed_values",
    "setup_of",
    "wilcoxon_fields",
]


@dataclass
class Summary:
    """The result of one experiment's analysis (JSON-friendly through :meth:`to_dict`).

    Attributes
    ----------
    experiment, title : str
        Which experiment.
    setup : dict
        What was simulated (fleet, rounds, evaluation horizon, privacy), from a job's config.
    tables : dict of str to list of dict
        Named tables, one dict per row (also written as CSV).
    facts : dict
        The figures the report's verdicts use.
    series : dict
        Curves the report plots (``{name: {"x": [...], "y": [...]}}`` and the like).
    missing : list of str
        Jobs of the experiment that did not finish.
    """

    experiment: str
    title: str
    setup: dict[str, Any] = field(default_factory=dict)
    tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)
    facts: dict[str, Any] = field(default_factory=dict)
    series: dict[str, Any] = field(default_factory=dict)
    missing: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {
            "experiment": self.experiment,
            "title": self.title,
            "setup": self.setup,
            "tables": self.tables,
            "facts": self.facts,
            "series": self.series,
            "missing": self.missing,
        }


def setup_of(job: JobOutput) -> dict[str, Any]:
    """What a job simulated, in the words of the report (units in the keys)."""
    cfg = job.config
    privacy = cfg.privacy
    return {
        "facilities": cfg.fleet.num_facilities,
        "heterogeneity": cfg.fleet.heterogeneity,
        "zones_per_facility": 10,
        "rounds_T": cfg.num_server_rounds,
        "local_steps_E": cfg.training.local_steps,
        "batch_size_B": cfg.training.batch_size,
        "lr": cfg.training.lr,
        "prox_mu": cfg.training.prox_mu,
        "data_window_days": cfg.fleet.data_days,
        "val_fraction": cfg.fleet.val_fraction,
        "sim_step_s": DT_S,
        "final_eval_days": cfg.eval.final_days,
        "final_eval_start_day_of_year": cfg.eval.final_start_day,
        "round_eval_hours": cfg.eval.round_hours,
        "round_eval_start_day_of_year": cfg.eval.round_start_day,
        "privacy_mode": privacy.mode,
        "privacy_delta": privacy.delta,
        "privacy_targets": {
            "global": privacy.target_epsilon_global,
            "cluster": privacy.target_epsilon_cluster,
            "local": privacy.target_epsilon_local,
            "joint": privacy.target_epsilon_joint,
        },
        "privacy_local_tier": privacy.local_tier,
    }


def ci_fields(prefix: str, values: Sequence[float]) -> dict[str, float]:
    """``{prefix_mean, prefix_ci95, prefix_n}`` of ``values`` (half-width of the 95 % CI)."""
    ci = mean_ci(values)
    return {f"{prefix}_mean": ci.mean, f"{prefix}_ci95": ci.half_width, f"{prefix}_n": ci.n}


def seed_values(
    jobs: Mapping[int, JobOutput], value: Callable[[JobOutput], float]
) -> dict[int, float]:
    """``{seed: value(job)}`` (e.g. the fleet-mean final RMSE of each seed's job)."""
    return {s: float(value(j)) for s, j in sorted(jobs.items())}


def paired_fields(
    prefix: str, a: Mapping[int, float], b: Mapping[int, float], *, pct: bool = False
) -> dict[str, Any]:
    """The paired difference ``a - b`` over the seeds both have, with its 95 % t interval.

    Pairing is by seed: a seed draws the fleet, the initial model, the data and the noise,
    so two methods' jobs of one seed differ only by the method, and the seeds are the
    independent replicates (a seed's facilities share one model; pairing them as
    independent (seed, facility) pairs would overstate the evidence).  ``pct``: the
    per-seed difference is ``100 (a / b - 1)`` instead.

    Returns ``{prefix}_mean``, ``_ci95`` (half-width), ``_low``, ``_high``, ``_n``, the
    ``_by_seed`` differences and the ``_verdict`` (``lower`` / ``higher`` / ``no difference
    measured``, :func:`hierfedcea.experiments.stats.difference_verdict`).
    """
    seeds = sorted(set(a) & set(b))
    if pct:
        diffs = [100.0 * (a[s] / b[s] - 1.0) if b[s] else math.nan for s in seeds]
    else:
        diffs = [a[s] - b[s] for s in seeds]
    d = paired_difference(diffs, [0.0] * len(diffs))
    half = (d.high - d.mean) if math.isfinite(d.high) else math.nan
    return {
        f"{prefix}_mean": d.mean,
        f"{prefix}_ci95": half,
        f"{prefix}_low": d.low,
        f"{prefix}_high": d.high,
        f"{prefix}_n": d.n,
        f"{prefix}_by_seed": dict(zip((str(s) for s in seeds), diffs, strict=True)),
        f"{prefix}_verdict": d.verdict,
    }


def paired_facility_values(
    a: Mapping[int, JobOutput],
    b: Mapping[int, JobOutput],
    metric: str,
    facilities: Callable[[JobOutput], Iterable[str] | None] | None = None,
) -> tuple[list[float], list[float]]:
    """Per-facility final ``metric`` of two methods, paired by (seed, facility id).

    ``a`` and ``b`` map seed -> job; only seeds and facilities present in both count.
    ``facilities(job)`` restricts the facilities (e.g. honest ones).
    """
    xs: list[float] = []
    ys: list[float] = []
    for seed in sorted(set(a) & set(b)):
        keep = facilities(a[seed]) if facilities is not None else None
        va = a[seed].values(metric, keep)
        vb = b[seed].values(metric, keep)
        for fid in sorted(set(va) & set(vb)):
            xs.append(va[fid])
            ys.append(vb[fid])
    return xs, ys


def wilcoxon_fields(prefix: str, a: Sequence[float], b: Sequence[float]) -> dict[str, float]:
    """Wilcoxon signed-rank of ``a`` vs ``b``: p-value, pairs, median difference."""
    res = paired_wilcoxon(a, b)
    return {
        f"{prefix}_p": res.pvalue,
        f"{prefix}_pairs": res.n_pairs,
        f"{prefix}_median_diff": res.median_difference,
    }


def by_method_seed(
    rows: Iterable[RowOutput], key: Callable[[RowOutput], Any] | None = None
) -> dict[Any, dict[int, JobOutput]]:
    """``{key(row) (default: method): {seed: job}}``."""
    out: dict[Any, dict[int, JobOutput]] = {}
    for row in rows:
        out.setdefault(row.method if key is None else key(row), {})[row.seed] = row.job
    return out


def finite(values: Iterable[float]) -> list[float]:
    """The finite values."""
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def mean_curve(curves: Sequence[tuple[list[int], list[float]]]) -> tuple[list[int], list[float]]:
    """Pointwise mean of several ``(x, y)`` curves over the x present in all of them."""
    if not curves:
        return [], []
    common = set(curves[0][0])
    for xs, _ in curves[1:]:
        common &= set(xs)
    xs = sorted(common)
    maps = [dict(zip(cx, cy, strict=True)) for cx, cy in curves]
    return xs, [float(np.mean([m[x] for m in maps])) for x in xs]


def begin(outputs: Outputs, experiment: str) -> tuple[dict[str, Any], Summary, list[RowOutput]]:
    """An analysis's start: the experiment's manifest entry, an empty summary, its rows.

    The summary already has the title, the missing jobs and (if any row finished) the setup
    of the first row's job.
    """
    meta = outputs.meta(experiment)
    summary = Summary(
        experiment, meta.get("title", experiment), missing=outputs.missing(experiment)
    )
    rows = list(outputs.rows(experiment))
    if rows:
        summary.setup = setup_of(rows[0].job)
    return meta, summary, rows
