"""Every claim of the paper the experiments can check, with a verdict computed from our numbers.

Verdicts (stated the same way in docs/results.md):

``reproduced``
    our measurement supports the claim: a comparison holds in the same direction and is
    significant (two-sided Wilcoxon signed-rank p < 0.05 on per-facility values paired by
    seed and facility, unless said otherwise), or a figure agrees within the stated tolerance;
``not reproduced``
    our measurement contradicts the claim: the opposite direction, no significant difference
    where the paper reports one (or a significant one where it reports equivalence), or a
    target never reached;
``differs``
    the claim holds qualitatively but the magnitude is clearly different, or the paper's
    figure is an absolute value of its own simulator that ours does not share.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from scipy import stats as st

from hierfedcea.experiments.report.format import ci, num, pct, pvalue

__all__ = ["ALPHA", "CHECKS", "Claim", "evaluate_claims"]

#: Significance level of every test-based verdict.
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


def _better(p: float, diff: float) -> str:
    """'better' / 'worse' / 'no significant difference' of a paired RMSE difference."""
    if not _ok(p) or p >= ALPHA:
        return "no significant difference"
    return "lower RMSE" if diff < 0 else "higher RMSE"


def _ordering(s: Summaries, paper: Paper, other: str) -> Claim | None:
    vs = s.get("table2", {}).get("facts", {}).get("hierfedcea_vs", {}).get(other)
    m = _methods(s)
    if vs is None or "hierfedcea" not in m or other not in m:
        return None
    p, d = vs["wilcoxon_p"], vs["wilcoxon_median_diff"]
    ours_h, ours_o = m["hierfedcea"]["rmse_vpd_kpa_mean"], m[other]["rmse_vpd_kpa_mean"]
    pp = paper["table2"]["methods"]
    verdict = REPRODUCED if _ok(p) and p < ALPHA and d < 0 else NOT_REPRODUCED
    change = 100.0 * (ours_h / ours_o - 1.0) if _ok(ours_o) and ours_o else math.nan
    paper_change = 100.0 * (pp["hierfedcea"]["rmse"] / pp[other]["rmse"] - 1.0)
    if verdict == REPRODUCED and _ok(change) and change > paper_change / 2.0:
        verdict = DIFFERS
    return Claim(
        f"hierfedcea-beats-{other}",
        "table2",
        f"HierFedCEA has lower RMSE_VPD than {other}",
        "Table II, section VIII-A",
        f"{pp['hierfedcea']['rmse']:.3f} vs {pp[other]['rmse']:.3f} kPa ({pct(paper_change)})",
        f"{num(ours_h)} vs {num(ours_o)} kPa ({pct(change)}), Wilcoxon p = {pvalue(p)}",
        verdict,
        f"{_better(p, d)} over {vs['wilcoxon_pairs']} (seed, facility) pairs"
        + ("; the gain is less than half the paper's" if verdict == DIFFERS else ""),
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
    key = f"wilcoxon_vs_{against}_p"
    if row is None or key not in row:
        return None
    p, d = row[key], row[f"wilcoxon_vs_{against}_median_diff"]
    verdict = REPRODUCED if _ok(p) and p >= ALPHA else NOT_REPRODUCED
    return Claim(
        "equivalent-to-current-tl",
        "table2",
        "HierFedCEA is statistically equivalent to the deployed Current-TL",
        "Section VIII-A",
        f"p = {paper['table2']['wilcoxon_hierfedcea_vs_current_tl_p']} (Wilcoxon)",
        f"p = {pvalue(p)}, median difference {num(d, 4)} kPa "
        f"over {row[f'wilcoxon_vs_{against}_pairs']} (seed, facility) pairs",
        verdict,
        "no significant difference (which is not proof of equivalence)"
        if verdict == REPRODUCED
        else f"significant difference: HierFedCEA has {_better(p, d)}",
    )


def _centralized(s: Summaries, paper: Paper) -> Claim | None:
    m = _methods(s)
    if "hierfedcea" not in m or "centralized" not in m:
        return None
    h, c = m["hierfedcea"]["rmse_vpd_kpa_mean"], m["centralized"]["rmse_vpd_kpa_mean"]
    gap = 100.0 * (h / c - 1.0) if _ok(h) and _ok(c) and c else math.nan
    within = paper["headline"]["within_pct_of_centralized"]
    verdict = REPRODUCED if _ok(gap) and gap <= within else NOT_REPRODUCED
    why = f"HierFedCEA's RMSE is {pct(gap)} from Centralized's"
    if _ok(gap) and gap < 0:
        why += "; Centralized (one unpersonalised model) is not an upper bound here"
    return Claim(
        "within-6pct-of-centralized",
        "table2",
        "HierFedCEA is within 6 % of Centralized (94 % of centralized performance)",
        paper["headline"]["cite"],
        f"0.068 vs 0.064 kPa (+{within:g} %)",
        f"{num(h)} vs {num(c)} kPa ({pct(gap)})",
        verdict,
        why,
    )


def _energy(s: Summaries, paper: Paper) -> Claim | None:
    row = _methods(s).get("hierfedcea")
    if row is None:
        return None
    mean, half = row["energy_reduction_pct_mean"], row["energy_reduction_pct_ci95"]
    ref = paper["table2"]["methods"]["hierfedcea"]["energy_reduction_pct"]
    if not _ok(mean) or mean <= 0 or (_ok(half) and mean + half <= 0):
        verdict = NOT_REPRODUCED
    elif (_ok(half) and abs(mean - ref) <= half) or abs(mean - ref) <= 0.1 * ref:
        verdict = REPRODUCED
    else:
        verdict = DIFFERS
    return Claim(
        "energy-reduction",
        "table2",
        "HierFedCEA cuts HVAC energy vs Local-Only by 34.1 % (30-38 % claimed overall)",
        "Table II; abstract",
        f"{ref} %",
        f"{ci(mean, half, 1)} %",
        verdict,
        "energy of the same fleet and weather under the deployed gains, paired by seed",
    )


def _rounds(s: Summaries, paper: Paper) -> list[Claim]:
    m = _methods(s)
    facts = s.get("table2", {}).get("facts", {})
    t = facts.get("rounds_T")
    h, f = m.get("hierfedcea"), m.get("fedavg")
    if h is None or f is None:
        return []
    lo, hi = paper["convergence"]["hierfedcea_rounds_range"]
    hr = h.get("rounds_median")
    fr = f.get("rounds_median")
    at_zero = hr == 0
    if at_zero:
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
        f"HierFedCEA reaches fleet RMSE_VPD < {facts.get('threshold_kpa', 0.1):g} kPa "
        "in 40-60 rounds",
        paper["convergence"]["cite"],
        "52 rounds (40-60)",
        h.get("rounds_label", "-"),
        v1,
        why1,
    )
    speed = paper["convergence"]["speedup_vs_fedavg"]
    if hr is None or hr == 0:
        v2, ours2, why2 = NOT_REPRODUCED, "-", "HierFedCEA's rounds are not measurable (see above)"
    else:
        bound = fr if fr is not None else t
        ratio = bound / hr
        ours2 = f"{'>= ' if fr is None else ''}{ratio:.1f}x ({f.get('rounds_label')} vs {hr:g})"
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
    verdict = REPRODUCED if tau >= 0.999 else (DIFFERS if tau > 0 else NOT_REPRODUCED)
    return Claim(
        "federated-ranking",
        "table2",
        "RMSE ranking FedAvg > FedProx > SCAFFOLD > Per-FedAvg > FedPer > HierFedCEA",
        "Table II",
        " > ".join(order),
        f"{ranked} (Kendall tau {tau:.2f})",
        verdict,
        "same order" if verdict == REPRODUCED else "the order of the means differs",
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
