"""The report's opening: protocols, what was simulated, the profile's budget, wall times, audit.

Every number comes from the summaries (``run.json`` and each experiment's ``setup``).
"""

from __future__ import annotations

import datetime as dt
from typing import Any

from hierfedcea.experiments.report.format import table
from hierfedcea.experiments.summarize import SummarySet
from hierfedcea.progress import format_seconds

__all__ = [
    "budget_section",
    "methods_section",
    "protocol_label",
    "protocols_section",
    "setup_section",
    "verdict_rules",
]


def protocol_label(protocol: str) -> str:
    """How a protocol is named in the text (the unnamed one is "this run")."""
    return f"`{protocol}`" if protocol else "this run"


def verdict_rules() -> str:
    """How the verdicts are decided."""
    return (
        "**no difference measured**: a pairwise claim (a method against another, a setting "
        "against its reference) whose paired difference has a 95 % interval that contains "
        "zero; it is never reported as a win or a loss. Pairs are *seeds*: a seed draws the "
        "fleet, the round-0 model, the data and the noise, so two methods' jobs of one seed "
        "differ only by the method, and the facilities of one seed share one model (pairing "
        "them as independent (seed, facility) pairs would overstate the evidence); the "
        "interval is Student's t over the per-seed differences (with 2-5 seeds a bootstrap "
        "would under-cover). The per-facility Wilcoxon p, what the paper reports, is shown "
        "beside it and not used. **reproduced**: an interval on the claimed side of zero, or "
        "a figure within the stated tolerance; **not reproduced**: an interval on the other "
        "side, a measured difference where the paper reports equivalence, a target not "
        "reached; **differs**: the claim holds qualitatively but the magnitude is clearly "
        "different, or the figure is an absolute value of the paper's own simulator. Every "
        "protocol is judged on its own runs."
    )


def _overrides_text(overrides: dict[str, Any]) -> str:
    if not overrides:
        return "no overrides (the code's defaults)"
    return ", ".join(f"`{k}={v}`" for k, v in overrides.items())


def protocols_section(s: SummarySet) -> str:
    """Which protocols the runs used, and what each sets."""
    names = [p for p in s.names if p]
    if not names:
        return ""
    declared = s.run.get("protocols", {})
    lines = ["## Protocols", ""]
    lines += [f"* `{p}`: {_overrides_text(declared.get(p, {}))}" for p in names]
    missing = [p for p in declared if p and p not in names]
    if missing:
        lines.append(f"* declared but without results: {', '.join(f'`{p}`' for p in missing)}")
    if len(names) > 1:
        lines += ["", "Every table shows the protocols side by side, each verdict per protocol."]
    return "\n".join(lines)


def _day_span(start: int, days: float) -> str:
    first = dt.date(2001, 1, 1) + dt.timedelta(days=int(start))
    last = first + dt.timedelta(days=max(float(days) - 1.0, 0.0))
    return f"{first:%d %b} to {last:%d %b}"


_SETUP_KEYS = (
    "facilities",
    "rounds_T",
    "local_steps_E",
    "batch_size_B",
    "lr",
    "prox_mu",
    "data_window_days",
    "final_eval_days",
    "round_eval_hours",
    "privacy_mode",
)


def _first_setup(summaries: dict[str, dict[str, Any]]) -> dict[str, Any]:
    setups = {k: v["setup"] for k, v in summaries.items() if v.get("setup")}
    if not setups:
        return {}
    found: dict[str, Any] = setups.get("table2") or next(iter(setups.values()))
    return found


def setup_section(s: SummarySet) -> str:
    """What was simulated (the first protocol's Table II), and how the others differ."""
    names = s.names
    if not names:
        return ""
    per = {p: s.protocols[p] for p in names}
    first = _first_setup(per[names[0]])
    if not first:
        return ""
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
        "to the thresholds and the cold-start curves.",
    ]
    if names[0]:
        lines[2] = f"* Protocol {protocol_label(names[0])}. " + lines[2][2:]
    for p in names[1:]:
        other = _first_setup(per[p])
        changed = [
            f"{k} {first.get(k)} -> {other.get(k)}"
            for k in _SETUP_KEYS
            if other and other.get(k) != first.get(k)
        ]
        lines.append(
            f"* Protocol {protocol_label(p)} differs in: {'; '.join(changed)}."
            if changed
            else f"* Protocol {protocol_label(p)}: the same settings as listed (what it changes "
            "is not in this list; see Protocols)."
        )
    return "\n".join(lines)


def budget_section(s: SummarySet) -> str:
    """The profile's settings per experiment and protocol, its budget, and the wall times."""
    run = s.run
    budget = run.get("budget", {})
    lines: list[str] = []
    if budget:
        rows = []
        for experiment, protocols in budget.get("experiments", {}).items():
            for protocol, e in protocols.items():
                rows.append(
                    [
                        experiment,
                        protocol or "-",
                        ", ".join(str(x) for x in e.get("seeds", [])),
                        "/".join(str(x) for x in e.get("facilities", [])),
                        "/".join(str(x) for x in e.get("rounds", [])),
                        "/".join(str(x) for x in e.get("local_steps", [])),
                        "/".join(f"{x:g}" for x in e.get("round_eval_hours", [])) or "-",
                        "/".join(f"{x:g}" for x in e.get("final_eval_days", [])),
                        str(e.get("jobs", 0)),
                        str(e.get("own_jobs", 0)),
                        f"{e.get('own_facility_rounds', 0):,.0f}",
                        f"{e.get('own_final_eval_facility_days', 0):,.0f}",
                    ]
                )
        total = budget.get("total", {})
        lines += [
            "## Profile and budget",
            "",
            f"Profile `{run.get('profile', '?')}`: the settings of every experiment under each "
            "protocol (from the jobs' resolved configurations) and what its jobs cost "
            "(`hierfedcea.experiments.budget`). *Own* counts the jobs charged to the "
            "experiment (a job shared with an earlier experiment is charged there), so the "
            "own columns add up to the total: "
            f"{total.get('jobs', 0)} jobs ({total.get('federated_jobs', 0)} federated, "
            f"{total.get('pooled_jobs', 0)} pooled), "
            f"{total.get('facility_rounds', 0):,.0f} facility-rounds, "
            f"{total.get('round_eval_facility_days', 0):,.0f} facility-days of per-round and "
            f"{total.get('final_eval_facility_days', 0):,.0f} of final evaluation.",
            "",
            table(
                [
                    "experiment",
                    "protocol",
                    "seeds",
                    "K",
                    "T",
                    "E",
                    "round eval h",
                    "final eval d",
                    "jobs",
                    "own jobs",
                    "own facility-rounds",
                    "own final facility-days",
                ],
                rows,
            ),
        ]
    lines += _wall_times(run)
    lines += _state_audit_lines(run.get("state_audit"))
    return "\n".join(lines)


def _wall_times(run: dict[str, Any]) -> list[str]:
    runs = run.get("runs", {})
    if not runs:
        return []
    lines = [
        "",
        "Wall time on this 2-core machine (Flower simulation engine, 2 Ray workers), per run:",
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
    per_protocol = run.get("protocol_experiment_seconds") or {"": run.get("experiment_seconds")}
    for protocol, seconds in per_protocol.items():
        if seconds:
            where = f" under `{protocol}`" if protocol else ""
            lines += [
                "",
                f"Per experiment{where} (busy time of the runs that made the results in use; "
                "shared jobs count for each experiment that uses them, and a run that holds "
                "jobs of several protocols counts for each): "
                + "; ".join(f"{name} {format_seconds(float(t))}" for name, t in seconds.items())
                + ".",
            ]
    return lines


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
    by_protocol = {p: a for p, a in audit.get("protocols", {}).items() if p}
    if len(by_protocol) > 1:
        lines[-1] += " Per protocol: " + "; ".join(
            f"`{p}` {a.get('lost', 0)} of {a.get('facility_rounds', 0)}"
            for p, a in by_protocol.items()
        )
        lines[-1] += "."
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
            "run through Flower's simulation engine, many jobs multiplexed in one `flwr run`. "
            "A *clip-only* control of a method trains it with the same per-example clipping "
            "and sampling as its DP-SGD run and no noise (the pooled baselines, which add no "
            "noise, clip the same way in their control), so that the utility cost of privacy "
            "is measured against clipping, not against nothing.",
            table(["method", "what is shared", "facility algorithm", "proximal", "source"], rows),
        ]
    )
