"""The report's "what the testbed can and cannot say", generated from the measurements.

One list per protocol; every number is read from that protocol's summaries or the claims
computed from them: how many comparisons the intervals can decide, whether the seeds agree
on a ranking, how far apart the federated methods end against the seed-to-seed spread,
where the round-0 model already is, what clipping and noise do on their own, whether the
convergence window is disjoint from the test window, and the state integrity.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from hierfedcea.experiments.report.claims import NO_DIFFERENCE, Claim
from hierfedcea.experiments.report.format import num, paired_interval, pvalue
from hierfedcea.experiments.report.setup import protocol_label
from hierfedcea.experiments.summarize import SummarySet

__all__ = ["limits_section"]

_FEDERATED = ("fedavg", "fedprox", "scaffold", "perfedavg", "fedper", "hierfedcea")


def _ok(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _claims(claims: list[Claim]) -> list[str]:
    decided = [c for c in claims if not c.key.startswith("rmse-")]
    if not decided:
        return []
    open_ = [c for c in decided if c.verdict == NO_DIFFERENCE]
    out = [
        f"Of {len(decided)} claims checked, {len(open_)} read *no difference measured*: "
        "their 95 % interval of the paired difference spans zero, so these runs can neither "
        "confirm nor refute them" + (f" ({', '.join(c.key for c in open_)})." if open_ else ".")
    ]
    return out


def _table2(t2: Mapping[str, Any]) -> list[str]:
    facts = t2.get("facts", {})
    methods = facts.get("methods", {})
    out = []
    w, wf = facts.get("kendall_w", {}), facts.get("kendall_w_federated", {})
    seeds = w.get("seeds", 0)
    if seeds < 2:
        out.append(
            f"With {seeds} seed(s) there is no interval and no Kendall's W: every pairwise "
            "comparison reads *no difference measured* and no ranking is measured."
        )
    elif _ok(w.get("w")):
        agree = "agree" if _ok(w.get("pvalue")) and w["pvalue"] < 0.05 else "do not agree"
        fed = (
            f"; among the six federated methods W = {num(wf.get('w'), 2)} "
            f"(p = {pvalue(wf.get('pvalue'))})"
            if _ok(wf.get("w"))
            else ""
        )
        out.append(
            f"Seed stability: the {seeds} seeds {agree} on a ranking of the "
            f"{len(w.get('methods', []))} methods (Kendall's W = {num(w['w'], 2)}, chi-square "
            f"p = {pvalue(w.get('pvalue'))}){fed}."
        )
    fed_rows = [methods[m] for m in _FEDERATED if m in methods]
    means = [r["rmse_vpd_kpa_mean"] for r in fed_rows if _ok(r.get("rmse_vpd_kpa_mean"))]
    halves = [r["rmse_vpd_kpa_ci95"] for r in fed_rows if _ok(r.get("rmse_vpd_kpa_ci95"))]
    if len(means) > 1:
        spread = max(means) - min(means)
        text = (
            f"The {len(means)} federated methods end {num(spread, 4)} kPa apart in fleet-mean "
            "RMSE (largest minus smallest mean)"
        )
        if halves:
            half = float(np.median(halves))
            text += f", against a median 95 % half-width over seeds of {num(half, 4)} kPa: " + (
                "the methods are closer to each other than the seeds are."
                if spread < half
                else "the spread between methods exceeds the seed-to-seed spread."
            )
        out.append(text + ("" if halves else "."))
    h = methods.get("hierfedcea", {})
    round0 = h.get("round0_rmse_vpd_kpa_mean")
    threshold = facts.get("threshold_kpa", 0.10)
    relative = facts.get("relative_threshold", 0.9)
    if _ok(round0):
        where = "below" if round0 < threshold else "not below"
        out.append(
            f"The round-0 model's fleet-mean RMSE on the per-round window is {num(round0)} kPa, "
            f"{where} the paper's {threshold:g} kPa"
            + (
                ": rounds to that threshold measure nothing here; rounds to "
                f"{relative:g} x the round-0 RMSE ({h.get('rounds_to_relative_label', '-')} for "
                "HierFedCEA) and to 90 % of the run's gain measure convergence instead."
                if round0 < threshold
                else "."
            )
        )
    clip = facts.get("clip", {}).get("hierfedcea")
    if clip:
        out.append(
            "HierFedCEA with DP minus its clip-only control (the cost of the noise alone, "
            f"paired by seed): {paired_interval(clip, 'dp_minus_clip_kpa')} "
            f"kPa, {clip.get('dp_minus_clip_kpa_verdict', '-')}."
        )
    return out


def _privacy(p: Mapping[str, Any]) -> list[str]:
    rows = p.get("facts", {}).get("rows", {}).values()
    clip = next((r for r in rows if r.get("clip_only") and r.get("method") == "hierfedcea"), None)
    if clip is None or "delta_vs_inf_kpa_mean" not in clip:
        return []
    return [
        "Clipping alone (the privacy sweep's clip-only run minus no DP, paired by seed): "
        f"{paired_interval(clip, 'delta_vs_inf_kpa')} "
        f"kPa, {clip.get('delta_vs_inf_kpa_verdict', '-')}: any gain of DP over no DP that "
        "clipping also shows is clipping's, not privacy's."
    ]


def _windows(setup: Mapping[str, Any]) -> list[str]:
    if not setup or not setup.get("round_eval_hours"):
        return []
    start, days = setup["final_eval_start_day_of_year"], setup["final_eval_days"]
    day = setup["round_eval_start_day_of_year"]
    inside = start <= day < start + days
    return [
        f"The convergence window (day {day}, {setup['round_eval_hours']:g} h) "
        + (
            f"lies inside the final evaluation's days {start}-{start + days:g}: convergence "
            "is measured on test days, not on held-out validation days."
            if inside
            else f"is disjoint from the final evaluation's days {start}-{start + days:g}."
        )
    ]


def _audit(audit: Mapping[str, Any] | None, protocol: str) -> list[str]:
    a = (audit or {}).get("protocols", {}).get(protocol)
    if not a or not a.get("facility_rounds"):
        return []
    return [
        f"State integrity: {a['lost']} of {a['facility_rounds']} facility-rounds lost their "
        "state update" + (" (none)." if not a["lost"] else "; their epsilons leave those out.")
    ]


def limits_section(s: SummarySet, claims: Mapping[str, list[Claim]]) -> str:
    """The section, one bullet list per protocol (empty string without Table II)."""
    blocks = []
    for protocol in s.names:
        summaries = s.protocols[protocol]
        items = _claims(claims.get(protocol, []))
        if "table2" in summaries:
            items += _table2(summaries["table2"])
            items += _windows(summaries["table2"].get("setup", {}))
        if "privacy" in summaries:
            items += _privacy(summaries["privacy"])
        items += _audit(s.run.get("state_audit"), protocol)
        if not items:
            continue
        head = f"Protocol {protocol_label(protocol)}:\n\n" if protocol and len(s.names) > 1 else ""
        blocks.append(head + "\n".join(f"* {i}" for i in items))
    if not blocks:
        return ""
    return "\n\n".join(["## What the testbed can and cannot say", *blocks])
