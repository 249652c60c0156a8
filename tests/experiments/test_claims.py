"""Verdicts of the sweeps, cold start, communication, Byzantine and ablation claims."""

from __future__ import annotations

import pytest

from hierfedcea.experiments.report import evaluate_claims, load_paper

PAPER = load_paper()


def claims(summaries: dict) -> dict:
    return {c.key: c for c in evaluate_claims(summaries, PAPER)}


def test_heterogeneity_verdicts():
    deg = {
        "fedavg": {"degradation_pct_mean": 50.0, "degradation_pct_ci95": 5.0},
        "hierfedcea": {"degradation_pct_mean": 30.0, "degradation_pct_ci95": 4.0},
    }
    c = claims({"heterogeneity": {"facts": {"degradation": deg}}})
    assert c["heterogeneity-fedavg"].verdict == "reproduced"  # 50 vs 47 within 10 points
    assert c["heterogeneity-hierfedcea"].verdict == "differs"  # 30 vs 12
    assert c["heterogeneity-graceful"].verdict == "reproduced"  # 34 < 45: intervals apart
    deg["hierfedcea"]["degradation_pct_mean"] = 48.0
    c = claims({"heterogeneity": {"facts": {"degradation": deg}}})
    assert c["heterogeneity-graceful"].verdict == "differs"  # smaller mean, overlapping


def _privacy(delta4: float, p4: float, delta2: float) -> dict:
    rows = {
        "hierfedcea:eps4": {
            "method": "hierfedcea",
            "target_epsilon_joint": 4.0,
            "delta_vs_inf_pct_mean": delta4,
            "delta_vs_inf_pct_ci95": 1.0,
            "delta_vs_inf_kpa_mean": 0.001,
            "wilcoxon_vs_inf_p": p4,
        },
        "hierfedcea:eps2": {
            "method": "hierfedcea",
            "target_epsilon_joint": 2.0,
            "delta_vs_inf_pct_mean": delta2,
            "delta_vs_inf_pct_ci95": 1.0,
            "delta_vs_inf_kpa_mean": 0.002,
        },
    }
    return {"privacy": {"facts": {"rows": rows}}}


def test_privacy_verdicts():
    c = claims(_privacy(4.0, 0.01, 6.0))
    assert c["privacy-eps4"].verdict == "reproduced"
    assert c["privacy-free"].verdict == "not reproduced"  # significant and >= 1 %
    assert c["privacy-eps2"].verdict == "reproduced"
    c = claims(_privacy(0.3, 0.5, 9.0))
    assert c["privacy-eps4"].verdict == "differs"
    assert c["privacy-free"].verdict == "reproduced"
    assert c["privacy-eps2"].verdict == "not reproduced"


def test_coldstart_verdicts():
    methods = {
        "hierfedcea": {"days_median": 15.0, "days_label": "15", "last_day_observed": 59.0},
        "fedavg": {"days_median": None, "days_label": "> 59", "last_day_observed": 59.0},
        "local": {"days_median": None, "days_label": "> 59", "last_day_observed": 59.0},
    }
    c = claims({"coldstart": {"facts": {"methods": methods}}})
    assert c["coldstart-hierfedcea"].verdict == "reproduced"  # within max(3 d, 25 %)
    assert c["coldstart-fedavg"].verdict == "not reproduced"
    assert c["coldstart-local"].verdict == "reproduced"  # 56+: not reached in 59 days
    methods["local"]["last_day_observed"] = 20.0
    assert (
        claims({"coldstart": {"facts": {"methods": methods}}})["coldstart-local"].verdict
        == "differs"
    )


def test_communication_verdicts():
    h = {
        "payload_bytes_up": 140,
        "payload_bytes_down": 140,
        "payload_total_bytes": 840_000,
        "flower_total_bytes": 21e6,
        "flower_bytes_up_mean": 3900.0,
    }
    c = claims({"communication": {"facts": {"methods": {"hierfedcea": h}}}})
    assert c["payload-per-round"].verdict == "reproduced"
    assert c["total-840kb"].verdict == "differs"
    assert "28x" in c["total-840kb"].why


def test_byzantine_and_ablation_verdicts():
    def row(method, attack, fraction, change):
        return {
            "method": method,
            "attack": attack,
            "fraction": fraction,
            "change_vs_clean_pct_mean": change,
        }

    rows = {
        f"{m}:{a}": row(m, a, 0.3, ch)
        for m, a, ch in [
            ("hierfedcea", "sign-flip", 2.0),
            ("fedavg", "sign-flip", 20.0),
            ("hierfedcea-no-trust", "sign-flip", 15.0),
            ("hierfedcea", "scale", 40.0),
            ("fedavg", "scale", 30.0),
            ("hierfedcea-no-trust", "scale", 50.0),
        ]
    }
    c = claims({"byzantine": {"facts": {"rows": rows}}})
    assert c["byzantine-trust"].verdict == "differs"  # 1 of 2 attacks
    abl = {
        "full": "hierfedcea",
        "methods": {
            "hierfedcea": {"rmse_vpd_kpa_mean": 0.07, "rmse_vpd_kpa_ci95": 0.001},
            "flat-tiers": {
                "rmse_vpd_kpa_mean": 0.08,
                "rmse_vpd_kpa_ci95": 0.002,
                "wilcoxon_vs_hierfedcea_p": 0.001,
                "wilcoxon_vs_hierfedcea_median_diff": 0.01,
            },
        },
    }
    assert claims({"ablations": {"facts": abl}})["decomposition-helps"].verdict == "reproduced"
    abl["methods"]["flat-tiers"]["wilcoxon_vs_hierfedcea_median_diff"] = -0.01
    assert claims({"ablations": {"facts": abl}})["decomposition-helps"].verdict == "not reproduced"


@pytest.mark.parametrize(
    "missing",
    ["table2", "heterogeneity", "privacy", "coldstart", "communication", "byzantine", "ablations"],
)
def test_an_experiment_without_summary_has_no_claims(missing):
    assert all(c.experiment != missing for c in evaluate_claims({}, PAPER))


def test_coldstart_cell_reads_well_when_only_some_seeds_reach_it():
    methods = {
        "hierfedcea": {"days_median": None, "days_label": "2/3 seeds", "last_day_observed": 59.0},
        "fedavg": {"days_median": 12.0, "days_label": "12", "last_day_observed": 59.0},
    }
    c = claims({"coldstart": {"facts": {"methods": methods}}})
    assert c["coldstart-hierfedcea"].ours == "reached in 2/3 seeds"
    assert c["coldstart-fedavg"].ours == "12 days"


def test_a_lower_bound_is_not_reproduced_when_some_seed_beats_it():
    methods = {
        "local": {
            "days_median": None,
            "days_label": "2/3 seeds",
            "days_to_fraction": [6.0, 0.0, None],
            "last_day_observed": 59.0,
        }
    }
    c = claims({"coldstart": {"facts": {"methods": methods}}})
    assert c["coldstart-local"].verdict == "not reproduced"
    assert "0 days" in c["coldstart-local"].why
