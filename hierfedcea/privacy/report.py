"""The privacy report: per-tier and joint epsilon and the noise multipliers of a configuration.

Usage::

    python -m hierfedcea.privacy.report [field=value ...] [--rounds 100] [--num-examples 10000]
        [--batch-size 64] [--local-steps 5] [--points 20] [--plot eps.png] [--json eps.json]
        [--utility results/privacy.json]
    python -m hierfedcea.privacy.report --audit [--audit-trials 1000] [--plot audit.png]
        [--json audit.json]

``field=value`` overrides any :class:`~hierfedcea.privacy.config.PrivacyConfig` field, e.g.
``mode=facility noise_global=1.0 noise_cluster=1.0`` or ``target_epsilon_joint=8``.
It calibrates the configuration for the planned run (as a facility would), then prints

1. the noise multipliers z_t and clip norms C_t of every noised tier and the joint z;
2. the epsilons after the planned rounds, joint first, RDP and PLD, beside the targets;
3. epsilon against rounds (table) and, with ``--plot``, the same as a PNG (with
   ``--utility``, a second panel: the measured RMSE of VPD against the joint epsilon).

With ``--audit`` it runs the empirical audit instead (:mod:`hierfedcea.privacy.audit`): a
server-side membership-inference attack on one facility's released update at epsilon 1, 4, 8,
16 and without DP, under secret and under seed-known noise, against the bounds the epsilon
implies (table; ``--plot``: the figure).

The utility column (RMSE of VPD against epsilon = infinity) needs federated runs: the
privacy-utility sweep of ``hierfedcea-experiments`` measures it, and ``--utility`` reads its
summary (``<run>/summary/privacy.json`` or the committed ``results/privacy.json``) into the
printed table and the JSON report.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP
from hierfedcea.privacy.accounting import JOINT, PrivacySpend
from hierfedcea.privacy.calibration import PrivacyPlan, plan_privacy
from hierfedcea.privacy.config import PrivacyConfig

__all__ = ["epsilon_curve", "load_utility", "main", "parse_overrides", "plot_curve", "report_dict"]

_TARGET_FIELDS = {
    "global": "target_epsilon_global",
    "cluster": "target_epsilon_cluster",
    "local": "target_epsilon_local",
}


def parse_overrides(items: Sequence[str]) -> PrivacyConfig:
    """Build a config from ``field=value`` strings (types from the dataclass fields)."""
    hints = typing.get_type_hints(PrivacyConfig)
    kwargs: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        if not sep or key not in hints:
            names = ", ".join(f.name for f in dataclasses.fields(PrivacyConfig))
            raise ConfigError(f"expected field=value with a field among {names}. Found {item!r}")
        hint = hints[key]
        if raw.lower() in ("none", "null", "") and type(None) in typing.get_args(hint):
            kwargs[key] = None
        elif hint is bool:
            if raw.lower() not in ("true", "false"):
                raise ConfigError(f"{key} must be true or false. Found {raw!r}")
            kwargs[key] = raw.lower() == "true"
        elif hint is str:
            kwargs[key] = raw
        elif typing.get_origin(hint) is tuple:
            kwargs[key] = tuple(float(v) for v in raw.strip("()[]").split(",") if v.strip())
        else:
            try:
                kwargs[key] = float(raw)
            except ValueError:
                raise ConfigError(f"{key} must be a number. Found {raw!r}") from None
    return PrivacyConfig(**kwargs)


def epsilon_curve(plan: PrivacyPlan, rounds: Sequence[int]) -> list[PrivacySpend]:
    """The planned epsilons after each of ``rounds`` (increasing round counts)."""
    return [plan.planned_spend(r) for r in rounds]


def _targets(plan: PrivacyPlan) -> dict[str, float | None]:
    cfg = plan.config
    out: dict[str, float | None] = {JOINT: cfg.target_epsilon_joint}
    assert plan.noise is not None
    for tier in plan.noise.tiers:
        explicit = getattr(cfg, f"noise_{tier}") is not None
        joint = cfg.target_epsilon_joint is not None
        out[tier] = None if explicit or joint else getattr(cfg, _TARGET_FIELDS[tier])
    return out


def load_utility(path: str | Path) -> list[dict[str, Any]]:
    """The utility rows of a privacy-sweep summary (its ``tables.utility``), or a bare list."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    rows = data.get("tables", {}).get("utility") if isinstance(data, dict) else data
    if not isinstance(rows, list):
        raise ConfigError(f"no utility table in {path}: expected tables.utility or a list")
    return rows


def report_dict(
    plan: PrivacyPlan,
    curve: Sequence[PrivacySpend],
    utility: Sequence[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """JSON-friendly report: plan, noise, final epsilons (joint first), curve, utility rows."""
    assert plan.noise is not None
    return {
        "config": dataclasses.asdict(plan.config),
        "sampling_rate": plan.sampling_rate,
        "steps_per_round": plan.steps_per_round,
        "rounds": plan.rounds,
        "noise": {
            JOINT: {"noise_multiplier": plan.noise.joint_noise_multiplier},
            **plan.noise.to_dict(),
        },
        "targets": _targets(plan),
        "final": curve[-1].as_dict(),
        "curve": [s.as_dict() for s in curve],
        "utility": list(utility) if utility is not None else None,  # from --utility
    }


def _plot_utility(ax: Any, utility: Sequence[dict[str, Any]]) -> None:
    """RMSE of VPD against the joint epsilon spent (RDP), eps = inf as a horizontal line."""
    finite = sorted(
        (r for r in utility if not r.get("no_dp") and r.get("epsilon_joint_rdp") is not None),
        key=lambda r: float(r["epsilon_joint_rdp"]),
    )
    xs = [float(r["epsilon_joint_rdp"]) for r in finite]
    ys = [float(r["rmse_vpd_kpa"]) for r in finite]
    errs = [float(r.get("rmse_vpd_kpa_ci95") or 0.0) for r in finite]
    ax.errorbar(xs, ys, yerr=errs, fmt="o-", color="black", capsize=3, label="DP-SGD")
    for r in utility:
        if r.get("no_dp"):
            ax.axhline(float(r["rmse_vpd_kpa"]), color="tab:green", ls="--", label="eps = inf")
    ax.set_xscale("log")
    ax.set_xlabel("joint epsilon spent (RDP)")
    ax.set_ylabel("final fleet-mean RMSE of VPD (kPa)")
    ax.set_title("utility cost (measured)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)


def plot_curve(
    curve: Sequence[PrivacySpend],
    path: str | Path,
    targets: dict[str, float | None],
    utility: Sequence[dict[str, Any]] | None = None,
) -> None:
    """Plot epsilon against rounds (joint bold, tiers thin; RDP solid, PLD dashed) to PNG.

    With ``utility`` (rows of a privacy-sweep summary) a second panel shows the measured
    RMSE of VPD against the joint epsilon spent, beside the no-DP run.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if utility:
        fig, (ax, ax_u) = plt.subplots(1, 2, figsize=(12.0, 4.2), dpi=110)
        _plot_utility(ax_u, utility)
    else:
        fig, ax = plt.subplots(figsize=(7.0, 4.2), dpi=110)
    rounds = [s.rounds for s in curve]
    colors = {JOINT: "black", "global": "tab:blue", "cluster": "tab:orange", "local": "tab:green"}
    for i, (name, _) in enumerate(curve[-1].rows()):
        width = 2.4 if name == JOINT else 1.3
        for acc, style in (("rdp", "-"), ("pld", "--")):
            ys = [getattr(s.rows()[i][1], acc) for s in curve]
            if any(v is None for v in ys):
                continue
            label = f"{name} ({acc.upper()})" + (" = guarantee" if name == JOINT else " alone")
            ax.plot(rounds, ys, style, color=colors.get(name), lw=width, label=label)
        target = targets.get(name)
        if target is not None:
            ax.axhline(target, color=colors.get(name), lw=0.8, ls=":")
    ax.set_xlabel("rounds")
    ax.set_ylabel(f"epsilon at delta = {curve[-1].delta:g}")
    ax.set_title(f"{curve[-1].mode}-level DP: joint epsilon (the guarantee) and each tier alone")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _fmt(v: float | None) -> str:
    if v is None:
        return "-"
    return "inf" if math.isinf(v) else f"{v:.3f}"


def _print(
    plan: PrivacyPlan,
    curve: Sequence[PrivacySpend],
    utility: Sequence[dict[str, Any]] | None = None,
) -> None:
    from rich.console import Console
    from rich.table import Table

    assert plan.noise is not None
    console = Console()
    cfg = plan.config
    for note in cfg.notes():
        console.print(f"[bold red]note[/bold red]: {note}")
    console.print(
        f"[bold]{cfg.mode}-level DP[/bold], delta = {cfg.delta:g}, {plan.rounds} rounds x "
        f"{plan.steps_per_round} steps at q = {plan.sampling_rate:.6g}, local tier: "
        f"{cfg.local_tier if cfg.mode == 'sample' else 'trained, never released'}"
    )
    noise = Table(title="noise multipliers")
    for col in ("tier", "C_t", "z_t", "noise std z_t C_t"):
        noise.add_column(col, justify="right")
    noise.add_row(JOINT, "-", f"{plan.noise.joint_noise_multiplier:.4f}", "-")
    for t, c, z in zip(
        plan.noise.tiers, plan.noise.clip_norms, plan.noise.noise_multipliers, strict=True
    ):
        noise.add_row(t, f"{c:g}", f"{z:.4f}", f"{z * c:.4f}")
    console.print(noise)
    targets = _targets(plan)
    final = Table(title=f"epsilon after {plan.rounds} rounds (joint = the guarantee)")
    for col in ("mechanism", "eps RDP", "eps PLD", "target"):
        final.add_column(col, justify="right")
    for name, eps in curve[-1].rows():
        label = name if name == JOINT else f"{name} alone"
        final.add_row(label, _fmt(eps.rdp), _fmt(eps.pld), _fmt(targets.get(name)))
    console.print(final)
    table = Table(title="epsilon vs rounds (RDP / PLD)")
    table.add_column("round", justify="right")
    for name, _ in curve[-1].rows():
        table.add_column(name, justify="right")
    for spend in curve:
        cells = [f"{_fmt(e.rdp)} / {_fmt(e.pld)}" for _, e in spend.rows()]
        table.add_row(str(spend.rounds), *cells)
    console.print(table)
    if not utility:
        console.print("utility (RMSE of VPD vs epsilon = inf): pass --utility <privacy.json>")
        return
    util = Table(title="utility: final fleet-mean RMSE of VPD vs epsilon = inf (measured)")
    for col in ("method", "target eps (joint)", "spent RDP / PLD", "RMSE kPa", "vs inf"):
        util.add_column(col, justify="right")
    for r in utility:
        target = "inf" if r.get("no_dp") else _fmt(r.get("target_epsilon_joint"))
        spent = f"{_fmt(r.get('epsilon_joint_rdp'))} / {_fmt(r.get('epsilon_joint_pld'))}"
        delta = r.get("delta_vs_inf_pct")
        util.add_row(
            str(r.get("method", "")),
            target,
            spent,
            _fmt(r.get("rmse_vpd_kpa")),
            "-" if delta is None else f"{delta:+.2f} %",
        )
    console.print(util)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m hierfedcea.privacy.report``."""
    parser = argparse.ArgumentParser(
        prog="python -m hierfedcea.privacy.report", description=__doc__.splitlines()[0]
    )
    parser.add_argument("overrides", nargs="*", help="PrivacyConfig field=value")
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--num-examples", type=int, default=10_000, help="records n per facility")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--local-steps", type=int, default=5)
    parser.add_argument("--num-facilities", type=int, default=None)
    parser.add_argument("--points", type=int, default=20, help="rows of the epsilon curve")
    parser.add_argument("--plot", type=Path, default=None, help="write the curve to this PNG")
    parser.add_argument("--json", type=Path, default=None, help="write the report as JSON")
    parser.add_argument(
        "--utility", type=Path, default=None, help="privacy-sweep summary (privacy.json)"
    )
    parser.add_argument("--audit", action="store_true", help="run the empirical audit")
    parser.add_argument("--audit-trials", type=int, default=1000, help="trials per world")
    parser.add_argument("--audit-examples", type=int, default=64, help="the facility's records")
    parser.add_argument("--audit-fpr", type=float, default=0.05, help="FPR of the TPR column")
    args = parser.parse_args(argv)
    if args.audit:
        return _audit(parser, args)
    try:
        cfg = parse_overrides(args.overrides)
        if cfg.mode == "none":
            raise ConfigError("mode=none has no epsilon (it is epsilon = infinity)")
        plan = plan_privacy(
            cfg,
            PAPER_TIER_MAP,
            rounds=args.rounds,
            num_examples=args.num_examples,
            batch_size=args.batch_size,
            steps_per_round=args.local_steps,
            num_facilities=args.num_facilities,
        )
        utility = load_utility(args.utility) if args.utility is not None else None
    except ConfigError as err:
        parser.error(str(err))
    points = max(1, min(args.points, plan.rounds))
    rounds = sorted({max(1, round(plan.rounds * k / points)) for k in range(1, points + 1)})
    curve = epsilon_curve(plan, rounds)
    _print(plan, curve, utility)
    if args.plot is not None:
        plot_curve(curve, args.plot, _targets(plan), utility)
        print(f"plot: {args.plot}")
    if args.json is not None:
        args.json.write_text(json.dumps(report_dict(plan, curve, utility), indent=2))
        print(f"json: {args.json}")
    return 0


def _audit(parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    from hierfedcea.privacy.audit import AuditConfig, run_audit
    from hierfedcea.privacy.audit_report import audit_report, plot_audit, print_audit

    try:
        cfg = AuditConfig(
            trials=args.audit_trials,
            num_examples=args.audit_examples,
            batch_size=args.batch_size,
            local_steps=args.local_steps,
            fpr=args.audit_fpr,
        )
    except ConfigError as err:
        parser.error(str(err))
    rows = run_audit(cfg)
    print_audit(cfg, rows)
    if args.plot is not None:
        plot_audit(cfg, rows, args.plot)
        print(f"plot: {args.plot}")
    if args.json is not None:
        args.json.write_text(json.dumps(audit_report(cfg, rows), indent=2))
        print(f"json: {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
