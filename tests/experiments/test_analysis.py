"""The analyses and verdicts on hand-made outputs (no simulation runs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hierfedcea.experiments.analysis import coldstart as cold
from hierfedcea.experiments.analysis.table2 import analyze_table2, method_metrics
from hierfedcea.experiments.collect import JobOutput, Outputs
from hierfedcea.experiments.report import evaluate_claims, load_paper
from tests.experiments._fake import IDS, K, write_job, write_manifest


def test_rounds_to_threshold_reads_the_model_round(tmp_path):
    curve = [[0.2] * K, [0.15] * K, [0.11, 0.09, 0.1, 0.1], [0.09] * K]  # fleet means .2 .15 .1 .09
    job = JobOutput("j", write_job(tmp_path, "j", {"strategy": "fedavg"}, [0.1] * K, curve))
    xs, ys = job.curve()
    assert xs == [0, 1, 2, 3]
    assert ys[2] == pytest.approx(0.1)
    m = method_metrics(job, threshold=0.10)
    assert m["rounds_to_threshold"] == 3  # 0.1 is not < 0.1; the model after 3 aggregations is
    assert m["worst_rmse_vpd_kpa"] == 0.1
    assert method_metrics(job, threshold=0.05)["rounds_to_threshold"] is None


def manifest(root: Path, rows: list[dict], jobs: dict[str, dict]) -> None:
    write_manifest(root, {"table2": {"rows": rows, "analysis": {}}}, jobs)


def test_table2_energy_reduction_and_wilcoxon_pairing(tmp_path):
    rng = np.random.default_rng(0)
    rows, jobs = [], {}
    for seed in range(3):
        base = rng.uniform(0.06, 0.1, K)
        for method, shift in (("local", 0.02), ("current-tl", 0.0), ("hierfedcea", 0.001)):
            name = f"{method}-{seed}"
            write_job(
                tmp_path, name, {"strategy": method, "seed": seed}, list(base + shift), [[0.2] * K]
            )
            rows.append({"method": method, "variant": "", "axes": {}, "seed": seed, "job": name})
            jobs[name] = {"status": "done", "dir": name}
    manifest(tmp_path, rows, jobs)
    s = analyze_table2(Outputs(tmp_path))
    by = {r["method"]: r for r in s.tables["main"]}
    assert by["local"]["energy_reduction_pct_n"] == 0
    assert by["hierfedcea"]["energy_reduction_pct_mean"] == pytest.approx(0.0)  # same energy
    assert by["hierfedcea"]["wilcoxon_vs_current-tl_pairs"] == 3 * K
    # every pair differs by +0.001: all positive ranks, the normal approximation's p is tiny
    assert by["hierfedcea"]["wilcoxon_vs_current-tl_p"] < 0.01
    assert by["hierfedcea"]["wilcoxon_vs_current-tl_median_diff"] == pytest.approx(0.001)
    assert by["hierfedcea"]["rounds_label"] == "> 100"  # T of the config, not the rounds run
    assert by["current-tl"]["rounds_label"] == "> 100"  # no "pooled" meta: read as federated


def test_cold_start_days_to_85_percent(tmp_path, monkeypatch):
    # oracle RMSE 0.05 everywhere; facility 0 joins at round 3 and improves 0.1 -> 0.05
    monkeypatch.setattr(cold, "oracle_rmse", lambda job: dict.fromkeys(IDS, 0.05))
    fleet = [0.06] * (K - 1)
    curve = [
        [None, *fleet],
        [None, *fleet],
        [0.10, *fleet],
        [0.08, *fleet],
        [0.07, *fleet],
        [0.065, *fleet],
    ]
    path = write_job(
        tmp_path,
        "c",
        {
            "strategy": "hierfedcea",
            "coldstart.facility": 0,
            "coldstart.join-round": 3,
            "coldstart.days-per-round": 2.0,
        },
        [0.06] * K,
        curve,
    )
    c = cold.newcomer_curve(JobOutput("c", path))
    assert c["days"] == [0.0, 2.0, 4.0, 6.0]
    assert c["performance"] == pytest.approx([0.5, 0.625, 0.05 / 0.07, 0.05 / 0.065])
    assert c["fleet_performance"] == pytest.approx([0.05 / 0.06] * 4)
    # 85 % of 0.8333 = 0.7083: 0.7143 on day 4 is the first to reach it
    from hierfedcea.experiments.stats import days_to_fraction

    assert days_to_fraction(c["days"], c["performance"], c["fleet_performance"]) == 4.0


def _summaries(
    equiv: tuple[float, float],
    h: float,
    c: float,
    gap: tuple[float, float],
    rounds_h: float | None,
    diff: tuple[float, float] = (-0.03, -0.02),
) -> dict:
    """One protocol's Table II facts with the paired intervals the verdicts read."""
    paper = load_paper()
    methods = {}
    for m in paper["table2"]["methods"]:
        methods[m] = {
            "method": m,
            "rmse_vpd_kpa_mean": {"hierfedcea": h, "centralized": c}.get(m, 0.09),
            "rmse_vpd_kpa_ci95": 0.002,
            "energy_reduction_pct_mean": 30.0,
            "energy_reduction_pct_ci95": 5.0,
            "rounds_median": {"hierfedcea": rounds_h, "fedavg": None}.get(m, 50.0),
            "rounds_label": "x",
            "rounds_to_relative_median": {"hierfedcea": 10.0, "fedavg": 30.0}.get(m, 20.0),
            "rounds_to_relative_label": "y",
            "wilcoxon_vs_current-tl_p": 0.4,
            "wilcoxon_vs_current-tl_pairs": 150,
            "vs_current-tl_mean": sum(equiv) / 2,
            "vs_current-tl_low": equiv[0],
            "vs_current-tl_high": equiv[1],
            "vs_current-tl_n": 5,
        }
    vs = {
        m: {
            "wilcoxon_p": 0.001,
            "wilcoxon_pairs": 150,
            "diff_mean": sum(diff) / 2,
            "diff_low": diff[0],
            "diff_high": diff[1],
            "diff_n": 5,
            "pct_mean": sum(gap) / 2,
            "pct_low": gap[0],
            "pct_high": gap[1],
            "pct_n": 5,
        }
        for m in methods
    }
    facts = {
        "methods": methods,
        "hierfedcea_vs": vs,
        "wilcoxon_against": "current-tl",
        "rounds_T": 100,
        "kendall_w_federated": {"w": 0.2, "pvalue": 0.4, "seeds": 5},
    }
    return {"table2": {"facts": facts | {"threshold_kpa": 0.1, "relative_threshold": 0.9}}}


def test_verdicts_follow_the_rules():
    paper = load_paper()
    s = _summaries((-0.002, 0.003), 0.066, 0.064, (1.0, 5.0), 50.0)
    claims = {c.key: c for c in evaluate_claims(s, paper)}
    # an interval spanning zero is "no difference measured", even for the equivalence claim
    assert claims["equivalent-to-current-tl"].verdict == "no difference measured"
    assert claims["within-6pct-of-centralized"].verdict == "reproduced"  # [1, 5] % <= 6 %
    assert claims["hierfedcea-beats-fedavg"].verdict == "reproduced"  # below 0, -27 % vs -31 %
    assert claims["rounds-hierfedcea"].verdict == "reproduced"  # 50 in 40-60
    # FedAvg not reached in T = 100: the speed-up is at least 100 / 50 = 2x < 0.75 x 3.6
    assert claims["speedup-vs-fedavg"].verdict == "differs"
    assert claims["speedup-vs-fedavg"].ours.startswith(">= 2.0x")
    # the seeds do not agree on a ranking (W's p = 0.4): no ranking is measured
    assert claims["federated-ranking"].verdict == "no difference measured"
    s = _summaries((0.001, 0.01), 0.075, 0.064, (10.0, 25.0), 0.0)
    claims = {c.key: c for c in evaluate_claims(s, paper)}
    assert claims["equivalent-to-current-tl"].verdict == "not reproduced"  # a difference
    assert claims["within-6pct-of-centralized"].verdict == "not reproduced"  # [10, 25] %
    assert claims["rounds-hierfedcea"].verdict == "not reproduced"  # met by the initial model
    # then the speed-up is measured at 0.9 x round 0: 30 / 10 = 3x >= 0.75 x 3.6
    assert claims["speedup-vs-fedavg"].verdict == "reproduced"
    assert "0.9 x the round-0 RMSE" in claims["speedup-vs-fedavg"].ours
    assert claims["rmse-hierfedcea"].verdict == "differs"  # 0.075 +- .002 vs 0.068 +- .003
    for diff, verdict in [
        ((-0.01, 0.004), "no difference measured"),
        ((0.01, 0.02), "not reproduced"),
    ]:
        s = _summaries((-0.002, 0.003), 0.066, 0.064, (-3.0, 2.0), 50.0, diff)
        claims = {c.key: c for c in evaluate_claims(s, paper)}
        assert claims["hierfedcea-beats-fedavg"].verdict == verdict
        assert claims["within-6pct-of-centralized"].verdict == "no difference measured"
