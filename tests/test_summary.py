"""The end of a run: the summary printed last, the figure's data, the single-run report.

One tiny in-process run (the ServerApp's job loop over an in-process Grid) and one of two
multiplexed jobs; every figure the summary prints is checked against numbers computed here
from the run's own final.json and rounds.jsonl.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from matplotlib.collections import PathCollection

from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.experiments.report import main as report_main
from hierfedcea.figure import build_figure
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.outcome import crop_families, read_outcome
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs
from hierfedcea.summary import (
    HEADER,
    REPRODUCIBLE_NOISE_NOTE,
    finish_run,
    reproducible_noise,
    summary_lines,
)
from tests.clients.test_facility_client import SMALL  # 4 facilities, 3 rounds, tiny horizons


def _run(out: Path, **extra: object) -> RunConfig:
    cfg = with_overrides(RunConfig(), {**SMALL, **extra, "output-dir": str(out)})
    grid = InProcessGrid(client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg))
    run_jobs(grid, cfg, echo=True)
    return cfg


@pytest.fixture(scope="module")
def one_job(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("one") / "run"
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        _run(out)
    return out, buffer.getvalue()


def _summary_block(stdout: str) -> list[str]:
    lines = stdout.rstrip("\n").splitlines()
    return lines[lines.index(HEADER) :]


def test_the_summary_is_the_last_output_and_at_most_twelve_lines(one_job):
    out, stdout = one_job
    block = _summary_block(stdout)
    assert len(block) <= 12
    assert block[-2] == f"outputs    {out.resolve()}"
    assert block[-1] == f"figure     {out.resolve() / 'summary.png'}"
    assert not any("DEBUG" in line for line in block)


def test_the_summary_reports_the_final_evaluation_not_the_last_round(one_job):
    out, stdout = one_job
    text = "\n".join(_summary_block(stdout))
    final = read_final(out)["facilities"]
    rmse = {fid: m["rmse_vpd_kpa"] for fid, m in final.items()}
    values = np.array(list(rmse.values()))
    worst = max(rmse, key=rmse.__getitem__)
    assert f"{values.mean():.3f} kPa fleet mean, final evaluation over 0.25 days from day 10" in (
        text
    )
    assert f"median facility {np.median(values):.3f} kPa" in text
    assert f"worst {values.max():.3f} kPa ({worst})" in text
    energy = np.mean([m["energy_kwh_m2_day"] for m in final.values()])
    assert f"energy     {energy:.2f} kWh/m2/day" in text
    rdp = max(m["privacy.epsilon-joint-rdp"] for m in final.values())
    pld = max(m["privacy.epsilon-joint-pld"] for m in final.values())
    assert f"joint {rdp:.2f} (RDP) / {pld:.2f} (PLD) at delta 1e-05" in text
    assert "4 facilities, 3/3 rounds" in text
    rounds = read_rounds(out)
    sized = [r for r in rounds if r["bytes_up"]]
    up = np.mean([sum(r["bytes_up"].values()) for r in sized]) * 3
    assert f"up {up / 1e3:.2f} kB" in text


def test_the_figure_plots_the_runs_own_numbers(one_job):
    out, _ = one_job
    job = read_outcome(out)
    fig = build_figure(job)
    rounds_ax, final_ax, eps_ax = fig.axes[:3]
    rounds = read_rounds(out)
    per_round = [[m["eval.rmse_vpd_kpa"] for m in r["facilities"].values()] for r in rounds]
    mean, median, worst = (line.get_ydata() for line in rounds_ax.lines[:3])
    np.testing.assert_allclose(mean, [np.mean(v) for v in per_round])
    np.testing.assert_allclose(median, [np.median(v) for v in per_round])
    np.testing.assert_allclose(worst, [np.max(v) for v in per_round])
    np.testing.assert_array_equal(rounds_ax.lines[0].get_xdata(), [0, 1, 2])
    # final RMSE by crop family: one scatter per family holding exactly its facilities
    final = read_final(out)["facilities"]
    families = crop_families(job.cfg)
    labels = [t.get_text() for t in final_ax.get_xticklabels()]
    scatters = [c for c in final_ax.collections if isinstance(c, PathCollection)]
    assert len(scatters) == len(labels)
    for i, coll in enumerate(scatters):
        family = labels[i].replace(" ", "_")
        expected = sorted(m["rmse_vpd_kpa"] for f, m in final.items() if families[f] == family)
        np.testing.assert_allclose(sorted(coll.get_offsets()[:, 1]), expected)
    assert sum(len(c.get_offsets()) for c in scatters) == 4
    eps = [max(m["privacy.epsilon-joint-rdp"] for m in r["facilities"].values()) for r in rounds]
    np.testing.assert_allclose(eps_ax.lines[0].get_ydata(), eps)
    assert (out / "summary.png").stat().st_size > 10_000


def test_hierfedcea_report_on_a_single_run_writes_markdown_beside_the_figure(one_job, capsys):
    out, _ = one_job
    assert report_main([str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    page = Path(printed["report"])
    assert page == out.resolve() / "summary.md"
    text = page.read_text()
    values = [m["rmse_vpd_kpa"] for m in read_final(out)["facilities"].values()]
    assert f"| RMSE VPD | {np.mean(values):.3f} kPa fleet mean" in text
    assert "![hierfedcea-full-seed0](summary.png)" in text


@pytest.mark.slow
def test_a_multiplexed_run_summarises_each_job_and_reports_them(tmp_path, capsys):
    out = tmp_path / "multi"
    _run(out, jobs=json.dumps([{"seed": 0}, {"seed": 1, "privacy.mode": "none"}]))
    block = _summary_block(capsys.readouterr().out)
    assert len(block) <= 12
    names = ["hierfedcea-full-seed0", "hierfedcea-full-seed1"]
    for name in names:
        values = [m["rmse_vpd_kpa"] for m in read_final(out / name)["facilities"].values()]
        row = next(line for line in block if line.strip().startswith(name))
        assert f"{np.mean(values):.3f}" in row
        assert (out / name / "summary.png").exists()
    assert "no DP" in next(line for line in block if names[1] in line)
    assert block[-1] == f"figures    {out.resolve()}/<job>/summary.png (2)"
    assert report_main([str(out)]) == 0
    assert (out / "summary.md").exists()
    assert all((out / name / "summary.md").exists() for name in names)


def _outcome(**privacy: Any) -> SimpleNamespace:
    return SimpleNamespace(cfg=SimpleNamespace(privacy=PrivacyConfig(**privacy)))


def test_the_reproducible_noise_flag_follows_the_config():
    assert reproducible_noise(_outcome(reproducible_noise=True))
    assert not reproducible_noise(_outcome(reproducible_noise=False))
    assert not reproducible_noise(_outcome())  # secret noise by default
    # nothing accounted, nothing to flag
    assert not reproducible_noise(_outcome(mode="clip-only", reproducible_noise=True))
    assert not reproducible_noise(_outcome(mode="none", reproducible_noise=True))


def test_no_dp_run_says_so_and_prints_no_epsilon(one_job):
    out, _ = one_job
    job = read_outcome(out)
    cfg = dataclasses.replace(job.cfg, privacy=dataclasses.replace(job.cfg.privacy, mode="none"))
    lines = summary_lines(
        [dataclasses.replace(job, cfg=cfg, epsilon={})],
        root=out,
        wall_seconds=1.0,
        figures=[],
    )
    text = "\n".join(lines)
    assert "no differential privacy" in text
    assert REPRODUCIBLE_NOISE_NOTE not in text


def test_a_run_of_many_jobs_leaves_the_figures_to_hierfedcea_report(one_job):
    out, _ = one_job
    before = (out / "summary.png").stat().st_mtime_ns
    lines = finish_run(out, [out, out], 1.0, echo=False, max_figures=1)
    assert lines[-1] == f"figures    hierfedcea-report {out} draws one per job"
    assert (out / "summary.png").stat().st_mtime_ns == before
