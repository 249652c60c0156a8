"""The experiment pipeline end to end on a tiny fleet: plan, run (in-process), summarise, report."""

from __future__ import annotations

import dataclasses
import json

import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.experiments.report import write_report
from hierfedcea.experiments.runner import RunnerOptions, execute, read_manifest
from hierfedcea.experiments.spec import plan_jobs, spec_from_mapping
from hierfedcea.experiments.summarize import read_summaries, summarize

COMMON = {
    "seeds": [0],
    "overrides": {
        "num-facilities": 4,
        "num-server-rounds": 2,
        "fleet.data-days": 0.5,
        "eval.round-hours": 1.0,
        "eval.final-days": 0.05,
        "engine.bytes-every": 1,
    },
}
EXPERIMENTS = {
    "table2": {"methods": ["local", "centralized", "current-tl", "fedavg", "hierfedcea"]},
    "communication": {"methods": ["fedavg", "hierfedcea"]},
    "privacy": {
        "methods": ["hierfedcea"],
        "variants": {
            "eps8": {"privacy.target-epsilon-joint": 8.0},
            "epsinf": {"privacy.mode": "none"},
        },
    },
    "byzantine": {
        "methods": ["hierfedcea", "fedavg"],
        "variants": {
            "clean": {},
            "sign-flip30": {"attack.kind": "sign-flip", "attack.fraction": 0.3},
        },
    },
    "coldstart": {
        "methods": ["hierfedcea", "local"],
        "overrides": {"coldstart.facility": 0, "coldstart.join-round": 2},
    },
}


@pytest.mark.slow
def test_plan_run_summarise_report(tmp_path, one_torch_thread, no_run_figures):
    specs = [spec_from_mapping(n, d, "tiny", COMMON) for n, d in EXPERIMENTS.items()]
    plan = plan_jobs(specs)
    # Table II's fedavg and hierfedcea are also communication's jobs and Byzantine's clean runs
    # table2 5 + privacy 2 + byzantine sign-flip 2 + cold start 2
    assert len(plan.jobs) == 5 + 2 + 2 + 2
    options = RunnerOptions(engine="inprocess", echo=False, pooled_workers=1)
    manifest = execute(plan, tmp_path, profile="tiny", options=options)
    assert all(j["status"] == "done" for j in manifest["jobs"].values())
    assert sorted(r["kind"] for r in manifest["runs"].values()) == ["federated", "pooled"]

    summary_dir = summarize(tmp_path, echo=False)
    summaries = read_summaries(summary_dir)
    assert summaries.names == [""]  # no protocols: the summaries as before
    s = summaries.protocols[""]
    assert set(s) == set(EXPERIMENTS)
    rows = {r["method"]: r for r in s["table2"]["tables"]["main"]}
    assert list(rows) == ["local", "centralized", "current-tl", "fedavg", "hierfedcea"]
    assert all(r["rmse_vpd_kpa_mean"] > 0 for r in rows.values())
    assert "wilcoxon_vs_current-tl_p" in rows["hierfedcea"]
    assert rows["local"]["energy_reduction_pct_n"] == 0  # the reference itself
    assert s["table2"]["series"]["convergence"]["hierfedcea"]["x"] == [0, 1]
    comm = {r["method"]: r for r in s["communication"]["tables"]["main"]}
    assert comm["hierfedcea"]["payload_bytes_up"] == 35 * 4  # the paper's 18 + 17 float32
    assert comm["fedavg"]["payload_bytes_up"] == 36 * 4
    assert comm["hierfedcea"]["flower_bytes_up_mean"] > comm["hierfedcea"]["payload_bytes_up"]
    eps = {r["variant"]: r for r in s["privacy"]["tables"]["main"]}
    assert eps["eps8"]["epsilon_joint_rdp_mean"] == pytest.approx(8.0, rel=0.02)
    assert eps["epsinf"]["no_dp"]
    assert eps["epsinf"]["delta_vs_inf_kpa_mean"] == 0.0
    byz = {r["variant"]: r for r in s["byzantine"]["tables"]["main"] if r["method"] == "hierfedcea"}
    assert byz["sign-flip30"]["attackers"] == 1  # round(0.3 * 4)
    assert 0.0 <= byz["sign-flip30"]["trust_attackers"] <= 1.0
    # the privacy report's utility column reads this summary
    from hierfedcea.privacy.report import load_utility

    utility = load_utility(summary_dir / "privacy.json")
    assert [u["no_dp"] for u in utility] == [False, True]
    assert utility[1]["delta_vs_inf_pct"] == 0.0
    cold = {r["method"]: r for r in s["coldstart"]["tables"]["main"]}
    assert cold["hierfedcea"]["last_day_observed"] == 0.0  # joins in the last round

    report = write_report(summary_dir, tmp_path / "report", results_dir=tmp_path / "results")
    text = report.read_text()
    assert "## Table II" in text
    assert "## Verdicts at a glance" in text
    assert "![results_table2_convergence.png](img/results_table2_convergence.png)" in text
    assert (tmp_path / "report" / "img" / "results_table2_convergence.png").exists()
    assert (tmp_path / "results" / "table2.json").exists()

    # resume: nothing is run again
    again = execute(plan, tmp_path, profile="tiny", options=options)
    assert all(j.get("reused") for j in again["jobs"].values())
    assert len(read_manifest(tmp_path)["runs"]) == 2
    run_summary = json.loads((tmp_path / "summary" / "run.json").read_text())
    assert run_summary["jobs"] == len(plan.jobs)
    # in-process nodes run one message at a time: no state update is lost
    assert run_summary["state_audit"]["total"]["lost"] == 0
    assert run_summary["state_audit"]["total"]["facility_rounds"] > 0

    # a job whose final evaluation lost replies is not done: the next invocation re-runs it
    entry = again["jobs"]["hierfedcea-seed0"]
    final_path = tmp_path / entry["dir"] / "final.json"
    final = json.loads(final_path.read_text())
    final["missing_replies"] = 2
    final_path.write_text(json.dumps(final))
    third = execute(plan, tmp_path, profile="tiny", options=options)
    assert not third["jobs"]["hierfedcea-seed0"].get("reused")
    assert third["jobs"]["hierfedcea-seed0"]["status"] == "done"
    assert all(j.get("reused") for n, j in third["jobs"].items() if n != "hierfedcea-seed0")

    # rerun: an experiment's jobs run again on request, the others are reused
    fourth = execute(
        plan, tmp_path, profile="tiny", options=dataclasses.replace(options, rerun=("coldstart",))
    )
    assert {n for n, j in fourth["jobs"].items() if not j.get("reused")} == {
        "hierfedcea-seed0-coldstart",
        "local-seed0-coldstart",
    }
    fifth = execute(
        plan,
        tmp_path,
        profile="tiny",
        options=dataclasses.replace(options, rerun=("table2:pooled",)),
    )
    assert {n for n, j in fifth["jobs"].items() if not j.get("reused")} == {
        "centralized-seed0",
        "current-tl-seed0",
    }
    with pytest.raises(ConfigError, match="table9"):
        execute(
            plan, tmp_path, profile="tiny", options=dataclasses.replace(options, rerun=("table9",))
        )


CLIP = {"privacy.mode": "clip-only"}  # the clip-only control (conf/experiments.yaml)


@pytest.mark.slow
def test_two_protocols_and_clip_only_end_to_end(tmp_path, one_torch_thread, no_run_figures):
    common = {
        **COMMON,
        "overrides": {**COMMON["overrides"], "num-facilities": 3},
        "protocols": {"paper": {}, "long": {"training.local-steps": 2}},
    }
    spec = spec_from_mapping(
        "table2",
        {
            "methods": ["local", "centralized", "hierfedcea"],
            "variants": {"main": {}, "clip-only": CLIP},
            "analysis": {"main-variant": "main", "clip-variant": "clip-only"},
        },
        "tiny",
        common,
    )
    plan = plan_jobs([spec])
    assert len(plan.jobs) == 2 * 3 * 2
    options = RunnerOptions(engine="inprocess", echo=False, pooled_workers=1)
    manifest = execute(plan, tmp_path, profile="tiny", options=options)
    assert all(j["status"] == "done" for j in manifest["jobs"].values())
    assert manifest["experiments"]["table2"]["protocols"]["long"] == {"training.local-steps": 2}
    summaries = read_summaries(summarize(tmp_path, echo=False))
    assert summaries.names == ["paper", "long"]
    for protocol in summaries.names:
        t2 = summaries.protocols[protocol]["table2"]
        clip = {r["method"]: r for r in t2["tables"]["clip"]}
        assert set(clip) == {"local", "centralized", "hierfedcea"}
        # the control really clips: it trains a different model than the main row, for the
        # methods that add no noise too
        for method in ("local", "centralized", "hierfedcea"):
            assert clip[method]["dp_minus_clip_kpa_mean"] != 0.0, (protocol, method)
    budget = summaries.run["budget"]["experiments"]["table2"]
    assert budget["long"]["local_steps"] == [2]
    assert budget["paper"]["local_steps"] == [5]
    text = write_report(tmp_path / "summary", tmp_path / "report").read_text()
    assert "RMSE ours (paper) | RMSE ours (long)" in text
    assert "* `long`: `training.local-steps=2`" in text
