"""The claims of the sweeps, cold start, communication, Byzantine and ablation experiments.

Verdict rules as in :mod:`hierfedcea.experiments.report.claims`; each function says its own
tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from hierfedcea.experiments.report.claims import (
    DIFFERS,
    NO_DIFFERENCE,
    NOT_REPRODUCED,
    REPRODUCED,
    Claim,
    Paper,
    Summaries,
    _ok,
    paired,
)
from hierfedcea.experiments.report.format import ci, num, pct, pvalue
from hierfedcea.experiments.stats import HIGHER, LOWER

__all__ = ["MORE_CHECKS"]


def _heterogeneity(s: Summaries, paper: Paper) -> list[Claim]:
    deg = s.get("heterogeneity", {}).get("facts", {}).get("degradation", {})
    ref = paper["heterogeneity"]
    out = []
    for method, claimed in ref["degradation_pct_text"].items():
        row = deg.get(method)
        if row is None:
            continue
        mean, half = row["degradation_pct_mean"], row["degradation_pct_ci95"]
        tol = max(half if _ok(half) else 0.0, 10.0)
        if not _ok(mean):
            verdict, why = NOT_REPRODUCED, "no value"
        elif abs(mean - claimed) <= tol:
            verdict, why = REPRODUCED, "within max(95 % CI, 10 points) of the paper"
        else:
            verdict, why = DIFFERS, "outside max(95 % CI, 10 points) of the paper"
        out.append(
            Claim(
                f"heterogeneity-{method}",
                "heterogeneity",
                f"{method}'s RMSE_VPD grows by {claimed} % from IID to Full heterogeneity",
                ref["cite"],
                f"+{claimed} %",
                pct(mean) + (f" ± {half:.1f}" if _ok(half) else ""),
                verdict,
                why,
            )
        )
    h, f = deg.get("hierfedcea"), deg.get("fedavg")
    if h is not None and f is not None:
        hm, fm = h["degradation_pct_mean"], f["degradation_pct_mean"]
        direction, text = paired(f, "hierfedcea_minus", 1, " points")
        if direction == NO_DIFFERENCE:
            verdict = NO_DIFFERENCE
            why = f"the interval of the paired difference spans zero ({text})"
        elif direction == LOWER:
            verdict, why = REPRODUCED, f"HierFedCEA degrades less ({text})"
        else:
            verdict, why = NOT_REPRODUCED, f"HierFedCEA degrades more ({text})"
        out.append(
            Claim(
                "heterogeneity-graceful",
                "heterogeneity",
                "HierFedCEA degrades more gracefully than FedAvg under heterogeneity",
                ref["cite"],
                "+12 % vs +47 %",
                f"{pct(hm)} vs {pct(fm)}; difference per seed {text}",
                verdict,
                why,
            )
        )
    return out


def _clip_text(row: dict[str, Any]) -> str:
    if "delta_vs_clip_pct_mean" not in row:
        return ""
    _, text = paired(row, "delta_vs_clip_pct", 1, " %")
    return f"; against clip-only {text}"


def _privacy(s: Summaries, paper: Paper) -> list[Claim]:
    rows = s.get("privacy", {}).get("facts", {}).get("rows", {})
    ref = paper["privacy"]
    by_eps = {
        r["target_epsilon_joint"]: r
        for r in rows.values()
        if r["method"] == "hierfedcea" and not r.get("clip_only")
    }
    out = []
    r4, r2 = by_eps.get(4.0), by_eps.get(2.0)
    if r4 is not None and "delta_vs_inf_pct_mean" in r4:
        mean, half = r4["delta_vs_inf_pct_mean"], r4["delta_vs_inf_pct_ci95"]
        direction, text = paired(r4, "delta_vs_inf_pct", 1, " %")
        claimed = ref["eps4_delta_pct"]
        close = _ok(mean) and abs(mean - claimed) <= max(half if _ok(half) else 0.0, 2.0)
        if direction == NO_DIFFERENCE:
            verdict, why = NO_DIFFERENCE, f"the interval spans zero ({text})"
        elif direction == LOWER:
            verdict = NOT_REPRODUCED
            why = "DP lowers RMSE: the opposite of a cost (the clip-only control says why)"
        elif close:
            verdict, why = REPRODUCED, "a cost within max(95 % CI, 2 points) of the paper's"
        else:
            verdict, why = DIFFERS, "a cost outside max(95 % CI, 2 points) of the paper's"
        out.append(
            Claim(
                "privacy-eps4",
                "privacy",
                "At epsilon = 4 RMSE_VPD rises by 0.003 kPa (4.4 %) over no privacy",
                ref["cite"],
                f"+{ref['eps4_delta_kpa']} kPa (+{claimed} %)",
                f"{num(r4['delta_vs_inf_kpa_mean'], 4)} kPa; per seed {text}"
                f"{_clip_text(r4)}; Wilcoxon p = {pvalue(r4.get('wilcoxon_vs_inf_p'))}",
                verdict,
                "epsilon is the joint guarantee; " + why,
            )
        )
        if direction == NO_DIFFERENCE:
            verdict, why = NO_DIFFERENCE, f"the interval spans zero ({text})"
        elif _ok(mean) and abs(mean) < 1.0:
            verdict, why = REPRODUCED, "a measured change below 1 %"
        else:
            verdict, why = NOT_REPRODUCED, "a measured change of 1 % or more in closed-loop RMSE"
        out.append(
            Claim(
                "privacy-free",
                "privacy",
                "Privacy is essentially free (excess risk < 0.15 % at epsilon = 4)",
                "Section IV-D, eq. (7); contribution 2",
                "< 0.15 % excess risk",
                f"{text} RMSE_VPD at joint epsilon 4{_clip_text(r4)}",
                verdict,
                why,
            )
        )
    if r2 is not None and "delta_vs_inf_pct_mean" in r2:
        mean = r2["delta_vs_inf_pct_mean"]
        direction, text = paired(r2, "delta_vs_inf_pct", 1, " %")
        high = r2.get("delta_vs_inf_pct_high", math.nan)
        bound = ref["eps2_max_delta_pct"]
        if direction == NO_DIFFERENCE:
            verdict, why = NO_DIFFERENCE, f"the interval spans zero ({text})"
        elif _ok(high) and high < bound:
            verdict, why = REPRODUCED, f"the interval lies below {bound:g} %"
        else:
            verdict, why = NOT_REPRODUCED, f"the interval reaches {bound:g} % or more"
        out.append(
            Claim(
                "privacy-eps2",
                "privacy",
                "At epsilon = 2 the degradation stays below 8 %",
                ref["cite"],
                "< 8 %",
                f"{text}{_clip_text(r2)}",
                verdict,
                "joint epsilon, paired by seed; " + why,
            )
        )
    return out


def _days_cell(label: str) -> str:
    """``"12 days"``, ``"> 59 days"``, or ``"reached in 2/3 seeds"`` (no median then)."""
    return f"reached in {label}" if "seeds" in label else f"{label} days"


def _coldstart(s: Summaries, paper: Paper) -> list[Claim]:
    methods = s.get("coldstart", {}).get("facts", {}).get("methods", {})
    ref = paper["coldstart"]
    out = []
    for method, days in ref["days"].items():
        row = methods.get(method)
        if row is None:
            continue
        median, last = row.get("days_median"), row.get("last_day_observed", 0.0)
        lower_bound = method == "local" and ref.get("local_is_lower_bound")
        seen = [float(d) for d in row.get("days_to_fraction", []) if d is not None]
        if lower_bound:
            if seen and min(seen) < days:
                verdict, why = (
                    NOT_REPRODUCED,
                    (f"reached in {min(seen):g} days in some seed, sooner than the paper's bound"),
                )
            elif median is None and last >= days:
                verdict, why = REPRODUCED, f"not reached within {last:g} days"
            elif median is not None and median >= days:
                verdict, why = REPRODUCED, "at least the paper's bound"
            elif median is None:
                verdict, why = DIFFERS, f"not reached, but only {last:g} days were observed"
            else:
                verdict, why = NOT_REPRODUCED, "reached sooner than the paper's bound"
        elif median is None:
            verdict, why = NOT_REPRODUCED, "not reached in every seed"
        elif abs(median - days) <= max(3.0, 0.25 * days):
            verdict, why = REPRODUCED, "within max(3 days, 25 %)"
        else:
            verdict, why = DIFFERS, "outside max(3 days, 25 %)"
        out.append(
            Claim(
                f"coldstart-{method}",
                "coldstart",
                f"A newcomer under {method} reaches 85 % of fleet-average performance in "
                f"{days}{'+' if lower_bound else ''} days",
                ref["cite"],
                f"{days}{'+' if lower_bound else ''} days",
                _days_cell(str(row.get("days_label"))),
                verdict,
                why,
            )
        )
    return out


def _communication(s: Summaries, paper: Paper) -> list[Claim]:
    methods = s.get("communication", {}).get("facts", {}).get("methods", {})
    ref = paper["communication"]
    h = methods.get("hierfedcea")
    if h is None:
        return []
    out = [
        Claim(
            "payload-per-round",
            "communication",
            "Each round moves 35 float32 values per facility: 140 B up + 140 B down",
            ref["cite"],
            "140 B + 140 B",
            f"{h['payload_bytes_up']} B + {h['payload_bytes_down']} B payload",
            REPRODUCED if h["payload_bytes_up"] == ref["bytes_up"] else DIFFERS,
            "the shared tiers of the paper's tier map",
        ),
        Claim(
            "total-840kb",
            "communication",
            "Total communication for K = 30, T = 100 is 840 KB (under 1 MB)",
            ref["cite"],
            f"{ref['total_bytes'] / 1e3:.0f} KB",
            f"payload {h['payload_total_bytes'] / 1e3:.0f} KB; Flower's serialized messages "
            f"{h['flower_total_bytes'] / 1e6:.2f} MB",
            REPRODUCED if h["flower_total_bytes"] <= ref["bound_bytes"] else DIFFERS,
            "the payload matches; what Flower sends carries record keys, array headers and "
            f"metadata: {h['flower_bytes_up_mean'] / h['payload_bytes_up']:.0f}x the payload up",
        ),
    ]
    return out


#: The methods HierFedCEA's trust weighting is judged against, and its own baseline.
_BYZANTINE_AGAINST = ("fedavg", "hierfedcea-no-trust")


def _byzantine_claim(versus: list[dict[str, Any]], cluster: bool, paper: Paper) -> Claim | None:
    worst: dict[tuple[str, str], float] = {}
    for v in versus:
        key = (str(v["attack"]), str(v["tiers"]))
        worst[key] = max(worst.get(key, 0.0), float(v["fraction"]))
    chosen = [
        v
        for v in versus
        if v["method"] == "hierfedcea"
        and v["against"] in _BYZANTINE_AGAINST
        and (v["tiers"] == "cluster") == cluster
        and float(v["fraction"]) == worst[(str(v["attack"]), str(v["tiers"]))]
    ]
    if not chosen:
        return None
    verdicts, lines = [], []
    for v in sorted(chosen, key=lambda v: (str(v["attack"]), str(v["tiers"]), str(v["against"]))):
        direction, text = paired(v, "change_diff_pct", 1, " points")
        verdicts.append(direction)
        lines.append(
            f"{v['attack']} ({v['tiers']}, {float(v['fraction']):.0%}) vs {v['against']}: {text}"
        )
    if all(d == LOWER for d in verdicts):
        verdict, why = REPRODUCED, "HierFedCEA degrades less in every comparison"
    elif any(d == HIGHER for d in verdicts):
        verdict = NOT_REPRODUCED
        why = f"HierFedCEA degrades more in {verdicts.count(HIGHER)}/{len(verdicts)} comparisons"
    elif all(d == NO_DIFFERENCE for d in verdicts):
        verdict, why = NO_DIFFERENCE, "every interval spans zero"
    else:
        verdict = DIFFERS
        why = (
            f"less degradation in {verdicts.count(LOWER)}/{len(verdicts)} comparisons, "
            "no difference measured in the others"
        )
    where = "the cluster tier only" if cluster else "the shared tiers"
    return Claim(
        "byzantine-trust-cluster" if cluster else "byzantine-trust",
        "byzantine",
        f"Trust weighting makes HierFedCEA robust to Byzantine facilities (attacks on {where})",
        paper["byzantine"]["cite"],
        "asserted, not shown",
        "difference of the honest facilities' RMSE change vs clean, per seed: " + "; ".join(lines),
        verdict,
        why,
    )


def _byzantine(s: Summaries, paper: Paper) -> list[Claim]:
    versus = s.get("byzantine", {}).get("facts", {}).get("versus", [])
    out = [_byzantine_claim(versus, cluster, paper) for cluster in (False, True)]
    return [c for c in out if c is not None]


def _ablations(s: Summaries, paper: Paper) -> list[Claim]:
    facts = s.get("ablations", {}).get("facts", {})
    methods, full = facts.get("methods", {}), facts.get("full", "hierfedcea")
    flat = methods.get("flat-tiers")
    if flat is None or full not in methods:
        return []
    direction, text = paired(flat, "vs_full_kpa")
    if direction == NO_DIFFERENCE:
        verdict, why = NO_DIFFERENCE, f"the interval spans zero ({text})"
    elif direction == HIGHER:
        verdict, why = REPRODUCED, "flat tiers are worse"
    else:
        verdict, why = NOT_REPRODUCED, "flat tiers are better"
    return [
        Claim(
            "decomposition-helps",
            "ablations",
            "The physics-informed tier split beats flat aggregation (better final control)",
            paper["ablations"]["cite"],
            "asserted, not shown",
            f"flat tiers {ci(flat['rmse_vpd_kpa_mean'], flat['rmse_vpd_kpa_ci95'])} vs "
            f"{ci(methods[full]['rmse_vpd_kpa_mean'], methods[full]['rmse_vpd_kpa_ci95'])} kPa; "
            f"paired difference {text}; Wilcoxon p = "
            f"{pvalue(flat.get(f'wilcoxon_vs_{full}_p', math.nan))}",
            verdict,
            why,
        )
    ]


#: The checks of this module, by experiment.
MORE_CHECKS: dict[str, Callable[[Summaries, Paper], list[Claim]]] = {
    "heterogeneity": _heterogeneity,
    "privacy": _privacy,
    "coldstart": _coldstart,
    "communication": _communication,
    "byzantine": _byzantine,
    "ablations": _ablations,
}
