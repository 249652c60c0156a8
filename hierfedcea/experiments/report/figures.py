"""The report's figures, drawn from the summaries (ours) and the paper's figures (dashed)."""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["FIGURES", "draw_all"]

Summaries = dict[str, dict[str, Any]]


def _save(path: Path, draw: Callable[[Any], None], ncols: int = 1) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(7.0 if ncols == 1 else 4.0 * ncols, 4.2), dpi=110)
    try:
        draw(axes)
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path.name


def _finite(values: list[Any]) -> list[float]:
    return [float(v) for v in values if isinstance(v, int | float) and math.isfinite(v)]


def _table2(s: Summaries, paper: dict[str, Any], img: Path) -> list[str]:
    t2 = s["table2"]
    out = []
    curves = t2.get("series", {}).get("convergence", {})
    threshold = t2.get("facts", {}).get("threshold_kpa", 0.10)

    def convergence(ax: Any) -> None:
        for method, c in curves.items():
            ax.plot(c["x"], c["y"], label=method, lw=2.4 if method == "hierfedcea" else 1.2)
        ax.axhline(threshold, color="k", ls=":", lw=0.8, label=f"{threshold:g} kPa")
        ax.set_xlabel("model round (aggregations)")
        ax.set_ylabel("fleet-mean RMSE of VPD (kPa)")
        ax.set_title("Per-round closed-loop evaluation (6 h window), mean over seeds", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)

    if curves:
        out.append(_save(img / "results_table2_convergence.png", convergence))
    rows = t2.get("tables", {}).get("main", [])

    def bars(ax: Any) -> None:
        x = np.arange(len(rows))
        means = [r["rmse_vpd_kpa_mean"] for r in rows]
        cis = [
            r["rmse_vpd_kpa_ci95"] if math.isfinite(r["rmse_vpd_kpa_ci95"] or math.nan) else 0
            for r in rows
        ]
        ax.bar(x - 0.2, means, 0.4, yerr=cis, capsize=3, label="ours (mean, 95 % CI)")
        ref = [paper["table2"]["methods"].get(r["method"], {}).get("rmse", math.nan) for r in rows]
        ax.bar(x + 0.2, ref, 0.4, color="0.7", label="paper, Table II")
        ax.plot(
            x - 0.2,
            [r["worst_rmse_vpd_kpa_mean"] for r in rows],
            "v",
            color="tab:red",
            label="ours, worst facility",
        )
        ax.set_xticks(x, [r["method"] for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("RMSE of VPD (kPa)")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)

    if rows:
        out.append(_save(img / "results_table2_rmse.png", bars))
    return out


def _heterogeneity(s: Summaries, paper: dict[str, Any], img: Path) -> list[str]:
    series = s["heterogeneity"].get("series", {}).get("rmse_by_level", {})
    ref = paper["heterogeneity"]["rmse_from_figure"]
    levels = paper["heterogeneity"]["levels"]

    def draw(ax: Any) -> None:
        for i, (method, c) in enumerate(series.items()):
            color = f"C{i}"
            xs = [levels.index(x) for x in c["x"] if x in levels]
            ax.plot(xs, c["y"], "o-", color=color, label=f"{method} (ours)")
            if method in ref:
                ax.plot(
                    range(len(levels)),
                    ref[method],
                    "s--",
                    color=color,
                    alpha=0.5,
                    label=f"{method} (paper Fig. 2)",
                )
        ax.set_xticks(
            range(len(levels)), [lv.upper() if lv == "iid" else lv.capitalize() for lv in levels]
        )
        ax.set_xlabel("heterogeneity level")
        ax.set_ylabel("RMSE of VPD, final evaluation (kPa)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)

    return [_save(img / "results_heterogeneity.png", draw)] if series else []


def _privacy(s: Summaries, paper: dict[str, Any], img: Path) -> list[str]:
    rows = [
        r for r in s["privacy"].get("tables", {}).get("main", []) if "delta_vs_inf_pct_mean" in r
    ]

    def draw(ax: Any) -> None:
        finite_rows = [
            r for r in rows if not r.get("no_dp") and r["target_epsilon_joint"] is not None
        ]
        xs = [r["target_epsilon_joint"] for r in finite_rows]
        ys = [r["delta_vs_inf_pct_mean"] for r in finite_rows]
        err = [
            r["delta_vs_inf_pct_ci95"]
            if math.isfinite(r["delta_vs_inf_pct_ci95"] or math.nan)
            else 0
            for r in finite_rows
        ]
        ax.errorbar(
            xs, ys, yerr=err, fmt="o-", capsize=3, label="ours: joint epsilon (mean, 95 % CI)"
        )
        ax.plot(
            [4], [paper["privacy"]["eps4_delta_pct"]], "s", color="0.4", label="paper: epsilon 4"
        )
        ax.plot(
            [2],
            [paper["privacy"]["eps2_max_delta_pct"]],
            "v",
            color="0.4",
            label="paper: epsilon 2 (upper bound)",
        )
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xscale("log", base=2)
        ax.set_xlabel("epsilon at delta 1e-5 over the run")
        ax.set_ylabel("RMSE of VPD vs no DP (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)

    return [_save(img / "results_privacy.png", draw)] if rows else []


def _coldstart(s: Summaries, paper: dict[str, Any], img: Path) -> list[str]:
    series = s["coldstart"].get("series", {}).get("relative_performance", {})
    fraction = s["coldstart"].get("facts", {}).get("fraction", 0.85)

    def draw(ax: Any) -> None:
        for i, (method, c) in enumerate(series.items()):
            ax.plot(c["x"], c["relative"], color=f"C{i}", label=f"{method} (ours)")
            days = paper["coldstart"]["days"].get(method)
            if days is not None:
                ax.axvline(
                    days, color=f"C{i}", ls="--", alpha=0.5, lw=1, label=f"{method}: paper {days} d"
                )
        ax.axhline(fraction, color="k", ls=":", lw=0.8, label=f"{fraction:.0%} of fleet average")
        ax.set_xlabel("days since joining")
        ax.set_ylabel("newcomer performance / fleet average")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2)

    return [_save(img / "results_coldstart.png", draw)] if series else []


def _byzantine(s: Summaries, paper: dict[str, Any], img: Path) -> list[str]:
    # the fraction sweeps attack every shared tier; the one-tier attacks are in the tables
    rows = [
        r
        for r in s["byzantine"].get("tables", {}).get("main", [])
        if r.get("tiers", "shared") == "shared"
    ]
    attacks = sorted({r["attack"] for r in rows if r["attack"] != "none"})
    methods = list(dict.fromkeys(r["method"] for r in rows))

    def draw(axes: Any) -> None:
        for ax, attack in zip(np.atleast_1d(axes), attacks, strict=False):
            for i, method in enumerate(methods):
                pts = sorted(
                    (r["fraction"], r["honest_rmse_vpd_kpa_mean"])
                    for r in rows
                    if r["method"] == method and r["attack"] in (attack, "none")
                )
                if pts:
                    ax.plot(
                        *zip(*pts, strict=True),
                        "o-",
                        color=f"C{i}",
                        label=method,
                        lw=2.2 if method == "hierfedcea" else 1.1,
                    )
            ax.set_title(attack, fontsize=9)
            ax.set_xlabel("fraction of attacking facilities")
            ax.grid(alpha=0.3)
        first = np.atleast_1d(axes)[0]
        first.set_ylabel("honest facilities' RMSE of VPD (kPa)")
        first.legend(fontsize=6)

    return (
        [_save(img / "results_byzantine.png", draw, ncols=max(len(attacks), 1))] if attacks else []
    )


def _ablations(s: Summaries, paper: dict[str, Any], img: Path) -> list[str]:
    rows = s["ablations"].get("tables", {}).get("main", [])

    def draw(ax: Any) -> None:
        x = np.arange(len(rows))
        cis = [
            r["rmse_vpd_kpa_ci95"] if math.isfinite(r["rmse_vpd_kpa_ci95"] or math.nan) else 0
            for r in rows
        ]
        ax.bar(x, [r["rmse_vpd_kpa_mean"] for r in rows], yerr=cis, capsize=3)
        ax.set_xticks(x, [r["method"] for r in rows], fontsize=8)
        ax.set_ylabel("RMSE of VPD, final evaluation (kPa)")
        low = min(_finite([r["rmse_vpd_kpa_mean"] for r in rows]) or [0.0])
        ax.set_ylim(low * 0.9, None)
        ax.grid(alpha=0.3, axis="y")

    return [_save(img / "results_ablations.png", draw)] if rows else []


#: Figure makers, by experiment.
FIGURES: dict[str, Callable[[Summaries, dict[str, Any], Path], list[str]]] = {
    "table2": _table2,
    "heterogeneity": _heterogeneity,
    "privacy": _privacy,
    "coldstart": _coldstart,
    "byzantine": _byzantine,
    "ablations": _ablations,
}


def draw_all(summaries: Summaries, paper: dict[str, Any], img_dir: Path) -> dict[str, list[str]]:
    """Draw every figure whose experiment has a summary; return the file names by experiment."""
    return {
        name: make(summaries, paper, img_dir) for name, make in FIGURES.items() if name in summaries
    }
