"""Cold start: how many days a newcomer needs to reach 85 % of fleet-average performance.

Definitions (the paper does not give them; these are ours):

* a round is one day of operation (``coldstart.days-per-round``); the newcomer (facility
  ``coldstart.facility``) joins at round J and, at round r >= J, has been a member for
  ``(r - J) * days_per_round`` days — the x axis;
* at every round each facility evaluates, in closed loop over the same 6-hour window
  (``eval.round-hours`` from ``eval.round-start-day``, same weather and sensor noise every
  round), the model it *received*;
* **performance** of a facility in a round = ``RMSE_oracle / RMSE``, where ``RMSE_oracle``
  is that facility's RMSE of VPD with its own oracle gains (the labels the model learns,
  :func:`hierfedcea.sim.oracle_policy`) over the same window.  1 means "tracks as well as the
  ideal tuning of this facility"; normalising by the oracle removes how hard the facility's
  climate, crop and equipment are, which would otherwise decide the comparison;
* **fleet-average performance** = mean performance of the other (established) facilities of
  the same method in the same round;
* **days to 85 %** = the first day on which the newcomer's performance is at least 0.85 x
  the fleet average; None (shown "> D", D the last day observed) if it never is.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from hierfedcea.clients.facility import evaluate_policy, facility_of
from hierfedcea.config import RunConfig
from hierfedcea.experiments.analysis.common import (
    Summary,
    begin,
    by_method_seed,
    ci_fields,
)
from hierfedcea.experiments.collect import JobOutput, Outputs
from hierfedcea.experiments.stats import days_to_fraction
from hierfedcea.sim import oracle_policy

__all__ = ["analyze_coldstart", "newcomer_curve", "oracle_rmse"]


@lru_cache(maxsize=4096)
def _oracle_rmse(cfg: RunConfig, index: int) -> float:
    policy = oracle_policy(facility_of(cfg, index))
    metrics = evaluate_policy(
        cfg,
        index,
        policy,
        days=cfg.eval.round_hours / 24.0,
        start_day=cfg.eval.round_start_day,
        final=False,
    )
    return float(metrics["rmse_vpd_kpa"])


def oracle_rmse(job: JobOutput) -> dict[str, float]:
    """Each facility's RMSE of VPD with its oracle gains over the per-round window."""
    cfg = job.config
    base = RunConfig(seed=cfg.seed, fleet=cfg.fleet, eval=cfg.eval)  # what the window depends on
    return {fid: _oracle_rmse(base, i) for i, fid in enumerate(job.facility_ids)}


def newcomer_curve(job: JobOutput) -> dict[str, list[float]]:
    """Days since joining, the newcomer's performance and the fleet average, per round."""
    cfg = job.config
    cs = cfg.coldstart
    newcomer = job.facility_ids[cs.facility]
    oracle = oracle_rmse(job)
    days, mine, fleet, raw_new, raw_fleet = [], [], [], [], []
    for record in job.rounds():
        if int(record["round"]) < cs.join_round:
            continue
        facs = record.get("facilities", {})
        own = facs.get(newcomer, {}).get("eval.rmse_vpd_kpa")
        others = {
            fid: m["eval.rmse_vpd_kpa"]
            for fid, m in facs.items()
            if fid != newcomer and m.get("eval.rmse_vpd_kpa") is not None
        }
        if own is None or not others:
            continue
        days.append((int(record["round"]) - cs.join_round) * cs.days_per_round)
        mine.append(oracle[newcomer] / float(own))
        fleet.append(float(np.mean([oracle[f] / float(v) for f, v in others.items()])))
        raw_new.append(float(own))
        raw_fleet.append(float(np.mean(list(others.values()))))
    return {
        "days": days,
        "performance": mine,
        "fleet_performance": fleet,
        "rmse": raw_new,
        "fleet_rmse": raw_fleet,
    }


def analyze_coldstart(outputs: Outputs, experiment: str = "coldstart") -> Summary:
    """Days to the fraction of fleet-average performance, per method (see the module docstring)."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    fraction = float(meta.get("analysis", {}).get("fraction", 0.85))
    cs = rows[0].job.config.coldstart
    summary.setup.update(
        {
            "newcomer_index": cs.facility,
            "join_round": cs.join_round,
            "days_per_round": cs.days_per_round,
        }
    )
    jobs = by_method_seed(rows)
    table = []
    series: dict[str, Any] = {}
    for method in dict.fromkeys(r["method"] for r in meta["rows"]):
        seeds = jobs.get(method, {})
        per_seed: list[float | None] = []
        curves = []
        last_day = 0.0
        newcomers = []
        for s in sorted(seeds):
            curve = newcomer_curve(seeds[s])
            curves.append(curve)
            newcomers.append(
                f"{seeds[s].facility_ids[cs.facility]} "
                f"({facility_of(seeds[s].config, cs.facility).crop})"
            )
            last_day = max([last_day, *curve["days"]])
            per_seed.append(
                days_to_fraction(
                    curve["days"], curve["performance"], curve["fleet_performance"], fraction
                )
            )
            seeds[s].drop_rounds()
        reached = [d for d in per_seed if d is not None]
        row: dict[str, Any] = {
            "method": method,
            "seeds": sorted(seeds),
            "newcomers": newcomers,
            "days_to_fraction": per_seed,
            "reached": len(reached),
            "last_day_observed": last_day,
            "days_median": float(np.median(reached)) if len(reached) == len(per_seed) else None,
            "days_label": (
                f"{np.median(reached):g}"
                if reached and len(reached) == len(per_seed)
                else (f"> {last_day:g}" if not reached else f"{len(reached)}/{len(per_seed)} seeds")
            ),
        }
        row.update(ci_fields("days", reached if len(reached) == len(per_seed) else []))
        first = [c["performance"][0] / c["fleet_performance"][0] for c in curves if c["days"]]
        row.update(ci_fields("day0_relative_performance", first))
        table.append(row)
        if curves:
            n = min(len(c["days"]) for c in curves)
            series[method] = {
                "x": curves[0]["days"][:n],
                "relative": [
                    float(
                        np.mean([c["performance"][i] / c["fleet_performance"][i] for c in curves])
                    )
                    for i in range(n)
                ],
                "rmse": [float(np.mean([c["rmse"][i] for c in curves])) for i in range(n)],
                "fleet_rmse": [
                    float(np.mean([c["fleet_rmse"][i] for c in curves])) for i in range(n)
                ],
            }
    summary.tables["main"] = table
    summary.series["relative_performance"] = series
    summary.facts = {"fraction": fraction, "methods": {r["method"]: r for r in table}}
    return summary
