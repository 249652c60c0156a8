"""Communication cost, Byzantine robustness and the ablations of HierFedCEA.

Communication
    *Payload*: the float32 values a facility sends (and receives) per round, x 4 bytes — the
    method's shared parameters from its tier map (SCAFFOLD also moves a control variate of
    the same size each way).  *Flower bytes*: the serialized size of every message's
    content as Flower records it (``bytes_up`` / ``bytes_down`` of ``rounds.jsonl``,
    measured every ``engine.bytes-every`` rounds); mean, min and max over facilities and
    measured rounds.  Totals for K facilities and T rounds = (up + down) x K x T.
Byzantine
    Final fleet-mean RMSE of VPD over the *honest* facilities (attackers excluded), and its
    change against the same method without attack, paired by seed.  For HierFedCEA, the
    trust scores the server gave attackers and honest facilities (mean over rounds).  Each
    attack (kind, fraction, tiers attacked) compares every HierFedCEA method (with and
    without FLTrust's norm rescaling) with every other method on that change, paired by
    seed, with its 95 % t interval and verdict.
Ablations
    Each variant's final RMSE, worst facility and rounds to the threshold (absolute and
    relative to the round-0 model); its difference from full HierFedCEA paired by seed
    (t interval, verdict) and the Wilcoxon of per-facility RMSE paired by (seed, facility);
    for every HierFedCEA method the refinement's moves and flip-backs per run.
Refinement moves
    From the strategy's per-round report (``rounds.jsonl`` ``strategy.moves``: facility,
    source and target cluster of every reassignment): *moves* per run, and *flip-backs*, a
    move of a facility into a cluster it had left before in the same run.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from hierfedcea.experiments.analysis.common import (
    Summary,
    begin,
    by_method_seed,
    ci_fields,
    finite,
    paired_facility_values,
    paired_fields,
    wilcoxon_fields,
)
from hierfedcea.experiments.analysis.table2 import method_metrics
from hierfedcea.experiments.collect import JobOutput, Outputs
from hierfedcea.methods import tier_map_for
from hierfedcea.model import PIDMLP
from hierfedcea.tiers import SHARED_TIERS

__all__ = [
    "analyze_ablations",
    "analyze_byzantine",
    "analyze_communication",
    "payload_values",
    "refinement_moves",
]

_FLOAT32_BYTES = 4


def payload_values(job: JobOutput) -> int:
    """float32 values a facility sends per round (= what it receives) in ``job``'s method."""
    cfg = job.config
    tier_map = tier_map_for(cfg)
    sizes = {n: p.numel() for n, p in PIDMLP().named_parameters()}
    shared = sum(sizes[n] for t in SHARED_TIERS for n in tier_map.names(t))
    return shared * (2 if cfg.strategy.name == "scaffold" else 1)


def analyze_communication(outputs: Outputs, experiment: str = "communication") -> Summary:
    """Payload and Flower's bytes per facility per round; totals for the paper's K and T."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    params = meta.get("analysis", {})
    k_paper = int(params.get("paper-facilities", 30))
    t_paper = int(params.get("paper-rounds", 100))
    jobs = by_method_seed(rows)
    table = []
    for method in dict.fromkeys(r["method"] for r in meta["rows"]):
        seeds = jobs.get(method, {})
        if not seeds:
            continue
        up: list[float] = []
        down: list[float] = []
        for job in seeds.values():
            measured = job.bytes_per_round()
            up += measured["up"]
            down += measured["down"]
            job.drop_rounds()
        first = next(iter(seeds.values()))
        values = payload_values(first)
        cfg = first.config
        mean_up = float(np.mean(up)) if up else math.nan
        mean_down = float(np.mean(down)) if down else math.nan
        table.append(
            {
                "method": method,
                "payload_values": values,
                "payload_bytes_up": values * _FLOAT32_BYTES,
                "payload_bytes_down": values * _FLOAT32_BYTES,
                "flower_bytes_up_mean": mean_up,
                "flower_bytes_up_min": min(up) if up else math.nan,
                "flower_bytes_up_max": max(up) if up else math.nan,
                "flower_bytes_down_mean": mean_down,
                "flower_bytes_down_min": min(down) if down else math.nan,
                "flower_bytes_down_max": max(down) if down else math.nan,
                "measurements": len(up),
                "run_facilities": cfg.fleet.num_facilities,
                "run_rounds": cfg.num_server_rounds,
                "payload_total_bytes": 2 * values * _FLOAT32_BYTES * k_paper * t_paper,
                "flower_total_bytes": (mean_up + mean_down) * k_paper * t_paper,
                "total_facilities": k_paper,
                "total_rounds": t_paper,
            }
        )
    summary.tables["main"] = table
    summary.facts = {
        "methods": {r["method"]: r for r in table},
        "paper_total_bytes": float(params.get("paper-total-bytes", 840000)),
        "facilities": k_paper,
        "rounds": t_paper,
    }
    return summary


def _honest(job: JobOutput) -> list[str]:
    return [f for f in job.facility_ids if f not in job.attackers]


def _trust(job: JobOutput) -> dict[str, float]:
    """Mean trust score the server gave attackers and honest facilities over the rounds."""
    attackers: list[float] = []
    honest: list[float] = []
    for record in job.rounds():
        for outcome in record.get("strategy", {}).get("outcomes", []):
            score = outcome.get("trust_score")
            if score is None:
                continue
            (attackers if outcome["facility_id"] in job.attackers else honest).append(float(score))
    return {
        "trust_attackers": float(np.mean(attackers)) if attackers else math.nan,
        "trust_honest": float(np.mean(honest)) if honest else math.nan,
        "zero_trust_attackers_pct": (
            100.0 * float(np.mean([s == 0.0 for s in attackers])) if attackers else math.nan
        ),
    }


def _is_hierfedcea(job: JobOutput) -> bool:
    return job.config.strategy.name == "hierfedcea"


def analyze_byzantine(outputs: Outputs, experiment: str = "byzantine") -> Summary:
    """Honest facilities' RMSE under each attack and fraction, against no attack."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    cells = by_method_seed(rows, key=lambda r: (r.method, r.variant))
    methods = list(dict.fromkeys(r["method"] for r in meta["rows"]))
    variants = list(dict.fromkeys(r["variant"] for r in meta["rows"]))
    clean_name = str(meta.get("analysis", {}).get("clean-variant", "clean"))
    table = []
    series: dict[str, Any] = {}
    changes: dict[tuple[str, str], dict[int, float]] = {}
    for method in methods:
        clean = cells.get((method, clean_name), {})
        base = {s: j.fleet_mean("rmse_vpd_kpa", _honest(j)) for s, j in clean.items()}
        for variant in variants:
            seeds = cells.get((method, variant), {})
            if not seeds:
                continue
            first = next(iter(seeds.values()))
            cfg = first.config
            rmse = {s: j.fleet_mean("rmse_vpd_kpa", _honest(j)) for s, j in seeds.items()}
            row: dict[str, Any] = {
                "method": method,
                "variant": variant,
                "attack": cfg.attack.kind,
                "fraction": cfg.attack.fraction,
                "tiers": cfg.attack.tiers,
                "trust_normalize": cfg.strategy.trust_normalize and cfg.strategy.trust,
                "attackers": len(first.attackers),
                "seeds": sorted(seeds),
            }
            row.update(ci_fields("honest_rmse_vpd_kpa", list(rmse.values())))
            change = paired_fields("change_vs_clean_pct", rmse, base, pct=True)
            changes[(method, variant)] = {
                int(s): v for s, v in change.pop("change_vs_clean_pct_by_seed").items()
            }
            row.update(change)
            if _is_hierfedcea(first) and cfg.attack.kind != "none":
                trust = [_trust(j) for j in seeds.values()]
                for key in ("trust_attackers", "trust_honest", "zero_trust_attackers_pct"):
                    row[key] = float(np.mean(finite(t[key] for t in trust) or [math.nan]))
            for job in seeds.values():
                job.drop_rounds()
            table.append(row)
            label = f"{method}:{cfg.attack.kind}:{cfg.attack.tiers}"
            series.setdefault(label, {"x": [], "y": []})
            series[label]["x"].append(cfg.attack.fraction)
            series[label]["y"].append(row["honest_rmse_vpd_kpa_mean"])
    summary.tables["main"] = table
    summary.tables["versus"] = _versus(table, changes, cells)
    summary.series["honest_rmse"] = series
    summary.facts = {
        "rows": {f"{r['method']}:{r['variant']}": r for r in table},
        "versus": summary.tables["versus"],
    }
    return summary


def _versus(
    table: list[dict[str, Any]],
    changes: Mapping[tuple[str, str], dict[int, float]],
    cells: Mapping[tuple[str, str], dict[int, JobOutput]],
) -> list[dict[str, Any]]:
    """Every HierFedCEA method against every other method, per attack: change difference."""
    out = []
    for row in table:
        if row["attack"] == "none":
            continue
        subject = (row["method"], row["variant"])
        if not _is_hierfedcea(next(iter(cells[subject].values()))):
            continue
        for other in table:
            if other["variant"] != row["variant"] or other["method"] == row["method"]:
                continue
            entry = {
                "variant": row["variant"],
                "attack": row["attack"],
                "fraction": row["fraction"],
                "tiers": row["tiers"],
                "method": row["method"],
                "against": other["method"],
            }
            entry.update(
                paired_fields(
                    "change_diff_pct",
                    changes[subject],
                    changes[(other["method"], other["variant"])],
                )
            )
            out.append(entry)
    return out


def refinement_moves(records: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """Moves, flip-backs, facilities moved and refinements of one run's strategy reports.

    A *flip-back* is a move of a facility into a cluster it left earlier in the run
    (``records`` are ``rounds.jsonl`` records, in any order).
    """
    left: dict[str, set[str]] = {}
    moves = flips = refinements = 0
    for record in sorted(records, key=lambda r: int(r.get("round", 0))):
        report = record.get("strategy") or {}
        refinements += bool(report.get("refined"))
        for move in report.get("moves", []):
            facility, source, target = move["facility"], move["source"], move["target"]
            moves += 1
            flips += target in left.get(facility, set())
            left.setdefault(facility, set()).add(source)
    return {
        "moves": moves,
        "flip_backs": flips,
        "facilities_moved": len(left),
        "refinements": refinements,
    }


def analyze_ablations(outputs: Outputs, experiment: str = "ablations") -> Summary:
    """Each HierFedCEA ablation (and variant) against the full method."""
    meta, summary, rows = begin(outputs, experiment)
    if not rows:
        return summary
    params = meta.get("analysis", {})
    threshold = float(params.get("threshold-kpa", 0.10))
    relative = float(params.get("relative-threshold", 0.9))
    jobs = by_method_seed(rows)
    methods = list(dict.fromkeys(r["method"] for r in meta["rows"]))
    full = str(params.get("full", methods[0]))
    per_all = {
        m: {s: method_metrics(j, threshold, relative) for s, j in jobs[m].items()} for m in jobs
    }
    fleet = {m: {s: v["rmse_vpd_kpa"] for s, v in p.items()} for m, p in per_all.items()}
    table = []
    for method in methods:
        seeds = jobs.get(method, {})
        per = per_all.get(method, {})
        row: dict[str, Any] = {"method": method, "seeds": sorted(seeds)}
        for metric in ("rmse_vpd_kpa", "worst_rmse_vpd_kpa", "energy_kwh_m2_day"):
            row.update(ci_fields(metric, [per[s][metric] for s in sorted(per)]))
        row["rounds_to_threshold"] = [per[s]["rounds_to_threshold"] for s in sorted(per)]
        row["rounds_to_relative"] = [per[s]["rounds_to_relative"] for s in sorted(per)]
        row.update(
            ci_fields("round0_rmse_vpd_kpa", [per[s]["round0_rmse_vpd_kpa"] for s in sorted(per)])
        )
        if seeds and _is_hierfedcea(next(iter(seeds.values()))):
            counts = [refinement_moves(seeds[s].rounds()) for s in sorted(seeds)]
            for key in ("moves", "flip_backs", "facilities_moved", "refinements"):
                row[key] = [c[key] for c in counts]
                row.update(ci_fields(key, [float(c[key]) for c in counts]))
        if method != full and full in jobs:
            a, b = paired_facility_values(seeds, jobs[full], "rmse_vpd_kpa")
            row.update(wilcoxon_fields(f"wilcoxon_vs_{full}", a, b))
            row.update(paired_fields("vs_full_kpa", fleet[method], fleet[full]))
            row.update(paired_fields("change_vs_full_pct", fleet[method], fleet[full], pct=True))
        for job in seeds.values():
            job.drop_rounds()
        table.append(row)
    summary.tables["main"] = table
    summary.facts = {
        "full": full,
        "threshold_kpa": threshold,
        "relative_threshold": relative,
        "methods": {r["method"]: r for r in table},
    }
    return summary
