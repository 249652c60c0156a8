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
  90 % of the run's best improvement over the round-0 model (needs no absolute target).

Across seeds: mean and 95 % Student-t interval.  Wilcoxon signed-rank of each method against
Current-TL on per-facility final RMSE, paired by (seed, facility): the same facility, fleet
and weather under both methods.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hierfedcea.experiments.analysis.common import (
    Summary,
    begin,
    by_method_seed,
    ci_fields,
    mean_curve,
    paired_facility_values,
    setup_of,
    wilcoxon_fields,
)
from hierfedcea.experiments.collect import JobOutput, Outputs
from hierfedcea.experiments.stats import rounds_to_gain, rounds_to_threshold

__all__ = ["analyze_table2", "method_metrics"]

METRICS = ("rmse_vpd_kpa", "std_vpd_kpa", "overshoot_pct", "energy_kwh_m2_day")


def method_metrics(job: JobOutput, threshold: float) -> dict[str, Any]:
    """One job's Table II figures (fleet means, worst facility, rounds to threshold)."""
    out: dict[str, Any] = {m: job.fleet_mean(m) for m in METRICS}
    out["worst_rmse_vpd_kpa"] = job.fleet_max("rmse_vpd_kpa")
    rmse = [v for v in job.values("rmse_vpd_kpa").values() if math.isfinite(v)]
    out["median_rmse_vpd_kpa"] = float(np.median(rmse)) if rmse else math.nan
    out["epsilon_joint_rdp"] = job.fleet_mean("privacy.epsilon-joint-rdp")
    if job.pooled:
        out["rounds_to_threshold"] = None
        out["rounds_to_90pct_gain"] = None
        out["evaluated_rounds"] = 0
    else:
        xs, ys = job.curve("rmse_vpd_kpa")
        out["rounds_to_threshold"] = rounds_to_threshold(xs, ys, threshold)
        out["rounds_to_90pct_gain"] = rounds_to_gain(xs, ys, 0.9)
        out["evaluated_rounds"] = len(xs)
    return out


def _rounds_cell(values: list[int | None], rounds: int) -> dict[str, Any]:
    """Rounds to the threshold over seeds: the per-seed list, how many reached, the median."""
    reached = [v for v in values if v is not None]
    every = bool(values) and len(reached) == len(values)
    if every:
        label = f"{np.median(reached):.0f}"
    elif not reached:
        label = f"> {rounds}" if values else "-"
    else:
        label = f"{len(reached)}/{len(values)} seeds"
    return {
        "rounds_to_threshold": values,
        "rounds_reached": len(reached),
        "rounds_median": float(np.median(reached)) if every else None,
        "rounds_label": label,
    }


def analyze_table2(outputs: Outputs, experiment: str = "table2") -> Summary:
    """The Table II summary of ``outputs`` (see the module docstring)."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    params = meta.get("analysis", {})
    threshold = float(params.get("threshold-kpa", 0.10))
    reference = str(params.get("energy-reference", "local"))
    against = str(params.get("wilcoxon-against", "current-tl"))
    jobs = by_method_seed(rows)
    order = [m for m in dict.fromkeys(r["method"] for r in meta["rows"]) if m in jobs]
    federated = next((j for j in jobs.get("hierfedcea", {}).values()), rows[0].job)
    summary.setup = setup_of(federated)
    t_rounds = summary.setup["rounds_T"]
    per: dict[str, dict[int, dict[str, Any]]] = {
        m: {s: method_metrics(j, threshold) for s, j in seeds.items()} for m, seeds in jobs.items()
    }
    table = []
    for method in order:
        seeds = per[method]
        row: dict[str, Any] = {"method": method, "seeds": sorted(seeds)}
        for metric in (*METRICS, "worst_rmse_vpd_kpa", "median_rmse_vpd_kpa", "epsilon_joint_rdp"):
            row.update(ci_fields(metric, [seeds[s][metric] for s in sorted(seeds)]))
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
            gains = [seeds[s]["rounds_to_90pct_gain"] for s in sorted(seeds)]
            row["rounds_to_90pct_gain"] = gains
            row.update(ci_fields("rounds_to_90pct_gain", [g for g in gains if g is not None]))
        else:
            row.update(_rounds_cell([], t_rounds))
        if against in jobs and method != against:
            a, b = paired_facility_values(jobs[method], jobs[against], "rmse_vpd_kpa")
            row.update(wilcoxon_fields(f"wilcoxon_vs_{against}", a, b))
        table.append(row)
    summary.tables["main"] = table
    summary.facts = _facts(table, jobs, against)
    summary.facts["threshold_kpa"] = threshold
    summary.facts["rounds_T"] = t_rounds
    summary.series["convergence"] = _curves(jobs, order)
    for by_seed in jobs.values():
        for job in by_seed.values():
            job.drop_rounds()
    return summary


def _facts(
    table: list[dict[str, Any]], jobs: dict[str, dict[int, JobOutput]], against: str
) -> dict[str, Any]:
    by = {r["method"]: r for r in table}
    facts: dict[str, Any] = {"methods": by}
    if "hierfedcea" in jobs:
        versus = {}
        for method in jobs:
            if method == "hierfedcea":
                continue
            a, b = paired_facility_values(jobs["hierfedcea"], jobs[method], "rmse_vpd_kpa")
            versus[method] = wilcoxon_fields("wilcoxon", a, b)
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
