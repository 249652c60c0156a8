"""The re-run's analyses on hand-made outputs: clip-only rows, seed-paired differences,
Kendall's W, relative convergence, refinement moves, attacks per tier."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as st

from hierfedcea.experiments.analysis.robustness import (
    analyze_ablations,
    analyze_byzantine,
    refinement_moves,
)
from hierfedcea.experiments.analysis.sweeps import analyze_heterogeneity, analyze_privacy
from hierfedcea.experiments.analysis.table2 import analyze_table2
from hierfedcea.experiments.collect import Outputs
from tests.experiments._fake import FakeRun

CLIP = {"privacy.mode": "clip-only"}  # the clip-only control (conf/experiments.yaml)
# fleet-mean final RMSE by (method, seed); the seeds disagree on fedavg vs local
FLEET = {
    "local": [0.090, 0.080, 0.100],
    "fedavg": [0.085, 0.088, 0.092],
    "hierfedcea": [0.070, 0.072, 0.075],
}


def table2_run(tmp_path) -> Outputs:
    run = FakeRun(tmp_path)
    for method, values in FLEET.items():
        for seed, v in enumerate(values):
            curve = [[0.10] * 4, [0.095] * 4, [0.085] * 4, [0.08] * 4]  # round 0: 0.10
            overrides = {"strategy": method}
            run.add("table2", method, seed, overrides, [v] * 4, curve, variant="main")
            run.add(
                "table2",
                method,
                seed,
                {**overrides, **CLIP},
                [v - 0.005] * 4,  # clipping alone is 0.005 better: noise costs 0.005
                curve,
                variant="clip-only",
            )
    return Outputs(run.write(analysis={"table2": {"main-variant": "main"}}))


def test_table2_seed_pairs_kendall_w_and_clip_only(tmp_path):
    s = analyze_table2(table2_run(tmp_path))
    by = {r["method"]: r for r in s.tables["main"]}
    assert list(by) == ["local", "fedavg", "hierfedcea"]  # the clip rows are not in the table
    vs = s.facts["hierfedcea_vs"]["fedavg"]
    d = np.subtract(FLEET["hierfedcea"], FLEET["fedavg"])
    low, high = st.t.interval(0.95, 2, loc=d.mean(), scale=st.sem(d))
    assert vs["diff_mean"] == pytest.approx(d.mean())
    assert (vs["diff_low"], vs["diff_high"]) == pytest.approx((low, high))
    assert vs["diff_n"] == 3
    assert vs["diff_verdict"] == "lower"
    assert vs["wilcoxon_pairs"] == 3 * 4  # the per-facility test is kept beside it
    # hierfedcea - local per seed: -0.020, -0.008, -0.025: every seed lower, but with 3
    # seeds the t interval (t_2 = 4.30) spans zero: no difference measured, not a win
    local = s.facts["hierfedcea_vs"]["local"]
    assert local["diff_high"] > 0 > local["diff_mean"]
    assert local["diff_verdict"] == "no difference measured"
    # Kendall's W over the 3 seeds of the 3 methods, against scipy's Friedman statistic
    chi2, p = st.friedmanchisquare(*FLEET.values())
    w = s.facts["kendall_w"]
    assert w["w"] == pytest.approx(chi2 / (3 * 2))
    assert w["pvalue"] == pytest.approx(p)
    assert w["seeds"] == 3
    assert w["methods"] == ["local", "fedavg", "hierfedcea"]
    assert by["hierfedcea"]["mean_rank"] == 1.0
    assert by["local"]["mean_rank"] == pytest.approx((3 + 2 + 3) / 3)
    # convergence: round 0 at 0.10; 0.9 x 0.10 = 0.09 first beaten by the model of round 2
    assert by["hierfedcea"]["round0_rmse_vpd_kpa_mean"] == pytest.approx(0.10)
    assert by["hierfedcea"]["rounds_to_relative"] == [2, 2, 2]
    assert by["hierfedcea"]["rounds_to_relative_label"] == "2"
    assert by["hierfedcea"]["rounds_label"] == "1"  # the paper's 0.10 kPa: 0.095 in round 1
    # clip-only: DP - clip = +0.005 in every seed: a zero-width interval above 0
    clip = {r["method"]: r for r in s.tables["clip"]}
    assert set(clip) == set(FLEET)
    assert clip["fedavg"]["dp_minus_clip_kpa_mean"] == pytest.approx(0.005)
    assert clip["fedavg"]["dp_minus_clip_kpa_verdict"] == "higher"
    assert s.facts["clip_variant"] == "clip-only"


def _moves(*moves: tuple[str, str, str]) -> dict:
    return {
        "refined": True,
        "moves": [{"facility": f, "source": a, "target": b, "gain": 0.2} for f, a, b in moves],
    }


def test_refinement_moves_count_flip_backs():
    records = [
        {"round": 30, "strategy": _moves(("F01", "leafy", "fruiting"))},
        {"round": 10, "strategy": _moves(("F00", "leafy", "herbs"), ("F02", "herbs", "leafy"))},
        {"round": 20, "strategy": _moves(("F00", "herbs", "leafy"))},  # back where it was
        {"round": 40, "strategy": _moves(("F00", "leafy", "fruiting"))},  # a new cluster
        {"round": 50, "strategy": _moves(("F00", "fruiting", "herbs"))},  # left in round 20
        {"round": 5, "strategy": {"refined": False, "moves": []}},
        {"round": 6},  # a round without a strategy report (e.g. FedAvg)
    ]
    assert refinement_moves(records) == {
        "moves": 6,
        "flip_backs": 2,
        "facilities_moved": 3,
        "refinements": 5,
    }
    assert refinement_moves([])["moves"] == 0


def test_ablations_report_moves_and_the_seed_paired_difference(tmp_path):
    run = FakeRun(tmp_path)
    for seed in range(2):
        flip = [_moves(("F00", "a", "b")), _moves(("F00", "b", "a"))]  # one flip-back
        run.add(
            "ablations",
            "hierfedcea",
            seed,
            {"strategy": "hierfedcea"},
            [0.07] * 4,
            [[0.1] * 4, [0.08] * 4],
            strategy=flip,
        )
        run.add(
            "ablations",
            "refine-variant",
            seed,
            {"strategy": "hierfedcea", "aggregation.tau": 0.3},
            [0.068 - 0.001 * seed] * 4,
            [[0.1] * 4, [0.08] * 4],
            strategy=[_moves(("F01", "a", "b")), _moves()],
        )
        run.add(
            "ablations",
            "flat-tiers",
            seed,
            {"strategy": "fedavg"},
            [0.08 + 0.002 * seed] * 4,
            [[0.1] * 4, [0.09] * 4],
        )
    s = analyze_ablations(Outputs(run.write()))
    by = {r["method"]: r for r in s.tables["main"]}
    assert by["hierfedcea"]["moves"] == [2, 2]
    assert by["hierfedcea"]["flip_backs"] == [1, 1]
    assert by["refine-variant"]["moves_mean"] == 1.0
    assert by["refine-variant"]["flip_backs_mean"] == 0.0
    assert "moves" not in by["flat-tiers"]  # FedAvg-strategy rows have no refinement
    flat = by["flat-tiers"]
    assert flat["vs_full_kpa_mean"] == pytest.approx(0.011)
    assert flat["vs_full_kpa_by_seed"] == pytest.approx({"0": 0.01, "1": 0.012})
    # +0.010 and +0.012: with two seeds t_1 = 12.7 makes the interval -0.0017 .. +0.024
    assert flat["vs_full_kpa_low"] < 0 < flat["vs_full_kpa_high"]
    assert flat["vs_full_kpa_verdict"] == "no difference measured"
    assert by["refine-variant"]["rounds_to_relative"] == [1, 1]  # 0.08 < 0.09


def test_privacy_costs_against_clip_only_and_against_no_dp(tmp_path):
    run = FakeRun(tmp_path)
    rmse = {"eps4": 0.075, "epsinf": 0.080, "clip-only": 0.070}
    overrides = {
        "eps4": {"privacy.target-epsilon-joint": 4.0},
        "epsinf": {"privacy.mode": "none"},
        "clip-only": CLIP,
    }
    for seed in range(3):
        for variant, value in rmse.items():
            run.add(
                "privacy",
                "hierfedcea",
                seed,
                {"strategy": "hierfedcea", **overrides[variant]},
                [value + 0.001 * seed * (variant == "eps4")] * 4,
                variant=variant,
            )
    s = analyze_privacy(Outputs(run.write()))
    by = {r["variant"]: r for r in s.tables["main"]}
    assert list(by) == ["eps4", "epsinf", "clip-only"]  # clip-only after inf
    assert by["clip-only"]["clip_only"]
    assert not by["clip-only"]["no_dp"]
    assert by["clip-only"]["target_epsilon_joint"] is None
    assert by["epsinf"]["no_dp"]
    eps4 = by["eps4"]
    assert eps4["delta_vs_clip_kpa_mean"] == pytest.approx(0.006)  # 0.005 + 0.001 mean shift
    assert eps4["delta_vs_clip_kpa_verdict"] == "higher"  # noise costs
    assert eps4["delta_vs_inf_kpa_mean"] == pytest.approx(-0.004)
    assert eps4["delta_vs_inf_kpa_verdict"] == "lower"  # ... and clipping gains more
    utility = {u["target_epsilon_joint"]: u for u in s.tables["utility"] if not u["clip_only"]}
    assert utility[4.0]["delta_vs_clip_kpa"] == pytest.approx(0.006)
    assert s.series["rmse_by_epsilon"]["hierfedcea"]["x"] == [4.0, math.inf]


def test_byzantine_attacks_per_tier_and_trust_normalize(tmp_path):
    run = FakeRun(tmp_path)
    methods = {
        "hierfedcea": {"strategy": "hierfedcea"},
        "hierfedcea-normalized": {"strategy": "hierfedcea", "aggregation.trust-normalize": True},
        "fedavg": {"strategy": "fedavg"},
    }
    variants = {
        "clean": {"attack.kind": "none", "attack.fraction": 0.0},
        "flip-cluster": {
            "attack.kind": "sign-flip",
            "attack.fraction": 0.25,
            "attack.tiers": "cluster",
        },
    }
    worse = {"hierfedcea": 1.10, "hierfedcea-normalized": 1.02, "fedavg": 1.20}
    for seed in range(2):
        for method, mo in methods.items():
            for variant, vo in variants.items():
                if method == "fedavg" and variant == "flip-cluster":
                    continue
                factor = 1.0 if variant == "clean" else worse[method] + 0.01 * seed
                run.add(
                    "byzantine", method, seed, {**mo, **vo}, [0.07 * factor] * 4, variant=variant
                )
    s = analyze_byzantine(Outputs(run.write()))
    rows = {(r["method"], r["variant"]): r for r in s.tables["main"]}
    attacked = rows[("hierfedcea-normalized", "flip-cluster")]
    assert attacked["tiers"] == "cluster"
    assert attacked["trust_normalize"] is True
    assert rows[("hierfedcea", "flip-cluster")]["trust_normalize"] is False
    # 1 of the 4 facilities attacks; the honest RMSE changes by 2 % and 3 % over the seeds
    assert attacked["attackers"] == 1
    assert attacked["change_vs_clean_pct_mean"] == pytest.approx(2.5)
    versus = {(v["method"], v["against"]): v for v in s.tables["versus"]}
    assert set(versus) == {
        ("hierfedcea", "hierfedcea-normalized"),
        ("hierfedcea-normalized", "hierfedcea"),
    }  # fedavg has no cluster tier: the variant does not run it
    v = versus[("hierfedcea-normalized", "hierfedcea")]
    assert v["change_diff_pct_mean"] == pytest.approx(-8.0)
    assert v["change_diff_pct_verdict"] == "lower"  # identical per-seed differences


def test_heterogeneity_degradation_paired_against_hierfedcea(tmp_path):
    run = FakeRun(tmp_path)
    values = {
        ("hierfedcea", "iid"): 0.05,
        ("hierfedcea", "full"): 0.06,
        ("fedavg", "iid"): 0.05,
        ("fedavg", "full"): 0.08,
    }
    for seed in range(2):
        for (method, level), v in values.items():
            run.add(
                "heterogeneity",
                method,
                seed,
                {"strategy": method, "fleet.heterogeneity": level},
                [v + 0.001 * seed] * 4,
                axes={"fleet.heterogeneity": level},
            )
    s = analyze_heterogeneity(Outputs(run.write()))
    deg = s.facts["degradation"]
    assert deg["hierfedcea"]["degradation_pct_mean"] == pytest.approx(
        np.mean([100 * (0.06 / 0.05 - 1), 100 * (0.061 / 0.051 - 1)])
    )
    fedavg = deg["fedavg"]
    assert fedavg["hierfedcea_minus_mean"] < 0
    assert fedavg["hierfedcea_minus_n"] == 2
    assert "hierfedcea_minus_mean" not in deg["hierfedcea"]
