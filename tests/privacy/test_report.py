"""The privacy report command: tables, JSON and plot for a configuration."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP
from hierfedcea.privacy.accounting import epsilon
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import REPRODUCIBLE_NOISE_WARNING, PrivacyConfig
from hierfedcea.privacy.report import epsilon_curve, main, parse_overrides


def test_parse_overrides_types_every_field() -> None:
    cfg = parse_overrides(
        [
            "mode=facility",
            "noise_global=1.5",
            "noise_cluster=none",
            "secure_rng=true",
            "joint_split=(2,1,0)",
        ]
    )
    assert cfg == PrivacyConfig(
        mode="facility", noise_global=1.5, secure_rng=True, joint_split=(2.0, 1.0, 0.0)
    )
    with pytest.raises(ConfigError, match="field=value"):
        parse_overrides(["epsilon=3"])
    with pytest.raises(ConfigError, match="number"):
        parse_overrides(["delta=small"])
    with pytest.raises(ConfigError, match="true or false"):
        parse_overrides(["secure_rng=maybe"])


def test_curve_counts_rounds_and_matches_the_accountant() -> None:
    plan = plan_privacy(
        PrivacyConfig(mode="facility", noise_global=2.0, noise_cluster=3.0),
        PAPER_TIER_MAP,
        rounds=10,
    )
    curve = epsilon_curve(plan, [1, 5, 10])
    assert [s.rounds for s in curve] == [1, 5, 10]
    z_joint = (2.0**-2 + 3.0**-2) ** -0.5
    for spend, r in zip(curve, (1, 5, 10), strict=True):
        assert spend.joint.pld == pytest.approx(
            epsilon(z_joint, [(1.0, r)], delta=1e-5, accountant="pld")
        )
    assert [e.rdp for e in (s.joint for s in curve)] == sorted(s.joint.rdp for s in curve)


def test_main_prints_joint_first_and_writes_json_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_json, out_png = tmp_path / "eps.json", tmp_path / "eps.png"
    code = main(
        [
            "mode=facility",
            "--rounds",
            "8",
            "--points",
            "4",
            "--json",
            str(out_json),
            "--plot",
            str(out_png),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert text.index("joint") < text.index("global alone")
    data = json.loads(out_json.read_text())
    assert next(iter(data["final"]["epsilon"])) == "joint"
    assert [c["rounds"] for c in data["curve"]] == [2, 4, 6, 8]
    assert data["targets"]["cluster"] == 4.0
    assert data["final"]["epsilon"]["cluster"]["rdp"] == pytest.approx(4.0, rel=0.01)
    assert data["utility"] is None
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_main_refuses_bad_input() -> None:
    with pytest.raises(SystemExit):
        main(["mode=none"])
    with pytest.raises(SystemExit):
        main(["delta=2"])


def test_utility_rows_go_into_the_table_the_json_and_a_second_panel(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rows = [
        {
            "method": "hierfedcea",
            "target_epsilon_joint": 8.0,
            "no_dp": False,
            "epsilon_joint_rdp": 7.98,
            "epsilon_joint_pld": 6.3,
            "rmse_vpd_kpa": 0.0712,
            "rmse_vpd_kpa_ci95": 0.004,
            "delta_vs_inf_pct": 1.5,
        },
        {
            "method": "hierfedcea",
            "target_epsilon_joint": 2.0,
            "no_dp": False,
            "epsilon_joint_rdp": 2.0,
            "epsilon_joint_pld": 1.2,
            "rmse_vpd_kpa": 0.0731,
            "rmse_vpd_kpa_ci95": None,
            "delta_vs_inf_pct": 4.2,
        },
        {
            "method": "hierfedcea",
            "target_epsilon_joint": None,
            "no_dp": True,
            "epsilon_joint_rdp": None,
            "epsilon_joint_pld": None,
            "rmse_vpd_kpa": 0.0701,
            "rmse_vpd_kpa_ci95": 0.003,
            "delta_vs_inf_pct": 0.0,
        },
    ]
    summary = tmp_path / "privacy.json"
    summary.write_text(json.dumps({"tables": {"utility": rows}}))
    one, two = tmp_path / "one.png", tmp_path / "two.png"
    assert main(["--rounds", "4", "--plot", str(one)]) == 0
    out_json = tmp_path / "r.json"
    args = ["--rounds", "4", "--plot", str(two), "--utility", str(summary), "--json", str(out_json)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "+4.20 %" in text
    assert json.loads(out_json.read_text())["utility"] == rows

    from PIL import Image

    # the utility panel makes the figure wider than the epsilon curve alone
    assert Image.open(two).size[0] > Image.open(one).size[0]


def test_reproducible_noise_is_flagged_by_the_report(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["reproducible_noise=true", "--rounds", "2", "--points", "1"]) == 0
    assert REPRODUCIBLE_NOISE_WARNING in " ".join(capsys.readouterr().out.split())


@pytest.mark.slow
def test_the_audit_command_writes_its_table_json_and_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_json, out_png = tmp_path / "audit.json", tmp_path / "audit.png"
    args = ["--audit", "--audit-trials", "20", "--json", str(out_json), "--plot", str(out_png)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "BREAKS the bound" in printed  # seed-known noise, at least at epsilon 1
    data = json.loads(out_json.read_text())
    rows = data["rows"]
    assert [(r["epsilon"], r["noise"]) for r in rows][-1] == (None, "none")
    assert {r["noise"] for r in rows} == {"secret", "seed-known", "none"}
    assert all(0.0 <= r["tpr_ci"][0] <= r["tpr"] <= r["tpr_ci"][1] <= 1.0 for r in rows)
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
