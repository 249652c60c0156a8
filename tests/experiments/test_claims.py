"""Verdicts of the sweeps, cold start, communication, Byzantine and ablation claims."""

from __future__ import annotations

import pytest

from hierfedcea.experiments.report import evaluate_claims, load_paper

PAPER = load_paper()


def claims(summaries: dict) -> dict:
    return {c.key: c for c in evaluate_claims(summaries, PAPER)}


def _interval(prefix: str, low: float, high: float, n: int = 3) -> dict:
    return {
        f"{prefix}_mean": (low + high) / 2,
        f"{prefix}_ci95": (high - low) / 2,
        f"{prefix}_low": low,
        f"{prefix}_high": high,
        f"{prefix}_n": n,
    }


def test_heterogeneity_verdicts():
    deg = {
        "fedavg": {"degradation_pct_mean": 50.0, "degradation_pct_ci95": 5.0}
        | _interval("hierfedcea_minus", -25.0, -15.0),
        "hierfedcea": {"degradation_pct_mean": 30.0, "degradation_pct_ci95": 4.0},
    }
    c = claims({"heterogeneity": {"facts": {"degradation": deg}}})
    assert c["heterogeneity-fedavg"].verdict == "reproduced"  # 50 vs 47 within 10 points
    assert c["heterogeneity-hierfedcea"].verdict == "differs"  # 30 vs 12
    assert c["heterogeneity-graceful"].verdict == "reproduced"  # the paired interval < 0
    deg["fedavg"] |= _interval("hierfedcea_minus", -10.0, 4.0)
    c = claims({"heterogeneity": {"facts": {"degradation": deg}}})
    assert c["heterogeneity-graceful"].verdict == "no difference measured"
    deg["fedavg"] |= _interval("hierfedcea_minus", 1.0, 4.0)
    c = claims({"heterogeneity": {"facts": {"degradation": deg}}})
    assert c["heterogeneity-graceful"].verdict == "not reproduced"


def _privacy(inf4: tuple[float, float], inf2: tuple[float, float]) -> dict:
    rows = {
        "hierfedcea:eps4": {
            "method": "hierfedcea",
            "target_epsilon_joint": 4.0,
            "delta_vs_inf_kpa_mean": 0.001,
            "wilcoxon_vs_inf_p": 0.01,
        }
        | _interval("delta_vs_inf_pct", *inf4)
        | _interval("delta_vs_clip_pct", 1.0, 3.0),
        "hierfedcea:eps2": {
            "method": "hierfedcea",
            "target_epsilon_joint": 2.0,
            "delta_vs_inf_kpa_mean": 0.002,
        }
        | _interval("delta_vs_inf_pct", *inf2),
        "hierfedcea:clip-only": {
            "method": "hierfedcea",
            "target_epsilon_joint": None,
            "clip_only": True,
        },
    }
    return {"privacy": {"facts": {"rows": rows}}}


def test_privacy_verdicts():
    c = claims(_privacy((3.0, 5.0), (5.0, 7.0)))
    assert c["privacy-eps4"].verdict == "reproduced"  # +4 % within 2 points of +4.4 %
    assert "against clip-only +2.0 [+1.0, +3.0] %" in c["privacy-eps4"].ours
    assert c["privacy-free"].verdict == "not reproduced"  # a measured change >= 1 %
    assert c["privacy-eps2"].verdict == "reproduced"  # [5, 7] below 8 %
    c = claims(_privacy((-0.5, 1.0), (6.0, 9.0)))
    assert c["privacy-eps4"].verdict == "no difference measured"
    assert c["privacy-free"].verdict == "no difference measured"
    assert c["privacy-eps2"].verdict == "not reproduced"  # reaches 8 %
    c = claims(_privacy((-14.0, -10.0), (0.2, 0.6)))
    assert c["privacy-eps4"].verdict == "not reproduced"  # DP lowers RMSE: not a cost
    assert c["privacy-eps2"].verdict == "reproduced"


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
    def versus(attack, tiers, fraction, against, low, high, method="hierfedcea"):
        return {
            "attack": attack,
            "tiers": tiers,
            "fraction": fraction,
            "method": method,
            "against": against,
        } | _interval("change_diff_pct", low, high)

    rows = [
        versus("sign-flip", "shared", 0.3, "fedavg", -20.0, -5.0),
        versus("sign-flip", "shared", 0.3, "hierfedcea-no-trust", -15.0, -1.0),
        versus("sign-flip", "shared", 0.1, "fedavg", 5.0, 9.0),  # not the worst fraction
        versus("scale", "shared", 0.3, "fedavg", -4.0, 6.0),
        versus("scale", "shared", 0.3, "hierfedcea-no-trust", -2.0, 3.0),
        versus("scale", "shared", 0.3, "hierfedcea", 5.0, 9.0, "hierfedcea-normalized"),
        versus("sign-flip", "cluster", 0.3, "hierfedcea-no-trust", 2.0, 9.0),
    ]
    c = claims({"byzantine": {"facts": {"versus": rows}}})
    assert c["byzantine-trust"].verdict == "differs"  # 2 of 4 lower, the others open
    assert c["byzantine-trust-cluster"].verdict == "not reproduced"  # degrades more
    rows[3] |= _interval("change_diff_pct", 1.0, 6.0)
    assert claims({"byzantine": {"facts": {"versus": rows}}})["byzantine-trust"].verdict == (
        "not reproduced"
    )
    flat = {
        "rmse_vpd_kpa_mean": 0.08,
        "rmse_vpd_kpa_ci95": 0.002,
        "wilcoxon_vs_hierfedcea_p": 0.001,
    } | _interval("vs_full_kpa", 0.005, 0.015)
    abl = {
        "full": "hierfedcea",
        "methods": {
            "hierfedcea": {"rmse_vpd_kpa_mean": 0.07, "rmse_vpd_kpa_ci95": 0.001},
            "flat-tiers": flat,
        },
    }
    assert claims({"ablations": {"facts": abl}})["decomposition-helps"].verdict == "reproduced"
    flat |= _interval("vs_full_kpa", -0.015, -0.005)
    assert claims({"ablations": {"facts": abl}})["decomposition-helps"].verdict == "not reproduced"
    flat |= _interval("vs_full_kpa", -0.015, 0.005)
    assert claims({"ablations": {"facts": abl}})["decomposition-helps"].verdict == (
        "no difference measured"
    )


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
