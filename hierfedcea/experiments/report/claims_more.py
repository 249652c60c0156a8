"""The claims of the sweeps, cold start, communication, Byzantine and ablation experiments.

Verdict rules as in :mod:`hierfedcea.experiments.report.claims`; each function says its own
tolerance.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from hierfedcea.experiments.report.claims import (
    ALPHA,
    DIFFERS,
    NOT_REPRODUCED,
    REPRODUCED,
    Claim,
    Paper,
    Summaries,
    _ok,
)
from hierfedcea.experiments.report.format import ci, num, pct, pvalue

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
        hh = h["degradation_pct_ci95"] if _ok(h["degradation_pct_ci95"]) else 0.0
        fh = f["degradation_pct_ci95"] if _ok(f["degradation_pct_ci95"]) else 0.0
        if not (_ok(hm) and _ok(fm)):
            verdict, why = NOT_REPRODUCED, "no value"
        elif hm + hh < fm - fh:
            verdict, why = REPRODUCED, "HierFedCEA's interval lies below FedAvg's"
        elif hm < fm:
            verdict, why = DIFFERS, "smaller on average, intervals overlap"
        else:
            verdict, why = NOT_REPRODUCED, "HierFedCEA degrades as much or more"
        out.append(
            Claim(
                "heterogeneity-graceful",
                "heterogeneity",
                "HierFedCEA degrades more gracefully than FedAvg under heterogeneity",
                ref["cite"],
                "+12 % vs +47 %",
                f"{pct(hm)} vs {pct(fm)}",
                verdict,
                why,
            )
        )
    return out


def _privacy(s: Summaries, paper: Paper) -> list[Claim]:
    rows = s.get("privacy", {}).get("facts", {}).get("rows", {})
    ref = paper["privacy"]
    by_eps = {r["target_epsilon_joint"]: r for r in rows.values() if r["method"] == "hierfedcea"}
    out = []
    r4, r2 = by_eps.get(4.0), by_eps.get(2.0)
    if r4 is not None and "delta_vs_inf_pct_mean" in r4:
        mean, half = r4["delta_vs_inf_pct_mean"], r4["delta_vs_inf_pct_ci95"]
        p = r4.get("wilcoxon_vs_inf_p", math.nan)
        claimed = ref["eps4_delta_pct"]
        close = _ok(mean) and abs(mean - claimed) <= max(half if _ok(half) else 0.0, 2.0)
        out.append(
            Claim(
                "privacy-eps4",
                "privacy",
                "At epsilon = 4 RMSE_VPD rises by 0.003 kPa (4.4 %) over no privacy",
                ref["cite"],
                f"+{ref['eps4_delta_kpa']} kPa (+{claimed} %)",
                f"{num(r4['delta_vs_inf_kpa_mean'], 4)} kPa ({pct(mean)}), "
                f"Wilcoxon p = {pvalue(p)}",
                REPRODUCED if close else DIFFERS,
                "epsilon is the joint guarantee; within max(95 % CI, 2 points)"
                if close
                else "epsilon is the joint guarantee; outside max(95 % CI, 2 points)",
            )
        )
        free = _ok(mean) and (not _ok(p) or p >= ALPHA or abs(mean) < 1.0)
        out.append(
            Claim(
                "privacy-free",
                "privacy",
                "Privacy is essentially free (excess risk < 0.15 % at epsilon = 4)",
                "Section IV-D, eq. (7); contribution 2",
                "< 0.15 % excess risk",
                f"{pct(mean)} RMSE_VPD at joint epsilon 4",
                REPRODUCED if free else NOT_REPRODUCED,
                "no significant or < 1 % change"
                if free
                else "a significant change of 1 % or more in closed-loop RMSE",
            )
        )
    if r2 is not None and "delta_vs_inf_pct_mean" in r2:
        mean = r2["delta_vs_inf_pct_mean"]
        ok = _ok(mean) and mean < ref["eps2_max_delta_pct"]
        out.append(
            Claim(
                "privacy-eps2",
                "privacy",
                "At epsilon = 2 the degradation stays below 8 %",
                ref["cite"],
                "< 8 %",
                pct(mean),
                REPRODUCED if ok else NOT_REPRODUCED,
                "mean over seeds, joint epsilon",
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


def _byzantine(s: Summaries, paper: Paper) -> list[Claim]:
    rows = s.get("byzantine", {}).get("facts", {}).get("rows", {})
    if not rows:
        return []
    worst = max((r["fraction"] for r in rows.values()), default=0.0)
    attacks = sorted({r["attack"] for r in rows.values() if r["attack"] != "none"})
    wins, lines = 0, []
    for attack in attacks:

        def change(method: str, a: str = attack) -> float:
            row = next(
                (
                    r
                    for r in rows.values()
                    if r["method"] == method and r["attack"] == a and r["fraction"] == worst
                ),
                None,
            )
            return float(row["change_vs_clean_pct_mean"]) if row else math.nan

        h, f, n = change("hierfedcea"), change("fedavg"), change("hierfedcea-no-trust")
        better = _ok(h) and _ok(f) and h < f and (not _ok(n) or h < n)
        wins += better
        lines.append(f"{attack}: {pct(h)} vs FedAvg {pct(f)}, no-trust {pct(n)}")
    verdict = REPRODUCED if wins == len(attacks) else (DIFFERS if wins else NOT_REPRODUCED)
    return [
        Claim(
            "byzantine-trust",
            "byzantine",
            "Trust weighting makes HierFedCEA robust to Byzantine facilities",
            paper["byzantine"]["cite"],
            "asserted, not shown",
            f"honest-facility RMSE change at {worst:.0%} attackers: " + "; ".join(lines),
            verdict,
            f"HierFedCEA degrades less than FedAvg and than itself without trust for "
            f"{wins}/{len(attacks)} attacks",
        )
    ]


def _ablations(s: Summaries, paper: Paper) -> list[Claim]:
    facts = s.get("ablations", {}).get("facts", {})
    methods, full = facts.get("methods", {}), facts.get("full", "hierfedcea")
    flat = methods.get("flat-tiers")
    if flat is None or full not in methods:
        return []
    p = flat.get(f"wilcoxon_vs_{full}_p", math.nan)
    d = flat.get(f"wilcoxon_vs_{full}_median_diff", math.nan)
    verdict = REPRODUCED if _ok(p) and p < ALPHA and d > 0 else NOT_REPRODUCED
    return [
        Claim(
            "decomposition-helps",
            "ablations",
            "The physics-informed tier split beats flat aggregation (better final control)",
            paper["ablations"]["cite"],
            "asserted, not shown",
            f"flat tiers {ci(flat['rmse_vpd_kpa_mean'], flat['rmse_vpd_kpa_ci95'])} vs "
            f"{ci(methods[full]['rmse_vpd_kpa_mean'], methods[full]['rmse_vpd_kpa_ci95'])} kPa, "
            f"Wilcoxon p = {pvalue(p)}",
            verdict,
            "flat tiers significantly worse" if verdict == REPRODUCED else "flat tiers not worse",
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
