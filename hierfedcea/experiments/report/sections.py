"""The report's experiment sections, every table with the protocols side by side.

Each writer takes ``per`` (protocol -> that experiment's summary, only the protocols that
ran it), the paper's figures, the figures drawn (protocol -> file names), the image prefix
and the claims (protocol -> claims); with one protocol the tables read as before.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from hierfedcea.experiments.report.claims import Claim
from hierfedcea.experiments.report.format import (
    ci,
    num,
    paired_interval,
    pct,
    pvalue,
    side_by_side,
)
from hierfedcea.experiments.report.setup import protocol_label

__all__ = ["SECTIONS"]

PerProtocol = dict[str, dict[str, Any]]
Rows = list[tuple[list[str], list[str]]]
Claims = Mapping[str, list[Claim]]


def _first(per: PerProtocol) -> dict[str, Any]:
    return next(iter(per.values()))


def _figs(figures: Mapping[str, list[str]], prefix: str) -> str:
    parts = []
    for protocol, files in figures.items():
        if not files:
            continue
        where = f"{prefix}/{protocol}" if protocol else prefix
        if protocol and len(figures) > 1:
            parts.append(f"*Protocol {protocol_label(protocol)}:*")
        parts += [f"![{f}]({where}/{f})" for f in files]
    return "\n\n".join(parts)


def _missing(per: PerProtocol) -> str:
    lines = []
    for protocol, summary in per.items():
        missing = summary.get("missing") or []
        if missing:
            where = f" ({protocol_label(protocol)})" if protocol else ""
            lines.append(f"**Missing jobs{where}** (not in the tables): " + "; ".join(missing[:20]))
    return "\n\n".join(lines)


def _section(
    title: str, blocks: list[str], figures: Mapping[str, list[str]], prefix: str, per: PerProtocol
) -> str:
    """``## title``, the blocks (paragraphs, tables), the figures, the missing jobs."""
    parts = [f"## {title}", *blocks, _figs(figures, prefix), _missing(per)]
    return "\n\n".join(p for p in parts if p)


def _tables(per: PerProtocol, name: str) -> dict[str, list[dict[str, Any]]]:
    return {p: s.get("tables", {}).get(name, []) for p, s in per.items()}


def _verdict(d: Mapping[str, Any], prefix: str) -> str:
    return str(d.get(f"{prefix}_verdict", "-"))


def _kendall(facts: Mapping[str, Any]) -> str:
    w, wf = facts.get("kendall_w", {}), facts.get("kendall_w_federated", {})
    if w.get("seeds", 0) < 2:
        return f"{w.get('seeds', 0)} seed, no W"
    return (
        f"all methods W = {num(w.get('w'), 2)} (chi-square p = {pvalue(w.get('pvalue'))}, "
        f"{w.get('seeds', 0)} seeds), the six federated W = {num(wf.get('w'), 2)} "
        f"(p = {pvalue(wf.get('pvalue'))})"
    )


# ---------------------------------------------------------------------------- Table II
def _table2(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    ref = paper["table2"]["methods"]
    main = _tables(per, "main")
    first = _first(per)
    facts = {p: s.get("facts", {}) for p, s in per.items()}
    against = first["facts"].get("wilcoxon_against", "current-tl")
    verdicts = {
        p: {c.key[len("rmse-") :]: c.verdict for c in cs if c.key.startswith("rmse-")}
        for p, cs in claims.items()
    }
    quality: dict[str, Rows] = {}
    energy: dict[str, Rows] = {}
    convergence: dict[str, Rows] = {}
    stability: dict[str, Rows] = {}
    for p, rows in main.items():
        vs = facts[p].get("hierfedcea_vs", {})
        quality[p], energy[p], convergence[p], stability[p] = [], [], [], []
        for r in rows:
            m = r["method"]
            pm = ref.get(m, {})
            quality[p].append(
                (
                    [m, f"{pm.get('rmse', '-')}"],
                    [
                        ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
                        verdicts.get(p, {}).get(m, "-"),
                        ci(r.get("median_rmse_vpd_kpa_mean"), r.get("median_rmse_vpd_kpa_ci95")),
                        ci(r["worst_rmse_vpd_kpa_mean"], r["worst_rmse_vpd_kpa_ci95"]),
                    ],
                )
            )
            energy[p].append(
                (
                    [
                        m,
                        "-"
                        if pm.get("energy_reduction_pct") is None
                        else f"{pm['energy_reduction_pct']}",
                    ],
                    [
                        ci(r["std_vpd_kpa_mean"], r["std_vpd_kpa_ci95"]),
                        ci(r["overshoot_pct_mean"], r["overshoot_pct_ci95"], 1),
                        num(r["energy_kwh_m2_day_mean"], 2),
                        ci(r["energy_reduction_pct_mean"], r["energy_reduction_pct_ci95"], 1),
                        num(r["epsilon_joint_rdp_mean"], 1),
                    ],
                )
            )
            convergence[p].append(
                (
                    [m, "-" if pm.get("rounds") is None else str(pm["rounds"])],
                    [
                        ci(r.get("round0_rmse_vpd_kpa_mean"), r.get("round0_rmse_vpd_kpa_ci95")),
                        str(r.get("rounds_label", "-")),
                        str(r.get("rounds_to_relative_label", "-")),
                        ci(
                            r.get("rounds_to_90pct_gain_mean"),
                            r.get("rounds_to_90pct_gain_ci95"),
                            0,
                        ),
                    ],
                )
            )
            versus = vs.get(m, {})
            stability[p].append(
                (
                    [m],
                    [
                        num(r.get("mean_rank"), 1),
                        paired_interval(versus, "diff") if m != "hierfedcea" else "-",
                        _verdict(versus, "diff") if m != "hierfedcea" else "-",
                        pvalue(versus.get("wilcoxon_p")),
                        paired_interval(r, f"vs_{against}"),
                        pvalue(r.get(f"wilcoxon_vs_{against}_p")),
                    ],
                )
            )
    clip: dict[str, Rows] = {
        p: [
            (
                [r["method"]],
                [
                    ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
                    paired_interval(r, "dp_minus_clip_kpa"),
                    pct(r.get("dp_vs_clip_pct_mean")),
                    _verdict(r, "dp_minus_clip_kpa"),
                ],
            )
            for r in rows
        ]
        for p, rows in _tables(per, "clip").items()
        if rows
    }
    setup = first["setup"]
    k, t, e = setup["facilities"], setup["rounds_T"], setup["local_steps_E"]
    ff = first["facts"]
    relative = ff.get("relative_threshold", 0.9)
    kendall = "; ".join(f"{protocol_label(p)}: {_kendall(f)}" for p, f in facts.items())
    blocks = [
        f"Means over seeds with 95 % Student-t intervals (T = {t} rounds; RMSE, std and "
        "overshoot of VPD in kPa / kPa / %, means over the fleet's facilities of the final "
        "evaluation; the median and worst facility of each seed's fleet, averaged over "
        "seeds). Energy reduction is against Local-Only on the same seed (same fleet and "
        "weather). The joint epsilon is what each facility spent (Local-Only, Centralized "
        "and Current-TL: no DP).",
        f"Centralized trains one model on the pooled training data of all {k} facilities for "
        f"K T E = {k * t * e} SGD steps of batch {setup['batch_size_B']} (lr {setup['lr']:g}, "
        "Poisson batches, MSE: the federated methods' own trainer), as many minibatches as the "
        "whole federated fleet draws over the run but applied in sequence to one model, with "
        "no DP noise, no client drift and no aggregation loss: an upper bound on what sharing "
        "data buys one shared model, not on personalisation (it has none). Current-TL "
        f"pre-trains, for each facility, on the other {k - 1} facilities' pooled data for "
        f"{(k - 1) * t * e} steps and fine-tunes every parameter on its own data for {t * e} "
        "steps (what Local-Only trains in all). Both pool raw data: no DP.",
        side_by_side(
            ["method", "RMSE paper"],
            ["RMSE ours", "verdict", "median facility", "worst facility"],
            quality,
        ),
        side_by_side(
            ["method", "energy red. paper %"],
            ["std VPD", "overshoot %", "energy kWh/m²/d", "energy red. %", "joint eps"],
            energy,
        ),
        "**Convergence** on the per-round closed-loop evaluation window (the validation days "
        "each facility evaluates the model it received on): the fleet-mean RMSE of the "
        f"round-0 model; rounds to the paper's {ff.get('threshold_kpa', 0.1):g} kPa (median "
        f"over seeds, '> T' if never); rounds to {relative:g} x the run's own round-0 RMSE "
        "(a threshold relative to where the run started); rounds to 90 % of the run's best "
        "improvement over the round-0 model (mean over seeds).",
        side_by_side(
            ["method", "rounds paper"],
            [
                "round-0 RMSE",
                f"rounds to {ff.get('threshold_kpa', 0.1):g} kPa",
                f"rounds to {relative:g} x round 0",
                "rounds to 90 % gain",
            ],
            convergence,
        ),
        "**Seed stability.** Kendall's W of the methods' ranking by fleet-mean RMSE over the "
        f"seeds (1: every seed ranks alike, 0: no agreement): {kendall}. Per method: its mean "
        "rank (1 = lowest RMSE); HierFedCEA minus the method, the paired difference of "
        "fleet-mean RMSE by seed (kPa, 95 % t interval) and its verdict; the Wilcoxon p of "
        f"per-facility RMSE paired by (seed, facility); the same against {against}.",
        side_by_side(
            ["method"],
            [
                "mean rank",
                "HierFedCEA - method",
                "verdict",
                "Wilcoxon p",
                f"method - {against}",
                f"Wilcoxon p vs {against}",
            ],
            stability,
        ),
    ]
    if clip:
        blocks += [
            "**Clip-only controls**: each method trained with the same per-example clipping "
            "and sampling and no noise. Main - clip is paired by seed (kPa, 95 % t interval): "
            "for the DP methods the cost of the noise alone; Local-Only and the pooled "
            "baselines add no noise in their main row, so theirs is what clipping itself does "
            "to them (with the sign reversed).",
            side_by_side(
                ["method"], ["RMSE clip-only", "main - clip", "main vs clip", "verdict"], clip
            ),
        ]
    return _section("Table II: federation benefit", blocks, figs, prefix, per)


# ---------------------------------------------------------------------------- sweeps
def _heterogeneity(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    ref = paper["heterogeneity"]
    levels = ref["levels"]
    rmse: dict[str, Rows] = {}
    for p, rows in _tables(per, "main").items():
        rmse[p] = []
        for r in rows:
            m, level = r["method"], r["heterogeneity"]
            figure = ref["rmse_from_figure"].get(m, [])
            i = levels.index(level) if level in levels else -1
            paper_value = figure[i] if 0 <= i < len(figure) else None
            rmse[p].append(
                (
                    [m, level, "-" if paper_value is None else f"{paper_value}"],
                    [ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"])],
                )
            )
    degradation: dict[str, Rows] = {
        p: [
            (
                [m, f"{ref['degradation_pct_text'].get(m, '-')}"],
                [
                    ci(d["degradation_pct_mean"], d["degradation_pct_ci95"], 1),
                    paired_interval(d, "hierfedcea_minus", 1) if m != "hierfedcea" else "-",
                    _verdict(d, "hierfedcea_minus") if m != "hierfedcea" else "-",
                ],
            )
            for m, d in s.get("facts", {}).get("degradation", {}).items()
        ]
        for p, s in per.items()
    }
    blocks = [
        "Final fleet-mean RMSE of VPD (kPa) with 95 % CI, beside the paper's Fig. 2 point. "
        "Each level is its own fleet (IID: one crop, one climate zone, one equipment profile; "
        "Full: all 6 crops, 8 zones, 5 profiles).",
        side_by_side(["method", "level", "paper Fig. 2"], ["RMSE ours"], rmse),
        "Degradation = RMSE(Full) / RMSE(IID) - 1 per seed, in % (the paper's text figure "
        "beside it); HierFedCEA's degradation minus the method's, paired by seed (points, "
        "95 % t interval).",
        f"Note on the paper: {ref['inconsistency']}",
        side_by_side(
            ["method", "paper %"], ["IID -> Full %", "HierFedCEA - method", "verdict"], degradation
        ),
    ]
    return _section("Heterogeneity sweep (Fig. 2)", blocks, figs, prefix, per)


def _eps_label(r: Mapping[str, Any]) -> str:
    if r.get("clip_only"):
        return "clip-only (no noise)"
    eps = r.get("target_epsilon_joint")
    return "inf (no DP)" if r.get("no_dp") or eps is None else f"{eps:g}"


def _privacy(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    rows: dict[str, Rows] = {
        p: [
            (
                [r["method"], _eps_label(r)],
                [
                    num(r.get("epsilon_joint_rdp_mean"), 2),
                    ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
                    paired_interval(r, "delta_vs_inf_pct", 1)
                    + f"; {_verdict(r, 'delta_vs_inf_pct')}",
                    paired_interval(r, "delta_vs_clip_pct", 1)
                    + f"; {_verdict(r, 'delta_vs_clip_pct')}"
                    if "delta_vs_clip_pct_mean" in r
                    else "-",
                ],
            )
            for r in rs
        ]
        for p, rs in _tables(per, "main").items()
    }
    source = "results/<protocol>/privacy.json" if any(per) else "results/privacy.json"
    blocks = [
        "Which epsilon: the **joint** record-level guarantee of everything a facility releases "
        "over the run (both shared tiers and the noised local tier, one subsampled Gaussian "
        "per step), at delta 1e-5, calibrated before training with dp-accounting and split "
        "equally over the tiers' inverse noise variance. Per-tier budgets are not separate "
        "guarantees (docs/privacy.md). 'Spent' is what the facilities' ledgers account at the "
        "end (mean over facilities). Changes are paired by seed (%, 95 % t interval, verdict): "
        "against no DP (the total cost of privacy) and against the clip-only control (the "
        "same clipping and sampling without noise: the cost of the noise itself).",
        side_by_side(
            ["method", "target eps"],
            ["spent eps (RDP)", "RMSE kPa", "vs no DP %", "vs clip-only %"],
            rows,
        ),
        f"The paper: +{paper['privacy']['eps4_delta_kpa']} kPa "
        f"(+{paper['privacy']['eps4_delta_pct']} %) at epsilon 4, "
        f"< {paper['privacy']['eps2_max_delta_pct']:g} % at epsilon 2. "
        f"{paper['privacy']['which_epsilon']} This table is also the utility column of the "
        f"privacy report (`python -m hierfedcea.privacy.report --utility {source}`).",
    ]
    return _section("Privacy-utility sweep", blocks, figs, prefix, per)


def _coldstart(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    setup = _first(per)["setup"]
    ref = paper["coldstart"]["days"]
    rows: dict[str, Rows] = {
        p: [
            (
                [
                    r["method"],
                    f"{ref.get(r['method'], '-')}{'+' if r['method'] == 'local' else ''}",
                ],
                [
                    r["days_label"],
                    ", ".join("-" if d is None else f"{d:g}" for d in r["days_to_fraction"]),
                    ci(
                        r.get("day0_relative_performance_mean"),
                        r.get("day0_relative_performance_ci95"),
                        2,
                    ),
                ],
            )
            for r in rs
        ]
        for p, rs in _tables(per, "main").items()
    }
    first_rows = next(iter(_tables(per, "main").values()))
    newcomers = "; ".join(first_rows[0].get("newcomers", [])) if first_rows else "-"
    blocks = [
        f"Facility index {setup['newcomer_index']} of each seed's fleet joins at round "
        f"{setup['join_round']}; one round is one day ({setup['days_per_round']:g} day of new "
        "local data per round, up to the data window). **Performance** of a facility in a round "
        "= RMSE_VPD with its own oracle gains / RMSE_VPD with the model it received, both over "
        "the per-round window (1 = as good as ideal tuning; the oracle removes how hard each "
        "facility is). **Fleet-average performance** = mean performance of the other "
        "facilities under the same method in the same round. **Days to 85 %** = first day the "
        "newcomer's performance is at least 0.85 x the fleet average.",
        side_by_side(
            ["method", "paper days"],
            ["ours (median)", "per seed", "day-0 relative perf."],
            rows,
        ),
        f"Newcomers (seed order): {newcomers}.",
    ]
    return _section("Cold start", blocks, figs, prefix, per)


def _communication(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    f = _first(per)["facts"]
    rows: dict[str, Rows] = {
        p: [
            (
                [
                    r["method"],
                    str(r["payload_values"]),
                    f"{r['payload_bytes_up']} / {r['payload_bytes_down']}",
                    f"{r['payload_total_bytes'] / 1e3:.0f} KB",
                ],
                [
                    f"{num(r['flower_bytes_up_mean'], 0)} / {num(r['flower_bytes_down_mean'], 0)}",
                    f"{num(r['flower_bytes_up_min'], 0)}-{num(r['flower_bytes_up_max'], 0)}",
                    f"{r['flower_total_bytes'] / 1e6:.2f} MB",
                ],
            )
            for r in rs
        ]
        for p, rs in _tables(per, "main").items()
    }
    blocks = [
        "Per facility per round. Payload = float32 values of the shared tiers x 4 B (SCAFFOLD "
        "also moves its control variates). Flower bytes = serialized size of each message's "
        "content as Flower records it (keys, array headers and metadata included), measured "
        "in the runs. Totals for "
        f"K = {f['facilities']}, T = {f['rounds']}, up + down; the paper: 35 values, 140 B + "
        f"140 B, {f['paper_total_bytes'] / 1e3:.0f} KB.",
        side_by_side(
            ["method", "values", "payload B up/down", "payload total"],
            ["Flower B up/down (mean)", "Flower B up (min-max)", "Flower total"],
            rows,
        ),
    ]
    return _section("Communication", blocks, figs, prefix, per)


# ---------------------------------------------------------------------------- robustness
def _byzantine(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    rows: dict[str, Rows] = {
        p: [
            (
                [
                    r["method"],
                    r["attack"],
                    r.get("tiers", "shared"),
                    f"{r['fraction']:.0%} ({r['attackers']})",
                ],
                [
                    ci(r["honest_rmse_vpd_kpa_mean"], r["honest_rmse_vpd_kpa_ci95"]),
                    paired_interval(r, "change_vs_clean_pct", 1) if r["attack"] != "none" else "-",
                    num(r.get("trust_attackers"), 2) + " / " + num(r.get("trust_honest"), 2)
                    if "trust_attackers" in r
                    else "-",
                ],
            )
            for r in rs
        ]
        for p, rs in _tables(per, "main").items()
    }
    worst: dict[tuple[str, str], float] = {}
    for rs in _tables(per, "versus").values():
        for v in rs:
            key = (v["attack"], v["tiers"])
            worst[key] = max(worst.get(key, 0.0), float(v["fraction"]))
    versus: dict[str, Rows] = {
        p: [
            (
                [v["attack"], v["tiers"], f"{v['fraction']:.0%}", v["method"], v["against"]],
                [paired_interval(v, "change_diff_pct", 1), _verdict(v, "change_diff_pct")],
            )
            for v in rs
            if float(v["fraction"]) == worst[(v["attack"], v["tiers"])]
        ]
        for p, rs in _tables(per, "versus").items()
    }
    blocks = [
        "Attackers (drawn from the seed) corrupt their update before sending: sign-flip "
        "(-update), scale (x factor) or Gaussian noise, on every shared tier (`shared`), on "
        "the global tier only or on the cluster tier only. RMSE over the honest facilities' "
        "final evaluation; change vs the same method without attack, paired by seed (%, 95 % "
        "t interval). The last column is HierFedCEA's mean trust score of attackers / honest "
        "facilities over the rounds. `hierfedcea-normalized` is HierFedCEA with FLTrust's norm "
        "rescaling of tier-1 updates (`aggregation.trust-normalize`). The paper asserts this "
        "robustness and shows nothing.",
        side_by_side(
            ["method", "attack", "tiers", "attackers"],
            ["honest RMSE kPa", "vs clean %", "trust att./honest"],
            rows,
        ),
    ]
    if any(versus.values()):
        blocks += [
            "At the largest fraction of each attack: the HierFedCEA method's change vs clean "
            "minus the other method's, paired by seed (points; below zero: HierFedCEA "
            "degrades less).",
            side_by_side(
                ["attack", "tiers", "fraction", "method", "against"],
                ["difference of changes", "verdict"],
                versus,
            ),
        ]
    return _section("Byzantine robustness", blocks, figs, prefix, per)


def _per_seed(values: list[Any], t: Any) -> str:
    return ", ".join(f"> {t}" if v is None else str(v) for v in values)


def _ablations(
    per: PerProtocol,
    paper: dict[str, Any],
    figs: Mapping[str, list[str]],
    prefix: str,
    claims: Claims,
) -> str:
    first = _first(per)
    full = first["facts"].get("full", "hierfedcea")
    relative = first["facts"].get("relative_threshold", 0.9)
    quality: dict[str, Rows] = {}
    moves: dict[str, Rows] = {}
    for p, rs in _tables(per, "main").items():
        t = per[p]["setup"].get("rounds_T")
        quality[p] = [
            (
                [r["method"]],
                [
                    ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
                    paired_interval(r, "vs_full_kpa") if r["method"] != full else "-",
                    _verdict(r, "vs_full_kpa") if r["method"] != full else "-",
                    pvalue(r.get(f"wilcoxon_vs_{full}_p")),
                ],
            )
            for r in rs
        ]
        moves[p] = [
            (
                [r["method"]],
                [
                    ci(r.get("moves_mean"), r.get("moves_ci95"), 1) if "moves" in r else "-",
                    ci(r.get("flip_backs_mean"), r.get("flip_backs_ci95"), 1)
                    if "flip_backs" in r
                    else "-",
                    _per_seed(r.get("rounds_to_threshold", []), t),
                    _per_seed(r.get("rounds_to_relative", []), t),
                ],
            )
            for r in rs
        ]
    blocks = [
        "HierFedCEA without trust weighting (tier 1 weighted by n_k), without cluster "
        "refinement (crop-family clusters only), with flat tiers (all 36 parameters global), "
        "without the proximal term, and the refinement variant (ours, not the paper's) beside "
        f"the paper's rule. Difference from full {full} paired by seed (kPa, 95 % t interval, "
        "verdict); Wilcoxon of per-facility RMSE paired by (seed, facility).",
        side_by_side(["variant"], ["RMSE kPa", f"minus {full}", "verdict", "Wilcoxon p"], quality),
        "Refinement per run (mean over seeds, 95 % CI): *moves* = cluster reassignments, "
        "*flip-backs* = moves of a facility into a cluster it had left earlier in the run; "
        f"rounds to the threshold (0.10 kPa) and to {relative:g} x the round-0 RMSE, per seed.",
        side_by_side(
            ["variant"],
            [
                "moves / run",
                "flip-backs / run",
                "rounds to 0.10 kPa",
                f"rounds to {relative:g} x round 0",
            ],
            moves,
        ),
    ]
    return _section("Ablations", blocks, figs, prefix, per)


Section = Callable[[PerProtocol, dict[str, Any], Mapping[str, list[str]], str, Claims], str]

#: Section writers, in report order.
SECTIONS: dict[str, Section] = {
    "table2": _table2,
    "heterogeneity": _heterogeneity,
    "privacy": _privacy,
    "coldstart": _coldstart,
    "communication": _communication,
    "byzantine": _byzantine,
    "ablations": _ablations,
}
