"""Every claim of the paper the experiments can check, with a verdict computed from our numbers.

Verdicts (stated the same way in docs/results.md):

``no difference measured``
    a pairwise claim (one method against another, a setting against a reference) whose
    paired difference has a 95 % interval that contains zero: never reported as a win or a
    loss.  Pairs are seeds (:func:`hierfedcea.experiments.analysis.common.paired_fields`);
    the per-facility Wilcoxon p the paper reports is shown beside it, not used;
``reproduced``
    our measurement supports the claim: a paired difference whose interval lies on the
    claimed side of zero, or a figure within the stated tolerance;
``not reproduced``
    our measurement contradicts the claim: an interval on the other side of zero, a
    measured difference where the paper reports equivalence, or a target never reached;
``differs``
    the claim holds qualitatively but the magnitude is clearly different, or the paper's
    figure is an absolute value of its own simulator that ours does not share.

Each protocol's summaries are judged on their own (:func:`evaluate_claims` takes one
protocol's ``{experiment: summary}``); the report puts the verdicts side by side.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from scipy import stats as st

from hierfedcea.experiments.report.format import ci, interval, num, pct, pvalue
from hierfedcea.experiments.stats import HIGHER, LOWER, NO_DIFFERENCE, difference_verdict

__all__ = [
    "ALPHA",
    "CHECKS",
    "DIFFERS",
    "NOT_REPRODUCED",
    "NO_DIFFERENCE",
    "REPRODUCED",
    "Claim",
    "evaluate_claims",
    "paired",
]

#: Significance level of the tests shown beside the intervals (Kendall's W).
ALPHA = 0.05

REPRODUCED, NOT_REPRODUCED, DIFFERS = "reproduced", "not reproduced", "differs"


@dataclass(frozen=True)
class Claim:
    """One claim of the paper and our verdict on it."""

    key: str
    experiment: str
    claim: str
    cite: str
    paper: str
    ours: str
    verdict: str
    why: str


Summaries = dict[str, dict[str, Any]]
Paper = dict[str, Any]


def _ok(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _methods(s: Summaries, exp: str = "table2") -> dict[str, Any]:
    methods: dict[str, Any] = s.get(exp, {}).get("facts", {}).get("methods", {})
    return methods


def paired(d: dict[str, Any], prefix: str, digits: int = 4, unit: str = " kPa") -> tuple[str, str]:
    """The direction of a paired difference (:func:`difference_verdict`) and its text.

    ``d`` holds ``{prefix}_mean``, ``_low``, ``_high`` and ``_n``
    (:func:`hierfedcea.experiments.analysis.common.paired_fields`); missing fields read as
    no interval, i.e. no difference measured.
    """
    mean, low, high = (d.get(f"{prefix}_{k}", math.nan) for k in ("mean", "low", "high"))
    low = low if _ok(low) else math.nan
    high = high if _ok(high) else math.nan
    n = d.get(f"{prefix}_n", 0)
    text = f"{interval(mean, low, high, digits, unit)}, {n} seed{'s' if n != 1 else ''}"
    return difference_verdict(low, high), text


def _no_difference_why(text: str) -> str:
    return f"the 95 % interval of the paired difference spans zero ({text})"


def _ordering(s: Summaries, paper: Paper, other: str) -> Claim | None:
    vs = s.get("table2", {}).get("facts", {}).get("hierfedcea_vs", {}).get(other)
    m = _methods(s)
    if vs is None or "hierfedcea" not in m or other not in m:
        return None
    direction, text = paired(vs, "diff")
    ours_h, ours_o = m["hierfedcea"]["rmse_vpd_kpa_mean"], m[other]["rmse_vpd_kpa_mean"]
    pp = paper["table2"]["methods"]
    change = 100.0 * (ours_h / ours_o - 1.0) if _ok(ours_o) and ours_o else math.nan
    paper_change = 100.0 * (pp["hierfedcea"]["rmse"] / pp[other]["rmse"] - 1.0)
    if direction == NO_DIFFERENCE:
        verdict, why = NO_DIFFERENCE, _no_difference_why(text)
    elif direction == HIGHER:
        verdict, why = NOT_REPRODUCED, f"HierFedCEA's RMSE is higher ({text})"
    elif _ok(change) and change > paper_change / 2.0:
        verdict, why = DIFFERS, f"lower ({text}), by less than half the paper's gain"
    else:
        verdict, why = REPRODUCED, f"lower ({text})"
    return Claim(
        f"hierfedcea-beats-{other}",
        "table2",
        f"HierFedCEA has lower RMSE_VPD than {other}",
        "Table II, section VIII-A",
        f"{pp['hierfedcea']['rmse']:.3f} vs {pp[other]['rmse']:.3f} kPa ({pct(paper_change)})",
        f"{num(ours_h)} vs {num(ours_o)} kPa ({pct(change)}); paired difference {text}; "
        f"Wilcoxon p = {pvalue(vs.get('wilcoxon_p'))} over {vs.get('wilcoxon_pairs', 0)} "
        "(seed, facility) pairs",
        verdict,
        why,
    )


def _hierfedcea_rmse(s: Summaries, paper: Paper) -> list[Claim]:
    m = _methods(s)
    out = []
    for method, row in m.items():
        ref = paper["table2"]["methods"].get(method)
        if ref is None:
            continue
        mean, half = row["rmse_vpd_kpa_mean"], row["rmse_vpd_kpa_ci95"]
        tol = (half if _ok(half) else 0.0) + ref["ci"]
        close = _ok(mean) and abs(mean - ref["rmse"]) <= tol
        out.append(
            Claim(
                f"rmse-{method}",
                "table2",
                f"RMSE_VPD of {method}",
                "Table II",
                f"{ref['rmse']:.3f} ± {ref['ci']:.3f} kPa",
                f"{ci(mean, half)} kPa",
                REPRODUCED if close else DIFFERS,
                "intervals overlap"
                if close
                else "absolute RMSE is a property of the simulated plant and sensors; ours differ",
            )
        )
    return out


def _equivalence(s: Summaries, paper: Paper) -> Claim | None:
    row = _methods(s).get("hierfedcea")
    against = s.get("table2", {}).get("facts", {}).get("wilcoxon_against", "current-tl")
    if row is None or f"vs_{against}_mean" not in row:
        return None
    direction, text = paired(row, f"vs_{against}")
    p = row.get(f"wilcoxon_vs_{against}_p")
    if direction == NO_DIFFERENCE:
        verdict = NO_DIFFERENCE
        why = _no_difference_why(text) + ": what the paper reports, which is not proof of "
        why += "equivalence"
    else:
        verdict = NOT_REPRODUCED
        side = "lower" if direction == LOWER else "higher"
        why = f"a difference is measured: HierFedCEA's RMSE is {side} ({text})"
    return Claim(
        "equivalent-to-current-tl",
        "table2",
        "HierFedCEA is statistically equivalent to the deployed Current-TL",
        "Section VIII-A",
        f"p = {paper['table2']['wilcoxon_hierfedcea_vs_current_tl_p']} (Wilcoxon)",
        f"paired difference {text}; Wilcoxon p = {pvalue(p)} over "
        f"{row.get(f'wilcoxon_vs_{against}_pairs', 0)} (seed, facility) pairs",
        verdict,
        why,
    )


def _centralized(s: Summaries, paper: Paper) -> Claim | None:
    m = _methods(s)
    vs = s.get("table2", {}).get("facts", {}).get("hierfedcea_vs", {}).get("centralized")
    if "hierfedcea" not in m or "centralized" not in m or vs is None:
        return None
    h, c = m["hierfedcea"]["rmse_vpd_kpa_mean"], m["centralized"]["rmse_vpd_kpa_mean"]
    within = paper["headline"]["within_pct_of_centralized"]
    direction, text = paired(vs, "pct", 1, " %")
    high = vs.get("pct_high", math.nan)
    if direction == NO_DIFFERENCE:
        verdict, why = NO_DIFFERENCE, _no_difference_why(text)
    elif _ok(high) and high <= within:
        verdict, why = REPRODUCED, f"the gap's interval lies below +{within:g} % ({text})"
        if direction == LOWER:
            why += "; Centralized (one unpersonalised model) is not an upper bound here"
    else:
        verdict, why = NOT_REPRODUCED, f"the gap's interval reaches past +{within:g} % ({text})"
    return Claim(
        "within-6pct-of-centralized",
        "table2",
        "HierFedCEA is within 6 % of Centralized (94 % of centralized performance)",
        paper["headline"]["cite"],
        f"0.068 vs 0.064 kPa (+{within:g} %)",
        f"{num(h)} vs {num(c)} kPa; gap per seed {text}",
        verdict,
        why,
    )


def _energy(s: Summaries, paper: Paper) -> Claim | None:
    row = _methods(s).get("hierfedcea")
    if row is None:
        return None
    mean, half = row["energy_reduction_pct_mean"], row["energy_reduction_pct_ci95"]
    ref = paper["table2"]["methods"]["hierfedcea"]["energy_reduction_pct"]
    low, high = (mean - half, mean + half) if _ok(mean) and _ok(half) else (math.nan, math.nan)
    direction = difference_verdict(low, high)
    if direction == NO_DIFFERENCE:
        verdict = NO_DIFFERENCE
        why = "the interval of the reduction (paired by seed) spans zero"
    elif direction == LOWER:
        verdict, why = NOT_REPRODUCED, "HierFedCEA uses more energy than Local-Only"
    elif abs(mean - ref) <= half or abs(mean - ref) <= 0.1 * ref:
        verdict, why = REPRODUCED, "within the interval (or 10 %) of the paper's figure"
    else:
        verdict, why = DIFFERS, "a reduction, of a different size"
    return Claim(
        "energy-reduction",
        "table2",
        "HierFedCEA cuts HVAC energy vs Local-Only by 34.1 % (30-38 % claimed overall)",
        "Table II; abstract",
        f"{ref} %",
        f"{ci(mean, half, 1)} % (same fleet and weather, paired by seed)",
        verdict,
        why,
    )


def _rounds(s: Summaries, paper: Paper) -> list[Claim]:
    m = _methods(s)
    facts = s.get("table2", {}).get("facts", {})
    t = facts.get("rounds_T")
    h, f = m.get("hierfedcea"), m.get("fedavg")
    if h is None or f is None:
        return []
    lo, hi = paper["convergence"]["hierfedcea_rounds_range"]
    threshold = facts.get("threshold_kpa", 0.1)
    relative = facts.get("relative_threshold", 0.9)
    hr, fr = h.get("rounds_median"), f.get("rounds_median")
    round0 = h.get("round0_rmse_vpd_kpa_mean")
    start = f"round-0 model at {num(round0)} kPa; " if _ok(round0) else ""
    rel_label = f"{relative:g} x round-0: {h.get('rounds_to_relative_label', '-')}"
    if hr == 0:
        v1, why1 = NOT_REPRODUCED, "the round-0 model already tracks below the threshold"
    elif hr is None:
        v1, why1 = NOT_REPRODUCED, f"not reached within T = {t} in every seed"
    elif lo <= hr <= hi:
        v1, why1 = REPRODUCED, "median over seeds inside the paper's range"
    else:
        v1, why1 = DIFFERS, "reached, outside the paper's range"
    first = Claim(
        "rounds-hierfedcea",
        "table2",
        f"HierFedCEA reaches fleet RMSE_VPD < {threshold:g} kPa in 40-60 rounds",
        paper["convergence"]["cite"],
        "52 rounds (40-60)",
        f"{h.get('rounds_label', '-')} ({start}rounds to {rel_label})",
        v1,
        why1,
    )
    speed = paper["convergence"]["speedup_vs_fedavg"]
    where = f"at {threshold:g} kPa"
    if hr is None or hr == 0:  # not measurable at the paper's level: at the relative one
        hr, fr = h.get("rounds_to_relative_median"), f.get("rounds_to_relative_median")
        where = (
            f"at {relative:g} x the round-0 RMSE (the paper's {threshold:g} kPa measures nothing)"
        )
        labels = (f.get("rounds_to_relative_label"), hr)
    else:
        labels = (f.get("rounds_label"), hr)
    if hr is None or hr == 0:
        v2, ours2, why2 = NOT_REPRODUCED, "-", "HierFedCEA's rounds are not measurable (see above)"
    else:
        bound = fr if fr is not None else t
        ratio = bound / hr
        ours2 = f"{'>= ' if fr is None else ''}{ratio:.1f}x ({labels[0]} vs {labels[1]:g}) {where}"
        if ratio <= 1.0 and fr is not None:
            v2, why2 = NOT_REPRODUCED, "FedAvg is as fast or faster"
        elif ratio >= 0.75 * speed:
            v2, why2 = REPRODUCED, "within 25 % of the paper's speed-up (or a lower bound above it)"
        else:
            v2, why2 = DIFFERS, "faster, by less than the paper's factor"
    hg, fg = h.get("rounds_to_90pct_gain_mean"), f.get("rounds_to_90pct_gain_mean")
    if _ok(hg) and _ok(fg) and hg > 0:
        why2 += f"; rounds to 90 % of the run's gain: FedAvg {fg:.0f} vs HierFedCEA {hg:.0f}"
    second = Claim(
        "speedup-vs-fedavg",
        "table2",
        "HierFedCEA converges 3.6x faster than flat FedAvg",
        paper["convergence"]["cite"],
        "187 vs 52 rounds (3.6x)",
        ours2,
        v2,
        why2,
    )
    return [first, second]


def _ranking(s: Summaries, paper: Paper) -> Claim | None:
    order = ["fedavg", "fedprox", "scaffold", "perfedavg", "fedper", "hierfedcea"]
    m = _methods(s)
    if not all(k in m for k in order):
        return None
    ours = [m[k]["rmse_vpd_kpa_mean"] for k in order]
    theirs = [paper["table2"]["methods"][k]["rmse"] for k in order]
    tau, _p = st.kendalltau(theirs, ours)
    ranked = " > ".join(sorted(order, key=lambda k: -m[k]["rmse_vpd_kpa_mean"]))
    w = s.get("table2", {}).get("facts", {}).get("kendall_w_federated", {})
    stable = _ok(w.get("pvalue")) and w["pvalue"] < ALPHA
    agreement = (
        f"Kendall's W over {w.get('seeds', 0)} seeds {num(w.get('w'), 2)} "
        f"(p = {pvalue(w.get('pvalue'))})"
        if w.get("seeds", 0) >= 2
        else f"{w.get('seeds', 0)} seed: no Kendall's W"
    )
    if not stable:
        verdict = NO_DIFFERENCE
        why = f"the seeds do not agree on a ranking of these methods ({agreement})"
    elif tau >= 0.999:
        verdict, why = REPRODUCED, f"same order; {agreement}"
    else:
        verdict = DIFFERS if tau > 0 else NOT_REPRODUCED
        why = f"the order of the means differs; {agreement}"
    return Claim(
        "federated-ranking",
        "table2",
        "RMSE ranking FedAvg > FedProx > SCAFFOLD > Per-FedAvg > FedPer > HierFedCEA",
        "Table II",
        " > ".join(order),
        f"{ranked} (Kendall tau vs the paper {tau:.2f}; {agreement})",
        verdict,
        why,
    )


def _table2(s: Summaries, paper: Paper) -> list[Claim]:
    out: list[Claim | None] = [
        _centralized(s, paper),
        _ordering(s, paper, "local"),
        _ordering(s, paper, "fedavg"),
        *(_ordering(s, paper, m) for m in ("fedprox", "scaffold", "perfedavg", "fedper")),
        _equivalence(s, paper),
        _energy(s, paper),
        _ranking(s, paper),
    ]
    return [c for c in out if c is not None] + _rounds(s, paper) + _hierfedcea_rmse(s, paper)


#: The checks, by experiment (each returns the claims it could evaluate).
CHECKS: dict[str, Callable[[Summaries, Paper], list[Claim]]] = {"table2": _table2}


def evaluate_claims(summaries: Summaries, paper: Paper) -> list[Claim]:
    """Every claim whose experiment is in ``summaries``."""
    out: list[Claim] = []
    for experiment, check in CHECKS.items():
        if experiment in summaries:
            out += check(summaries, paper)
    return out
