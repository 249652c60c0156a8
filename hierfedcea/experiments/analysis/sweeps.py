"""Sweeps over one setting: heterogeneity (Fig. 2) and privacy budget (privacy-utility).

Heterogeneity
    Final fleet-mean RMSE of VPD of each method at each heterogeneity level (the fleet itself
    changes with the level: ``iid`` is one crop, one climate zone, one equipment profile).
    Degradation = ``100 (RMSE_full / RMSE_iid - 1)`` per seed, then mean and 95 % CI; each
    method's degradation against HierFedCEA's, paired by seed (the claim "degrades more
    gracefully" is that difference).
Privacy
    Final fleet-mean RMSE of VPD at each joint epsilon target, and the epsilons the
    facilities actually spent (their ledgers' joint RDP and PLD epsilon at delta, mean over
    facilities).  Utility cost = ``RMSE_eps - RMSE_inf`` per seed (same fleet, weather and
    initial model), in kPa and as % of ``RMSE_inf``; Wilcoxon of per-facility RMSE against
    epsilon = inf, paired by (seed, facility).  The clip-only control (variant
    ``clip-variant``, default ``clip-only``: the same per-example clipping and sampling, no
    noise) is the reference of the noise's own cost at each epsilon: ``RMSE_eps -
    RMSE_clip`` per seed; the total cost against epsilon = inf is that plus clipping's.
    Every difference is paired by seed with its 95 % t interval and verdict.
"""

from __future__ import annotations

import math
from typing import Any

from hierfedcea.experiments.analysis.common import (
    Summary,
    begin,
    by_method_seed,
    ci_fields,
    paired_facility_values,
    paired_fields,
    wilcoxon_fields,
)
from hierfedcea.experiments.collect import Outputs

__all__ = ["analyze_heterogeneity", "analyze_privacy", "epsilon_of_variant", "utility_rows"]

_LEVEL_KEY = "fleet.heterogeneity"


def analyze_heterogeneity(outputs: Outputs, experiment: str = "heterogeneity") -> Summary:
    """RMSE by method and heterogeneity level, and each method's IID -> Full degradation."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    cells = by_method_seed(rows, key=lambda r: (r.method, str(r.axes[_LEVEL_KEY])))
    methods = list(dict.fromkeys(r["method"] for r in meta["rows"]))
    levels = list(dict.fromkeys(str(r["axes"][_LEVEL_KEY]) for r in meta["rows"]))
    table = []
    series: dict[str, Any] = {}
    degradation: dict[str, Any] = {}
    per_seed: dict[str, dict[int, float]] = {}
    for method in methods:
        ys = []
        for level in levels:
            seeds = cells.get((method, level), {})
            values = [seeds[s].fleet_mean("rmse_vpd_kpa") for s in sorted(seeds)]
            row = {"method": method, "heterogeneity": level, "seeds": sorted(seeds)}
            row.update(ci_fields("rmse_vpd_kpa", values))
            row.update(
                ci_fields(
                    "worst_rmse_vpd_kpa",
                    [seeds[s].fleet_max("rmse_vpd_kpa") for s in sorted(seeds)],
                )
            )
            table.append(row)
            ys.append(row["rmse_vpd_kpa_mean"])
        series[method] = {"x": levels, "y": ys}
        lo, hi = cells.get((method, levels[0]), {}), cells.get((method, levels[-1]), {})
        ratios = {
            s: 100.0 * (hi[s].fleet_mean("rmse_vpd_kpa") / lo[s].fleet_mean("rmse_vpd_kpa") - 1.0)
            for s in sorted(set(lo) & set(hi))
        }
        per_seed[method] = ratios
        degradation[method] = ci_fields("degradation_pct", list(ratios.values())) | {
            "from": levels[0],
            "to": levels[-1],
        }
    if "hierfedcea" in per_seed:
        for method, ratios in per_seed.items():
            if method != "hierfedcea":
                degradation[method].update(
                    paired_fields("hierfedcea_minus", per_seed["hierfedcea"], ratios)
                )
    summary.tables["main"] = table
    summary.tables["degradation"] = [{"method": m, **d} for m, d in degradation.items()]
    summary.series["rmse_by_level"] = series
    summary.facts = {"degradation": degradation, "levels": levels}
    return summary


def epsilon_of_variant(overrides: dict[str, Any]) -> float:
    """The joint epsilon target a privacy variant sets (inf for ``privacy.mode = none``).

    In the summaries (JSON has no infinity) epsilon = inf is written as ``None`` with
    ``"no_dp": true``.
    """
    if overrides.get("privacy.mode") == "none":
        return math.inf
    return float(overrides["privacy.target-epsilon-joint"])


def analyze_privacy(outputs: Outputs, experiment: str = "privacy") -> Summary:
    """RMSE and spent epsilon at each joint epsilon target; the costs vs inf and vs clip-only."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    clip = str(meta.get("analysis", {}).get("clip-variant", "clip-only"))
    cells = by_method_seed(rows, key=lambda r: (r.method, r.variant))
    targets = {
        r.variant: math.inf
        if r.variant == clip
        else epsilon_of_variant(outputs.manifest["jobs"][r.job.name]["overrides"])
        for r in rows
    }
    table = []
    series: dict[str, Any] = {}
    for method in dict.fromkeys(r["method"] for r in meta["rows"]):
        variants = sorted(
            {v for m, v in cells if m == method}, key=lambda v: (targets[v], v == clip)
        )
        inf = next((v for v in variants if math.isinf(targets[v]) and v != clip), None)
        ref_clip = clip if clip in variants else None
        xs, ys = [], []
        for variant in variants:
            seeds = cells[(method, variant)]
            rmse = {s: seeds[s].fleet_mean("rmse_vpd_kpa") for s in sorted(seeds)}
            is_clip = variant == clip
            row: dict[str, Any] = {
                "method": method,
                "variant": variant,
                "target_epsilon_joint": None if is_clip else targets[variant],
                "no_dp": math.isinf(targets[variant]) and not is_clip,
                "clip_only": is_clip,
                "seeds": sorted(seeds),
            }
            row.update(ci_fields("rmse_vpd_kpa", list(rmse.values())))
            for acc in ("rdp", "pld"):
                spent = [seeds[s].fleet_mean(f"privacy.epsilon-joint-{acc}") for s in sorted(seeds)]
                row.update(ci_fields(f"epsilon_joint_{acc}", spent))
            for tier in ("global", "cluster", "local"):
                spent = [seeds[s].fleet_mean(f"privacy.epsilon-{tier}-rdp") for s in sorted(seeds)]
                row.update(ci_fields(f"epsilon_{tier}_rdp", spent))
            for name, reference in (("inf", inf), ("clip", ref_clip)):
                if reference is None:
                    continue
                ref = cells[(method, reference)]
                base = {s: ref[s].fleet_mean("rmse_vpd_kpa") for s in ref}
                row.update(paired_fields(f"delta_vs_{name}_kpa", rmse, base))
                row.update(paired_fields(f"delta_vs_{name}_pct", rmse, base, pct=True))
                if variant != reference:
                    a, b = paired_facility_values(seeds, ref, "rmse_vpd_kpa")
                    row.update(wilcoxon_fields(f"wilcoxon_vs_{name}", a, b))
            table.append(row)
            if not is_clip:
                xs.append(targets[variant])
                ys.append(row["rmse_vpd_kpa_mean"])
        series[method] = {"x": xs, "y": ys}
    summary.tables["main"] = table
    summary.tables["utility"] = utility_rows(table)
    summary.series["rmse_by_epsilon"] = series
    summary.facts = {
        "rows": {f"{r['method']}:{r['variant']}": r for r in table},
        "clip_variant": clip,
    }
    return summary


def utility_rows(table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The privacy report's utility column: RMSE of VPD against epsilon = inf, per target.

    One row per method and joint epsilon target (``None`` with ``no_dp`` for epsilon = inf,
    ``None`` with ``clip_only`` for the clip-only control): the spent joint epsilon (RDP,
    PLD), the final fleet-mean RMSE of VPD (kPa, mean and 95 % CI over seeds) and its change
    against no DP and against clip-only (kPa and %), read by
    ``python -m hierfedcea.privacy.report --utility <summary>/privacy.json``.
    """
    keys = {
        "epsilon_joint_rdp": "epsilon_joint_rdp_mean",
        "epsilon_joint_pld": "epsilon_joint_pld_mean",
        "rmse_vpd_kpa": "rmse_vpd_kpa_mean",
        "rmse_vpd_kpa_ci95": "rmse_vpd_kpa_ci95",
        "delta_vs_inf_kpa": "delta_vs_inf_kpa_mean",
        "delta_vs_inf_pct": "delta_vs_inf_pct_mean",
        "wilcoxon_vs_inf_p": "wilcoxon_vs_inf_p",
        "delta_vs_clip_kpa": "delta_vs_clip_kpa_mean",
        "delta_vs_clip_pct": "delta_vs_clip_pct_mean",
    }
    return [
        {
            "method": r["method"],
            "target_epsilon_joint": None if r["no_dp"] else r["target_epsilon_joint"],
            "no_dp": r["no_dp"],
            "clip_only": r.get("clip_only", False),
            "seeds": len(r["seeds"]),
            **{k: r.get(v) for k, v in keys.items()},
        }
        for r in table
    ]
