"""Table II: every method's closed-loop control quality, energy, convergence and robustness.

Per method and seed, from the final evaluation (``final.json``, the deployed models over
``eval.final-days``):

* RMSE, std and overshoot of VPD and HVAC energy: means over the fleet's facilities;
* worst-facility RMSE: the largest facility RMSE of the fleet; median-facility RMSE (robust
  to a few facilities whose loop the deployed gains destabilise);
* energy reduction vs Local-Only: ``100 (E_local - E) / E_local`` of the fleet means, same seed
  (same fleet and weather);
* rounds to fleet RMSE < threshold: the first model round whose per-round fleet-mean RMSE
  (the ``eval.*`` metrics: each facility evaluates the model it received) is below the
  threshold; ``None`` (shown "> T") if no model of the run got there;
* rounds to 90 % of the gain: the first model round whose per-round fleet-mean RMSE has made
  90 % of the run's best improvement over the round-0 model (needs no absolute target);
* rounds to the relative threshold: the first model round whose per-round fleet-mean RMSE is
  below ``relative-threshold`` (0.9) x the run's round-0 value, reported beside the paper's
  absolute 0.10 kPa (which our round-0 model may already beat).

Across seeds: mean and 95 % Student-t interval.  Every pairwise comparison (HierFedCEA
against each method, each method against Current-TL, each method with DP against its
clip-only control) is the paired difference of the fleet-mean final RMSE by seed, with its
95 % t interval and the verdict rule of :func:`hierfedcea.experiments.stats
.difference_verdict`; the Wilcoxon signed-rank test on per-facility values paired by (seed,
facility) is kept beside it (what the paper reports).  Seed stability: Kendall's W of the
methods' ranking by fleet-mean RMSE over the seeds (all methods, and the paper's six
federated ones), and each method's mean rank.

Rows: the experiment's ``main-variant`` (default: its first variant) is the table; the
``clip-variant`` (default ``clip-only``: per-example clipping, no noise) gives each method's
clip-only control.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.stats import rankdata

from hierfedcea.experiments.analysis.common import (
    Summary,
    begin,
    by_method_seed,
    ci_fields,
    mean_curve,
    paired_facility_values,
    paired_fields,
    setup_of,
    wilcoxon_fields,
)
from hierfedcea.experiments.collect import JobOutput, Outputs, RowOutput
from hierfedcea.experiments.stats import (
    kendalls_w,
    rounds_to_gain,
    rounds_to_relative,
    rounds_to_threshold,
)

__all__ = ["FEDERATED_RANKING", "analyze_table2", "kendall_fields", "method_metrics", "split_rows"]

METRICS = ("rmse_vpd_kpa", "std_vpd_kpa", "overshoot_pct", "energy_kwh_m2_day")

#: The paper's federated ranking (Table II), whose seed stability is reported on its own.
FEDERATED_RANKING = ("fedavg", "fedprox", "scaffold", "perfedavg", "fedper", "hierfedcea")


def split_rows(
    rows: list[RowOutput], meta: dict[str, Any]
) -> tuple[list[RowOutput], list[RowOutput], str, str]:
    """The main variant's rows, the clip-only control's rows, and the two variant names."""
    params = meta.get("analysis", {})
    variants = list(dict.fromkeys(str(r["variant"]) for r in meta["rows"]))
    main = str(params.get("main-variant", variants[0] if variants else ""))
    clip = str(params.get("clip-variant", "clip-only"))
    return (
        [r for r in rows if r.variant == main],
        [r for r in rows if r.variant == clip],
        main,
        clip,
    )


def kendall_fields(
    per: dict[str, dict[int, dict[str, Any]]], methods: list[str], metric: str = "rmse_vpd_kpa"
) -> dict[str, Any]:
    """Kendall's W of ``methods`` ranked by ``metric`` in each seed they all have."""
    present = [m for m in methods if m in per]
    seeds = sorted(set.intersection(*(set(per[m]) for m in present))) if present else []
    w = kendalls_w([[per[m][s][metric] for m in present] for s in seeds] or [[]])
    return {
        "w": w.w,
        "chi2": w.chi2,
        "df": w.df,
        "pvalue": w.pvalue,
        "seeds": w.raters,
        "methods": present,
    }


def method_metrics(job: JobOutput, threshold: float, relative: float = 0.9) -> dict[str, Any]:
    """One job's Table II figures (fleet means, worst facility, rounds to threshold)."""
    out: dict[str, Any] = {m: job.fleet_mean(m) for m in METRICS}
    out["worst_rmse_vpd_kpa"] = job.fleet_max("rmse_vpd_kpa")
    rmse = [v for v in job.values("rmse_vpd_kpa").values() if math.isfinite(v)]
    out["median_rmse_vpd_kpa"] = float(np.median(rmse)) if rmse else math.nan
    out["epsilon_joint_rdp"] = job.fleet_mean("privacy.epsilon-joint-rdp")
    if job.pooled:
        out["rounds_to_threshold"] = None
        out["rounds_to_90pct_gain"] = None
        out["rounds_to_relative"] = None
        out["round0_rmse_vpd_kpa"] = math.nan
        out["evaluated_rounds"] = 0
    else:
        xs, ys = job.curve("rmse_vpd_kpa")
        out["rounds_to_threshold"] = rounds_to_threshold(xs, ys, threshold)
        out["rounds_to_90pct_gain"] = rounds_to_gain(xs, ys, 0.9)
        out["rounds_to_relative"] = rounds_to_relative(xs, ys, relative)
        out["round0_rmse_vpd_kpa"] = ys[xs.index(min(xs))] if xs else math.nan
        out["evaluated_rounds"] = len(xs)
    return out


def _rounds_cell(values: list[int | None], rounds: int, key: str = "rounds") -> dict[str, Any]:
    """Rounds to a threshold over seeds: the per-seed list, how many reached, the median.

    ``key`` names the fields (``rounds``: ``rounds_to_threshold``, ``rounds_reached``, ...;
    another key ``k``: ``k``, ``k_reached``, ``k_median``, ``k_label``).
    """
    reached = [v for v in values if v is not None]
    every = bool(values) and len(reached) == len(values)
    if every:
        label = f"{np.median(reached):.0f}"
    elif not reached:
        label = f"> {rounds}" if values else "-"
    else:
        label = f"{len(reached)}/{len(values)} seeds"
    name = "rounds_to_threshold" if key == "rounds" else key
    return {
        name: values,
        f"{key}_reached": len(reached),
        f"{key}_median": float(np.median(reached)) if every else None,
        f"{key}_label": label,
    }


def _fleet(per: dict[int, dict[str, Any]], metric: str = "rmse_vpd_kpa") -> dict[int, float]:
    return {s: float(v[metric]) for s, v in per.items()}


def analyze_table2(outputs: Outputs, experiment: str = "table2") -> Summary:
    """The Table II summary of ``outputs`` (see the module docstring)."""
    meta, summary, all_rows = begin(outputs, experiment)
    if not all_rows:
        return summary
    rows, clip_rows, main, clip = split_rows(all_rows, meta)
    if not rows:
        return summary
    params = meta.get("analysis", {})
    threshold = float(params.get("threshold-kpa", 0.10))
    relative = float(params.get("relative-threshold", 0.9))
    reference = str(params.get("energy-reference", "local"))
    against = str(params.get("wilcoxon-against", "current-tl"))
    jobs = by_method_seed(rows)
    order = [
        m
        for m in dict.fromkeys(r["method"] for r in meta["rows"] if r["variant"] == main)
        if m in jobs
    ]
    federated = next((j for j in jobs.get("hierfedcea", {}).values()), rows[0].job)
    summary.setup = setup_of(federated)
    t_rounds = summary.setup["rounds_T"]
    per: dict[str, dict[int, dict[str, Any]]] = {
        m: {s: method_metrics(j, threshold, relative) for s, j in seeds.items()}
        for m, seeds in jobs.items()
    }
    ranks = _mean_ranks(per, order)
    table = []
    for method in order:
        seeds = per[method]
        row: dict[str, Any] = {"method": method, "seeds": sorted(seeds)}
        for metric in (
            *METRICS,
            "worst_rmse_vpd_kpa",
            "median_rmse_vpd_kpa",
            "epsilon_joint_rdp",
            "round0_rmse_vpd_kpa",
        ):
            row.update(ci_fields(metric, [seeds[s][metric] for s in sorted(seeds)]))
        row["mean_rank"] = ranks.get(method, math.nan)
        ref = per.get(reference, {})
        reductions = [
            100.0
            * (ref[s]["energy_kwh_m2_day"] - seeds[s]["energy_kwh_m2_day"])
            / ref[s]["energy_kwh_m2_day"]
            for s in sorted(seeds)
            if s in ref and ref[s]["energy_kwh_m2_day"] > 0
        ]
        row.update(ci_fields("energy_reduction_pct", reductions if method != reference else []))
        if not jobs[method][next(iter(seeds))].pooled:
            row.update(
                _rounds_cell([seeds[s]["rounds_to_threshold"] for s in sorted(seeds)], t_rounds)
            )
            row.update(
                _rounds_cell(
                    [seeds[s]["rounds_to_relative"] for s in sorted(seeds)],
                    t_rounds,
                    "rounds_to_relative",
                )
            )
            gains = [seeds[s]["rounds_to_90pct_gain"] for s in sorted(seeds)]
            row["rounds_to_90pct_gain"] = gains
            row.update(ci_fields("rounds_to_90pct_gain", [g for g in gains if g is not None]))
        else:
            row.update(_rounds_cell([], t_rounds))
            row.update(_rounds_cell([], t_rounds, "rounds_to_relative"))
        if against in jobs and method != against:
            a, b = paired_facility_values(jobs[method], jobs[against], "rmse_vpd_kpa")
            row.update(wilcoxon_fields(f"wilcoxon_vs_{against}", a, b))
            row.update(paired_fields(f"vs_{against}", _fleet(seeds), _fleet(per[against])))
        table.append(row)
    summary.tables["main"] = table
    summary.tables["clip"] = _clip_table(clip_rows, per, order, threshold, relative)
    summary.facts = _facts(table, jobs, against, per)
    summary.facts.update(
        {
            "threshold_kpa": threshold,
            "relative_threshold": relative,
            "rounds_T": t_rounds,
            "main_variant": main,
            "clip_variant": clip,
            "kendall_w": kendall_fields(per, order),
            "kendall_w_federated": kendall_fields(per, list(FEDERATED_RANKING)),
            "clip": {r["method"]: r for r in summary.tables["clip"]},
        }
    )
    summary.series["convergence"] = _curves(jobs, order)
    for row_output in all_rows:
        row_output.job.drop_rounds()
    return summary


def _mean_ranks(per: dict[str, dict[int, dict[str, Any]]], order: list[str]) -> dict[str, float]:
    """Each method's rank by fleet-mean RMSE (1 = lowest), averaged over the common seeds."""
    present = [m for m in order if m in per]
    seeds = sorted(set.intersection(*(set(per[m]) for m in present))) if present else []
    if not seeds:
        return {}
    ranks = np.array(
        [rankdata([per[m][s]["rmse_vpd_kpa"] for m in present]) for s in seeds], dtype=float
    )
    return dict(zip(present, ranks.mean(axis=0).tolist(), strict=True))


def _clip_table(
    clip_rows: list[RowOutput],
    per: dict[str, dict[int, dict[str, Any]]],
    order: list[str],
    threshold: float,
    relative: float,
) -> list[dict[str, Any]]:
    """Each method's clip-only control: its RMSE and the paired cost of noise (DP - clip)."""
    jobs = by_method_seed(clip_rows)
    out = []
    for method in [m for m in order if m in jobs] + [m for m in jobs if m not in order]:
        seeds = {s: method_metrics(j, threshold, relative) for s, j in jobs[method].items()}
        row: dict[str, Any] = {"method": method, "seeds": sorted(seeds)}
        for metric in ("rmse_vpd_kpa", "worst_rmse_vpd_kpa", "median_rmse_vpd_kpa"):
            row.update(ci_fields(metric, [seeds[s][metric] for s in sorted(seeds)]))
        if method in per:
            row.update(paired_fields("dp_minus_clip_kpa", _fleet(per[method]), _fleet(seeds)))
            row.update(
                paired_fields("dp_vs_clip_pct", _fleet(per[method]), _fleet(seeds), pct=True)
            )
        out.append(row)
    return out


def _facts(
    table: list[dict[str, Any]],
    jobs: dict[str, dict[int, JobOutput]],
    against: str,
    per: dict[str, dict[int, dict[str, Any]]],
) -> dict[str, Any]:
    by = {r["method"]: r for r in table}
    facts: dict[str, Any] = {"methods": by}
    if "hierfedcea" in jobs:
        versus = {}
        mine = _fleet(per["hierfedcea"])
        for method in jobs:
            if method == "hierfedcea":
                continue
            a, b = paired_facility_values(jobs["hierfedcea"], jobs[method], "rmse_vpd_kpa")
            versus[method] = wilcoxon_fields("wilcoxon", a, b)
            versus[method].update(paired_fields("diff", mine, _fleet(per[method])))
            versus[method].update(paired_fields("pct", mine, _fleet(per[method]), pct=True))
        facts["hierfedcea_vs"] = versus
    facts["wilcoxon_against"] = against
    return facts


def _curves(jobs: dict[str, dict[int, JobOutput]], order: list[str]) -> dict[str, Any]:
    """Per-round fleet-mean RMSE of each federated method, mean over seeds."""
    out: dict[str, Any] = {}
    for method in order:
        seeds = jobs[method]
        if next(iter(seeds.values())).pooled:
            continue
        xs, ys = mean_curve([j.curve("rmse_vpd_kpa") for j in seeds.values()])
        out[method] = {"x": xs, "y": ys}
    return out
