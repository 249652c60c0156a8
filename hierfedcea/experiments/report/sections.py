"""The report's sections: what was simulated, and one section per experiment."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hierfedcea.experiments.report.claims import Claim
from hierfedcea.experiments.report.format import ci, num, pct, pvalue, table
from hierfedcea.progress import format_seconds

__all__ = ["SECTIONS", "methods_section", "setup_section", "verdict_rules"]

Summaries = dict[str, dict[str, Any]]


def verdict_rules() -> str:
    """How the verdicts are decided."""
    return (
        "**reproduced**: our measurement supports the claim (a comparison in the same "
        "direction with two-sided Wilcoxon signed-rank p < 0.05 over per-facility values "
        "paired by seed and facility, or a figure within the stated tolerance); "
        "**not reproduced**: it contradicts the claim (opposite direction, no significant "
        "difference where the paper reports one, a target not reached); **differs**: the "
        "claim holds qualitatively but the magnitude is clearly different, or the figure is "
        "an absolute value of the paper's own simulator."
    )


def _day_span(start: int, days: float) -> str:
    import datetime as dt

    first = dt.date(2001, 1, 1) + dt.timedelta(days=int(start))
    last = first + dt.timedelta(days=max(float(days) - 1.0, 0.0))
    return f"{first:%d %b} to {last:%d %b}"


def setup_section(s: Summaries) -> str:
    """What was simulated and how long it took."""
    setups = {k: v["setup"] for k, v in s.items() if k != "_run" and v.get("setup")}
    if not setups:
        return ""
    first = setups.get("table2") or next(iter(setups.values()))
    lines = [
        "## What was simulated",
        "",
        f"* Fleet: {first['facilities']} facilities of {first['zones_per_facility']} climate zones "
        f"each, simulated at a {first['sim_step_s']:g}-s step; "
        f"heterogeneity `{first['heterogeneity']}` "
        "unless the experiment varies it. Each facility trains on a "
        f"{first['data_window_days']:g}-day window of its own data (time-ordered, last "
        f"{first['val_fraction']:.0%} held out).",
        f"* Training: T = {first['rounds_T']} rounds, E = {first['local_steps_E']} local steps, "
        f"B = {first['batch_size_B']}, lr = {first['lr']:g}, proximal mu = {first['prox_mu']:g} "
        "where the method has the term; record-level DP-SGD "
        f"(`{first['privacy_mode']}`) calibrated before training to per-tier targets "
        f"{first['privacy_targets']['global']:g} / {first['privacy_targets']['cluster']:g} "
        f"(local tier noised at {first['privacy_targets']['local']:g}) at delta "
        f"{first['privacy_delta']:g} for every federated method unless the experiment varies it.",
        f"* Final evaluation: the deployed models in closed loop for {first['final_eval_days']:g} "
        f"days from day {first['final_eval_start_day_of_year']} of the year "
        f"({_day_span(first['final_eval_start_day_of_year'], first['final_eval_days'])} of a "
        "simulated year, each facility's own climate zone), every zone, weather and disturbances "
        "seeded per facility, identical for every method of a seed.",
        f"* Per-round evaluation: each facility runs the model it received for "
        f"{first['round_eval_hours']:g} h from midnight of day "
        f"{first['round_eval_start_day_of_year']} (the same window, weather and noise every "
        "round; the first hour or quarter of the run is warm-up and not scored; facilities "
        "switch their lights on at 0, 6, 12 or 18 h, so the window holds day-time control for "
        "some and night-time control for others); this gives the convergence curves, rounds "
        "to the threshold and the cold-start curves.",
    ]
    differing = {
        k: v
        for k, v in setups.items()
        if (v["final_eval_days"], v["rounds_T"], v["facilities"])
        != (first["final_eval_days"], first["rounds_T"], first["facilities"])
    }
    for name, v in differing.items():
        lines.append(
            f"* `{name}` differs: {v['facilities']} facilities, T = {v['rounds_T']}, final "
            f"evaluation {v['final_eval_days']:g} days."
        )
    run = s.get("_run", {})
    runs = run.get("runs", {})
    if runs:
        lines += [
            "",
            "Wall time on this 2-core machine (Flower simulation engine, 2 Ray workers):",
            "",
            table(
                ["run", "kind", "jobs", "facilities", "wall time"],
                [
                    [
                        name,
                        r.get("kind", ""),
                        str(r.get("jobs", "")),
                        str(r.get("num_facilities", "-")),
                        format_seconds(float(r.get("wall_seconds", 0.0))),
                    ]
                    for name, r in runs.items()
                ],
            ),
            "",
            f"Total: {format_seconds(float(run.get('total_run_seconds', 0.0)))} for "
            f"{run.get('jobs', '?')} jobs.",
        ]
        per_experiment = run.get("experiment_seconds", {})
        if per_experiment:
            lines += [
                "",
                "Per experiment (busy time of the runs that made the results in use; shared "
                "jobs count for each experiment that uses them): "
                + "; ".join(
                    f"{name} {format_seconds(float(sec))}" for name, sec in per_experiment.items()
                )
                + ".",
            ]
    lines += _state_audit_lines(run.get("state_audit"))
    return "\n".join(lines)


def _state_audit_lines(audit: dict[str, Any] | None) -> list[str]:
    """The lost-state-update audit (hierfedcea.experiments.integrity) as a paragraph + table."""
    if not audit:
        return []
    total = audit.get("total", {})
    lines = [
        "",
        "State integrity (`hierfedcea.experiments.integrity`): a facility's reply repeats its "
        "cumulative local-step count when the previous round's update of its `context.state` "
        "(local tier, privacy ledger) was lost; Flower's simulation engine loses one when two "
        "messages of one facility are in flight at once (runs made before `engine.window` "
        "defaulted to 1). "
        f"Lost: {total.get('lost', 0)} of {total.get('facility_rounds', 0)} facility-rounds "
        f"in {total.get('jobs_affected', 0)} of {total.get('jobs', 0)} federated jobs; at "
        f"most {total.get('max_lost_per_facility', 0)} per facility, which is how many rounds "
        "that facility's reported epsilon leaves out.",
    ]
    if total.get("lost", 0):
        rows = [
            [
                name,
                str(a["jobs"]),
                str(a["facility_rounds"]),
                str(a["lost"]),
                f"{100.0 * a['lost'] / max(1, a['facility_rounds']):.2f}",
                str(a["max_lost_per_facility"]),
            ]
            for name, a in audit.get("runs", {}).items()
        ]
        lines += [
            "",
            table(
                ["run", "jobs", "facility-rounds", "lost", "lost %", "max per facility"],
                rows,
            ),
        ]
    return lines


def _section(
    title: str, blocks: list[str], figs: list[str], prefix: str, summary: dict[str, Any]
) -> str:
    """``## title``, the blocks (paragraphs, tables), the figures, the missing jobs."""
    parts = [f"## {title}", *blocks, _figs(figs, prefix)]
    return "\n\n".join(p for p in parts if p) + _missing(summary)


#: What each baseline is and where it comes from (the paper's section VII-B list).
_METHOD_NOTES: dict[str, tuple[str, str]] = {
    "local": ("nothing shared; each facility trains its own model", "Local-Only"),
    "centralized": ("raw data pooled; one model (see Table II)", "upper bound"),
    "current-tl": ("raw data pooled; pre-train on the others, fine-tune", "deployed system"),
    "fedavg": ("all 36 parameters averaged (Flower FedAvg)", "McMahan et al. 2017"),
    "fedprox": ("FedAvg + proximal term mu = 0.01 (Flower FedProx)", "Li et al. 2020"),
    "scaffold": ("FedAvg + control variates c, c_k (option II)", "Karimireddy et al. 2020"),
    "perfedavg": ("first-order MAML steps; deploys after one local step", "Fallah et al. 2020"),
    "fedper": ("output layer personal, the rest averaged", "Arivazhagan et al. 2019"),
    "hierfedcea": ("tier 1 trust-weighted, tier 2 per crop cluster, tier 3 local", "the paper"),
    "krum": ("one update chosen by Krum (Flower Krum)", "Blanchard et al. 2017"),
    "fedmedian": ("coordinate-wise median (Flower FedMedian)", "Yin et al. 2018"),
    "fedtrimmedavg": ("coordinate-wise trimmed mean, beta 0.2 (Flower)", "Yin et al. 2018"),
}


def methods_section() -> str:
    """The methods compared: what each shares and its source."""
    from hierfedcea.methods import METHODS

    rows = []
    for name, (what, source) in _METHOD_NOTES.items():
        spec = METHODS.get(name)
        local = spec.client if spec is not None else "pooled (no Flower)"
        prox = "yes" if spec is not None and spec.prox else "no"
        rows.append([name, what, local, prox, source])
    return "\n\n".join(
        [
            "## Methods",
            "Every method trains the same 7-3-3 PID MLP from the same round-0 model with the "
            "same local trainer (E SGD steps of batch B, lr, Poisson batches, MSE on scaled "
            "gains) and is evaluated by the same closed-loop simulation; the federated ones "
            "run through Flower's simulation engine, many jobs multiplexed in one `flwr run`.",
            table(["method", "what is shared", "facility algorithm", "proximal", "source"], rows),
        ]
    )


def _figs(figures: list[str], prefix: str) -> str:
    return "\n\n".join(f"![{f}]({prefix}/{f})" for f in figures)


def _claims_of(claims: list[Claim], experiment: str) -> list[Claim]:
    return [c for c in claims if c.experiment == experiment]


def _missing(summary: dict[str, Any]) -> str:
    missing = summary.get("missing") or []
    if not missing:
        return ""
    return "\n\n**Missing jobs** (not in the tables): " + "; ".join(missing[:20])


def _table2(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    t2 = s["table2"]
    ref = paper["table2"]["methods"]
    verdicts = {c.key[len("rmse-") :]: c.verdict for c in claims if c.key.startswith("rmse-")}
    against = t2["facts"].get("wilcoxon_against", "current-tl")
    rows = []
    for r in t2["tables"].get("main", []):
        p = ref.get(r["method"], {})
        rows.append(
            [
                r["method"],
                f"{p.get('rmse', '-')}",
                ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
                verdicts.get(r["method"], "-"),
                ci(r["std_vpd_kpa_mean"], r["std_vpd_kpa_ci95"]),
                ci(r["overshoot_pct_mean"], r["overshoot_pct_ci95"], 1),
                num(r["energy_kwh_m2_day_mean"], 2),
                "-" if p.get("energy_reduction_pct") is None else f"{p['energy_reduction_pct']}",
                ci(r["energy_reduction_pct_mean"], r["energy_reduction_pct_ci95"], 1),
                "-" if p.get("rounds") is None else str(p["rounds"]),
                str(r.get("rounds_label", "-")),
                ci(r.get("rounds_to_90pct_gain_mean"), r.get("rounds_to_90pct_gain_ci95"), 0),
                ci(r["worst_rmse_vpd_kpa_mean"], r["worst_rmse_vpd_kpa_ci95"]),
                ci(r.get("median_rmse_vpd_kpa_mean"), r.get("median_rmse_vpd_kpa_ci95")),
                pvalue(r.get(f"wilcoxon_vs_{against}_p")),
                num(r["epsilon_joint_rdp_mean"], 1),
            ]
        )
    header = [
        "method",
        "RMSE paper",
        "RMSE ours",
        "RMSE verdict",
        "std VPD",
        "overshoot %",
        "energy kWh/m²/d",
        "energy red. paper %",
        "energy red. ours %",
        "rounds paper",
        "rounds ours",
        "rounds to 90 % gain",
        "worst facility RMSE",
        "median facility RMSE",
        f"Wilcoxon p vs {against}",
        "joint eps (RDP)",
    ]
    facts = t2["facts"]
    setup = t2["setup"]
    k, t, e = setup["facilities"], setup["rounds_T"], setup["local_steps_E"]
    pooled_note = (
        f"Centralized trains one model on the pooled training data of all {k} facilities for "
        f"K T E = {k * t * e} SGD steps of batch {setup['batch_size_B']} (lr {setup['lr']:g}, "
        "Poisson batches, MSE: the federated methods' own trainer), as many minibatches as the "
        "whole federated fleet draws over the run but applied in sequence to one model, with "
        "no DP noise, no client drift and no aggregation loss: an upper bound on what sharing "
        "data buys one shared model, not on personalisation (it has none). Current-TL "
        f"pre-trains, for each facility, on the other {k - 1} facilities' pooled data for "
        f"{(k - 1) * t * e} steps and fine-tunes every parameter on its own data for {t * e} "
        "steps (what Local-Only trains in all). Both pool raw data: no DP."
    )
    blocks = [
        f"Means over seeds with 95 % Student-t intervals (`{t2['setup']['rounds_T']}` rounds; "
        "RMSE, std and overshoot of VPD in kPa / kPa / %, means over the fleet's facilities of "
        "the final evaluation). Energy reduction is against Local-Only on the same seed (same "
        "fleet and weather). *Rounds* = first model round whose per-round fleet-mean RMSE is "
        f"below {facts.get('threshold_kpa', 0.1):g} kPa (median over seeds; '> T' if no model "
        "got there); *rounds to 90 % gain* = first model round that made 90 % of the run's "
        "best improvement over the round-0 model (mean over seeds). The Wilcoxon test pairs "
        "each facility's final RMSE under the method and "
        f"under {against} on the same seed ({len(t2['tables']['main'][0].get('seeds', []))} "
        "seeds x all facilities). The last column is the joint epsilon each facility spent "
        "(Local-Only, Centralized and Current-TL: no DP).",
        pooled_note,
        table(header, rows),
    ]
    return _section("Table II: federation benefit", blocks, figs, prefix, t2)


def _heterogeneity(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    h = s["heterogeneity"]
    ref = paper["heterogeneity"]
    levels = h["facts"].get("levels", [])
    by = {(r["method"], r["heterogeneity"]): r for r in h["tables"].get("main", [])}
    methods = list(dict.fromkeys(r["method"] for r in h["tables"].get("main", [])))
    rows = []
    for m in methods:
        figure = ref["rmse_from_figure"].get(m, [None] * len(levels))
        rows.append(
            [m]
            + [
                f"{ci(by[(m, lv)]['rmse_vpd_kpa_mean'], by[(m, lv)]['rmse_vpd_kpa_ci95'])} "
                f"({figure[i] if i < len(figure) and figure[i] is not None else '-'})"
                if (m, lv) in by
                else "-"
                for i, lv in enumerate(levels)
            ]
            + [
                ci(
                    h["facts"]["degradation"][m]["degradation_pct_mean"],
                    h["facts"]["degradation"][m]["degradation_pct_ci95"],
                    1,
                )
                + f" ({ref['degradation_pct_text'].get(m, '-')})"
            ]
        )
    blocks = [
        "Final fleet-mean RMSE of VPD (kPa), ours with 95 % CI and, in brackets, the paper's "
        "Fig. 2 point. Each level is its own fleet (IID: one crop, one climate zone, one "
        "equipment profile; Full: all 6 crops, 8 zones, 5 profiles). Degradation = RMSE(Full) / "
        "RMSE(IID) - 1 per seed (paper's text figure in brackets).",
        f"Note on the paper: {ref['inconsistency']}",
        table(["method", *levels, "IID -> Full %"], rows),
    ]
    return _section("Heterogeneity sweep (Fig. 2)", blocks, figs, prefix, h)


def _privacy(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    p = s["privacy"]
    rows = []
    for r in p["tables"].get("main", []):
        eps = r["target_epsilon_joint"]
        rows.append(
            [
                "inf (no DP)" if r.get("no_dp") or eps is None else f"{eps:g}",
                num(r.get("epsilon_joint_rdp_mean"), 2),
                num(r.get("epsilon_joint_pld_mean"), 2),
                ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
                ci(r.get("delta_vs_inf_kpa_mean"), r.get("delta_vs_inf_kpa_ci95"), 4),
                pct(r.get("delta_vs_inf_pct_mean")),
                pvalue(r.get("wilcoxon_vs_inf_p")),
            ]
        )
    blocks = [
        "Which epsilon: the **joint** record-level guarantee of everything a facility releases "
        "over the run (both shared tiers and the noised local tier, one subsampled Gaussian "
        "per step), at delta 1e-5, calibrated before training with dp-accounting and split "
        "equally over the tiers' inverse noise variance. Per-tier budgets are not separate "
        "guarantees (docs/privacy.md). 'Spent' is what the facilities' ledgers account at the "
        "end (mean over facilities). The utility cost is paired by seed; the Wilcoxon test "
        "pairs per-facility RMSE with the no-DP run.",
        table(
            [
                "target eps",
                "spent eps (RDP)",
                "spent eps (PLD)",
                "RMSE kPa",
                "vs inf kPa",
                "vs inf %",
                "Wilcoxon p",
            ],
            rows,
        ),
        f"The paper: +{paper['privacy']['eps4_delta_kpa']} kPa "
        f"(+{paper['privacy']['eps4_delta_pct']} %) at epsilon 4, "
        f"< {paper['privacy']['eps2_max_delta_pct']:g} % at epsilon 2. "
        f"{paper['privacy']['which_epsilon']} This table is also the utility column of the "
        "privacy report (`python -m hierfedcea.privacy.report --utility "
        "results/privacy.json`).",
    ]
    return _section("Privacy-utility sweep", blocks, figs, prefix, p)


def _coldstart(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    c = s["coldstart"]
    setup = c["setup"]
    ref = paper["coldstart"]["days"]
    rows = [
        [
            r["method"],
            f"{ref.get(r['method'], '-')}{'+' if r['method'] == 'local' else ''}",
            r["days_label"],
            ", ".join("-" if d is None else f"{d:g}" for d in r["days_to_fraction"]),
            ci(r.get("day0_relative_performance_mean"), r.get("day0_relative_performance_ci95"), 2),
            "; ".join(r.get("newcomers", [])),
        ]
        for r in c["tables"].get("main", [])
    ]
    blocks = [
        f"Facility index {setup['newcomer_index']} of each seed's fleet joins at round "
        f"{setup['join_round']}; one round is one day ({setup['days_per_round']:g} day of new "
        "local data per round, up to the data window). **Performance** of a facility in a round "
        "= RMSE_VPD with its own oracle gains / RMSE_VPD with the model it received, both over "
        "the per-round window (1 = as good as ideal tuning; the oracle removes how hard each "
        "facility is). **Fleet-average performance** = mean performance of the other "
        "facilities under the same method in the same round. **Days to 85 %** = first day the "
        "newcomer's performance is at least 0.85 x the fleet average.",
        table(
            [
                "method",
                "paper days",
                "ours (median)",
                "per seed",
                "day-0 relative perf.",
                "newcomer (crop)",
            ],
            rows,
        ),
    ]
    return _section("Cold start", blocks, figs, prefix, c)


def _communication(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    c = s["communication"]
    f = c["facts"]
    rows = [
        [
            r["method"],
            str(r["payload_values"]),
            f"{r['payload_bytes_up']} / {r['payload_bytes_down']}",
            f"{num(r['flower_bytes_up_mean'], 0)} / {num(r['flower_bytes_down_mean'], 0)}",
            f"{num(r['flower_bytes_up_min'], 0)}-{num(r['flower_bytes_up_max'], 0)}",
            f"{r['payload_total_bytes'] / 1e3:.0f} KB",
            f"{r['flower_total_bytes'] / 1e6:.2f} MB",
        ]
        for r in c["tables"].get("main", [])
    ]
    blocks = [
        "Per facility per round. Payload = float32 values of the shared tiers x 4 B (SCAFFOLD "
        "also moves its control variates). Flower bytes = serialized size of each message's "
        "content as Flower records it (keys, array headers and metadata included), measured "
        "in the runs. Totals for "
        f"K = {f['facilities']}, T = {f['rounds']}, up + down; the paper: 35 values, 140 B + "
        f"140 B, {f['paper_total_bytes'] / 1e3:.0f} KB.",
        table(
            [
                "method",
                "values",
                "payload B up/down",
                "Flower B up/down (mean)",
                "Flower B up (min-max)",
                "payload total",
                "Flower total",
            ],
            rows,
        ),
    ]
    return _section("Communication", blocks, figs, prefix, c)


def _byzantine(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    b = s["byzantine"]
    rows = []
    for r in b["tables"].get("main", []):
        rows.append(
            [
                r["method"],
                r["attack"],
                f"{r['fraction']:.0%} ({r['attackers']})",
                ci(r["honest_rmse_vpd_kpa_mean"], r["honest_rmse_vpd_kpa_ci95"]),
                pct(r.get("change_vs_clean_pct_mean")),
                num(r.get("trust_attackers"), 2) + " / " + num(r.get("trust_honest"), 2)
                if "trust_attackers" in r
                else "-",
            ]
        )
    blocks = [
        "Attackers (drawn from the seed) corrupt their shared-tier update before sending: "
        "sign-flip (-update), scale (x factor) or Gaussian noise. RMSE over the honest "
        "facilities' final evaluation; change vs the same method without attack on the same "
        "seed. The last column is HierFedCEA's mean trust score of attackers / honest "
        "facilities over the rounds. The paper asserts this robustness and shows nothing.",
        table(
            ["method", "attack", "attackers", "honest RMSE kPa", "vs clean", "trust att./honest"],
            rows,
        ),
    ]
    return _section("Byzantine robustness", blocks, figs, prefix, b)


def _ablations(
    s: Summaries, paper: dict[str, Any], figs: list[str], prefix: str, claims: list[Claim]
) -> str:
    a = s["ablations"]
    full = a["facts"].get("full", "hierfedcea")
    t = a["setup"].get("rounds_T")
    rows = [
        [
            r["method"],
            ci(r["rmse_vpd_kpa_mean"], r["rmse_vpd_kpa_ci95"]),
            pct(r.get("change_vs_full_pct_mean")),
            pvalue(r.get(f"wilcoxon_vs_{full}_p")),
            ci(r["worst_rmse_vpd_kpa_mean"], r["worst_rmse_vpd_kpa_ci95"]),
            ", ".join(f"> {t}" if v is None else str(v) for v in r["rounds_to_threshold"]),
        ]
        for r in a["tables"].get("main", [])
    ]
    blocks = [
        "HierFedCEA without trust weighting (tier 1 weighted by n_k), without cluster "
        "refinement (crop-family clusters only), with flat tiers (all 36 parameters global) "
        "and without the proximal term. Wilcoxon against full HierFedCEA, paired by (seed, "
        "facility); rounds to the threshold per seed.",
        table(
            [
                "variant",
                "RMSE kPa",
                f"vs {full}",
                "Wilcoxon p",
                "worst facility",
                "rounds per seed",
            ],
            rows,
        ),
    ]
    return _section("Ablations", blocks, figs, prefix, a)


#: Section writers, in report order.
SECTIONS: dict[str, Callable[[Summaries, dict[str, Any], list[str], str, list[Claim]], str]] = {
    "table2": _table2,
    "heterogeneity": _heterogeneity,
    "privacy": _privacy,
    "coldstart": _coldstart,
    "communication": _communication,
    "byzantine": _byzantine,
    "ablations": _ablations,
}
