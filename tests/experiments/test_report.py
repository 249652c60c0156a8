"""The report from hand-made outputs: protocols side by side, verdicts per protocol, and a
report that still reads with one protocol (or with the summaries committed before protocols)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierfedcea.experiments.report import write_report
from hierfedcea.experiments.summarize import summarize
from tests.experiments._fake import FakeRun

CLIP = {"privacy.mode": "clip-only"}  # the clip-only control (conf/experiments.yaml)
PROTOCOLS = {"paper": {}, "credible": {"training.lr": 0.05}}
REPO = Path(__file__).resolve().parents[2]


def fake_run(tmp_path: Path, protocols: dict) -> Path:
    run = FakeRun(tmp_path / "run")
    (tmp_path / "run").mkdir()
    for protocol, extra in protocols.items():
        shift = 0.0 if protocol != "credible" else -0.01
        for seed in range(3):
            for method, base in (("local", 0.09), ("fedavg", 0.085), ("hierfedcea", 0.07)):
                curve = [[0.10] * 4, [0.095] * 4, [0.085] * 4]
                common = {"strategy": method, **extra}
                value = base + shift + 0.002 * seed
                for variant, more, delta in (("main", {}, 0.0), ("clip-only", CLIP, -0.004)):
                    run.add(
                        "table2",
                        method,
                        seed,
                        {**common, **more},
                        [value + delta] * 4,
                        curve,
                        variant=variant,
                        protocol=protocol,
                    )
            for variant, more, value in (
                ("eps4", {"privacy.target-epsilon-joint": 4.0}, 0.072),
                ("epsinf", {"privacy.mode": "none"}, 0.075),
                ("clip-only", CLIP, 0.069),
            ):
                run.add(
                    "privacy",
                    "hierfedcea",
                    seed,
                    {"strategy": "hierfedcea", **extra, **more},
                    [value + shift + 0.001 * seed] * 4,
                    variant=variant,
                    protocol=protocol,
                )
    return run.write(protocols=protocols, analysis={"table2": {"main-variant": "main"}})


@pytest.mark.slow
def test_two_protocols_side_by_side(tmp_path):
    root = fake_run(tmp_path, PROTOCOLS)
    summary = summarize(root, echo=False)
    report = write_report(summary, tmp_path / "report", results_dir=tmp_path / "results")
    text = report.read_text()
    assert "## Protocols" in text
    assert "* `credible`: `training.lr=0.05`" in text
    assert "* `paper`: no overrides" in text
    assert "| ours (paper) | verdict (paper) | ours (credible) | verdict (credible) |" in text
    assert "RMSE ours (paper) | RMSE ours (credible)" in text
    assert "main - clip (paper) | main - clip (credible)" in text
    assert "vs clip-only % (paper) | vs clip-only % (credible)" in text
    assert "## What the testbed can and cannot say" in text
    assert "Protocol `paper`:" in text
    assert "Protocol `credible`:" in text
    assert "Kendall's W" in text
    assert "## Profile and budget" in text
    # a claim judged per protocol: HierFedCEA below FedAvg by 0.015 in every seed
    line = next(
        row
        for row in text.splitlines()
        if row.startswith("| HierFedCEA has lower RMSE_VPD than fedavg")
    )
    assert line.count("**reproduced**") == 2
    # the figures of each protocol, and the summaries copied with their layout
    assert (tmp_path / "report" / "img" / "paper" / "results_table2_convergence.png").exists()
    assert "](img/credible/results_table2_convergence.png)" in text
    assert (tmp_path / "results" / "credible" / "table2.json").exists()
    assert (tmp_path / "results" / "run.json").exists()
    assert "\n\n\n" not in text


@pytest.mark.slow
def test_one_protocol_reads_as_before(tmp_path):
    root = fake_run(tmp_path, {"paper": {}})
    text = write_report(summarize(root, echo=False), tmp_path / "report").read_text()
    assert "| claim | where | paper | ours | verdict |" in text
    assert "RMSE ours (paper)" not in text
    assert "| method | RMSE paper | RMSE ours | verdict |" in text
    assert "](img/paper/results_table2_convergence.png)" in text


@pytest.mark.slow
def test_the_committed_summaries_still_render(tmp_path):
    results = REPO / "results"
    if not (results / "table2.json").exists():
        pytest.skip("no summaries committed in the old layout")
    text = write_report(results, tmp_path / "report").read_text()
    assert "## Table II: federation benefit" in text
    assert "## Byzantine robustness" in text
