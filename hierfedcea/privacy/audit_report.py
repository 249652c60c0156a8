"""The audit's table and figure: ``python -m hierfedcea.privacy.report --audit``.

Prints, for every setting, the attack's true-positive rate at the chosen false-positive rate
with its Clopper-Pearson interval, beside the two bounds the release's epsilon implies, and
plots (left) the TPR against epsilon with the bounds and (right) the ROC curves under secret
noise against the mechanism's trade-off curves.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hierfedcea.privacy.audit import AuditConfig, AuditRow, eps_delta_bound, tradeoff_curve

__all__ = ["audit_report", "plot_audit", "print_audit"]


def _eps_label(row: AuditRow) -> str:
    return "no DP" if row.epsilon is None else f"{row.epsilon:g}"


def audit_report(cfg: AuditConfig, rows: Sequence[AuditRow]) -> dict[str, Any]:
    """JSON-friendly audit: the settings and one entry per row."""
    return {
        "config": {
            "epsilons": list(cfg.epsilons),
            "trials": cfg.trials,
            "num_examples": cfg.num_examples,
            "batch_size": cfg.batch_size,
            "local_steps": cfg.local_steps,
            "sampling_rate": cfg.sampling_rate,
            "lr": cfg.lr,
            "delta": cfg.delta,
            "fpr": cfg.fpr,
            "confidence": cfg.confidence,
            "seed": cfg.seed,
        },
        "rows": [r.as_dict() for r in rows],
    }


def print_audit(cfg: AuditConfig, rows: Sequence[AuditRow]) -> None:
    """The table (rich) of the attack against the bounds."""
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 132))
    console.print(
        f"[bold]audit[/bold]: server-side membership inference on one facility's release "
        f"(one round, E = {cfg.local_steps} DP-SGD steps, n = {cfg.num_examples}, "
        f"q = {cfg.sampling_rate:g}, delta = {cfg.delta:g}), {cfg.trials} trials per world, "
        f"TPR at FPR {cfg.fpr:g}, {cfg.confidence:.0%} Clopper-Pearson intervals"
    )
    table = Table(title="attack TPR vs the bound its epsilon implies")
    for col in (
        "epsilon",
        "noise",
        "z_joint",
        "TPR [CI]",
        "FPR [CI]",
        "bound (eps, delta)",
        "bound trade-off",
        "verdict",
    ):
        table.add_column(col, justify="right")
    for r in rows:
        verdict = "BREAKS the bound" if r.violates else "within"
        if r.epsilon is None:
            verdict = "no guarantee"
        table.add_row(
            _eps_label(r),
            r.noise,
            "-" if r.noise_multiplier is None else f"{r.noise_multiplier:.3f}",
            f"{r.tpr:.3f} [{r.tpr_ci[0]:.3f}, {r.tpr_ci[1]:.3f}]",
            f"{r.fpr:.3f} [{r.fpr_ci[0]:.3f}, {r.fpr_ci[1]:.3f}]",
            f"{r.bound_eps_delta:.3f}",
            f"{r.bound_tradeoff:.3f}",
            verdict,
        )
    console.print(table)
    console.print(
        "bounds at the FPR's upper confidence limit; 'BREAKS' when the TPR's lower limit is "
        "above the trade-off bound. seed-known = privacy.reproducible-noise=true: the server "
        "regenerated the noise from the seed and subtracted it."
    )


def plot_audit(cfg: AuditConfig, rows: Sequence[AuditRow], path: str | Path) -> None:
    """Two panels: TPR at the FPR against epsilon; ROC curves (secret noise) with bounds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax_roc) = plt.subplots(1, 2, figsize=(12.0, 4.6), dpi=110)
    dp_rows = [r for r in rows if r.epsilon is not None]
    epsilons = sorted({float(r.epsilon) for r in dp_rows if r.epsilon is not None})
    for noise, color, marker in (("secret", "tab:blue", "o"), ("seed-known", "tab:red", "s")):
        sel = sorted((r for r in dp_rows if r.noise == noise), key=lambda r: float(r.epsilon or 0))
        xs = [float(r.epsilon or 0) for r in sel]
        ys = [r.tpr for r in sel]
        err = np.array([[r.tpr - r.tpr_ci[0] for r in sel], [r.tpr_ci[1] - r.tpr for r in sel]])
        ax.errorbar(
            xs,
            ys,
            yerr=err,
            fmt=f"{marker}-",
            color=color,
            capsize=3,
            label=f"attack, {noise} noise",
        )
    secret = {float(r.epsilon or 0): r for r in dp_rows if r.noise == "secret"}
    alpha = np.array([cfg.fpr])
    tight = [
        float(tradeoff_curve(z, cfg.sampling_rate, cfg.local_steps, alpha)[0])
        for z in (secret[e].noise_multiplier or 0.0 for e in epsilons)
    ]
    ax.plot(epsilons, tight, "k--", label=f"bound at FPR {cfg.fpr:g}: the mechanism's trade-off")
    ax.plot(
        epsilons,
        [eps_delta_bound(e, cfg.delta, cfg.fpr) for e in epsilons],
        ":",
        color="0.4",
        label=f"bound: (eps, delta = {cfg.delta:g})",
    )
    for r in rows:
        if r.epsilon is None:
            ax.axhline(r.tpr, color="tab:green", lw=1.0, label="attack, no DP")
    ax.axhline(cfg.fpr, color="0.7", lw=0.8, label=f"chance (FPR = {cfg.fpr:g})")
    ax.set_xscale("log", base=2)
    ax.set_xticks(epsilons, [f"{e:g}" for e in epsilons])
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("epsilon of the attacked release (joint, one round)")
    ax.set_ylabel(f"true-positive rate at FPR {cfg.fpr:g}")
    ax.set_title("membership inference by the server")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center right")
    lowest = 1.0 / (cfg.trials - cfg.trials // 2)  # the smallest FPR the test set resolves
    grid = np.logspace(np.log10(lowest), 0, 60)
    cmap = plt.get_cmap("viridis")
    for i, e in enumerate(epsilons):
        r = secret[e]
        shade = cmap(i / max(1, len(epsilons) - 1))
        ax_roc.plot(r.roc[0], r.roc[1], color=shade, lw=1.4, label=f"eps {e:g}: attack")
        if r.noise_multiplier:
            z = r.noise_multiplier
            bound = tradeoff_curve(z, cfg.sampling_rate, cfg.local_steps, grid)
            ax_roc.plot(grid, bound, "--", color=shade, lw=0.9, label=f"eps {e:g}: bound")
    ax_roc.plot(grid, grid, color="0.7", lw=0.8)
    ax_roc.set_xscale("log")
    ax_roc.set_xlim(lowest, 1.0)
    ax_roc.set_ylim(0.0, 1.02)
    ax_roc.set_xlabel("false-positive rate")
    ax_roc.set_ylabel("true-positive rate")
    ax_roc.set_title("ROC under secret noise vs the trade-off bound")
    ax_roc.grid(alpha=0.3)
    ax_roc.legend(fontsize=6, ncol=2, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
