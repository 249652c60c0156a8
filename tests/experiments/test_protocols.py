"""Protocols through the outputs: one view per protocol, summaries per protocol, the budget."""

from __future__ import annotations

import json

import pytest

from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.experiments.budget import JobCost, format_budget, manifest_budget, plan_budget
from hierfedcea.experiments.collect import Outputs
from hierfedcea.experiments.spec import plan_jobs, spec_from_mapping
from hierfedcea.experiments.summarize import read_summaries, summarize
from tests.experiments._fake import FakeRun

PROTOCOLS = {"paper": {}, "credible": {"training.lr": 0.05}}


def two_protocol_run(tmp_path) -> FakeRun:
    run = FakeRun(tmp_path)
    for protocol, shift in (("paper", 0.0), ("credible", -0.01)):
        for seed in (0, 1):
            for method, base in (("fedavg", 0.08), ("hierfedcea", 0.07)):
                overrides = {"strategy": method, **PROTOCOLS[protocol]}
                rmse = [base + shift + 0.001 * seed] * 4
                run.add("table2", method, seed, overrides, rmse, [[0.1] * 4], protocol=protocol)
    # a missing credible job
    run.jobs["credible-fedavg-seed1"]["status"] = "failed: boom"
    run.write(protocols=PROTOCOLS)
    return run


def test_a_protocol_view_sees_only_its_rows(tmp_path):
    outputs = Outputs(two_protocol_run(tmp_path).root)
    assert outputs.protocols == ["paper", "credible"]
    assert outputs.protocol_overrides() == PROTOCOLS
    paper, credible = outputs.for_protocol("paper"), outputs.for_protocol("credible")
    assert {r.protocol for r in paper.rows("table2")} == {"paper"}
    assert len(list(paper.rows("table2"))) == 4
    assert len(list(credible.rows("table2"))) == 3  # the failed job is skipped
    assert credible.missing("table2") == ["credible-fedavg-seed1: failed: boom"]
    assert paper.missing("table2") == []
    assert {r["protocol"] for r in credible.meta("table2")["rows"]} == {"credible"}
    assert len(outputs.meta("table2")["rows"]) == 8  # the unfiltered outputs see all
    # views share the cached job outputs
    job = paper.job("paper-fedavg-seed0")
    assert outputs.job("paper-fedavg-seed0") is job


def test_summaries_per_protocol_and_the_run_record(tmp_path):
    root = two_protocol_run(tmp_path).root
    summary_dir = summarize(root, echo=False)
    assert (summary_dir / "paper" / "table2.json").exists()
    assert (summary_dir / "credible" / "table2-main.csv").exists()
    assert not (summary_dir / "table2.json").exists()
    s = read_summaries(summary_dir)
    assert s.names == ["paper", "credible"]
    assert s.experiments() == ["table2"]
    rows = {
        p: {r["method"]: r for r in s.protocols[p]["table2"]["tables"]["main"]} for p in s.names
    }
    assert rows["paper"]["fedavg"]["rmse_vpd_kpa_mean"] == pytest.approx(0.0805)
    assert rows["credible"]["fedavg"]["rmse_vpd_kpa_mean"] == pytest.approx(0.07)  # one seed
    assert s.protocols["credible"]["table2"]["protocol"] == "credible"
    assert s.run["protocols"] == PROTOCOLS
    assert s.run["budget"]["total"]["jobs"] == 8
    assert set(s.run["protocol_experiment_seconds"]) == {"paper", "credible"}
    assert set(s.run["state_audit"]["protocols"]) == {"paper", "credible"}


def test_legacy_summaries_are_one_unnamed_protocol(tmp_path):
    (tmp_path / "table2.json").write_text(json.dumps({"experiment": "table2"}))
    (tmp_path / "run.json").write_text(json.dumps({"profile": "full"}))
    s = read_summaries(tmp_path)
    assert s.names == [""]
    assert s.protocols[""]["table2"] == {"experiment": "table2"}
    assert s.run["profile"] == "full"


def test_job_costs_add_up():
    fed = with_overrides(
        RunConfig(),
        {
            "num-facilities": 4,
            "num-server-rounds": 3,
            "training.local-steps": 5,
            "eval.round-hours": 6.0,
            "eval.final-days": 2.0,
        },
    )
    c = JobCost.of(fed, "federated")
    assert (c.facility_rounds, c.sgd_steps) == (12, 60)
    assert c.round_eval_facility_days == pytest.approx(4 * 3 * 6 / 24)
    assert c.final_eval_facility_days == 8.0
    central = JobCost.of(with_overrides(fed, {"strategy": "centralized"}), "pooled")
    assert (central.sgd_steps, central.facility_rounds) == (4 * 3 * 5, 0)
    tl = JobCost.of(with_overrides(fed, {"strategy": "current-tl"}), "pooled")
    assert tl.sgd_steps == 4 * (3 * 3 * 5 + 3 * 5)  # every facility pre-trains its own model


def test_the_budget_counts_shared_jobs_once_and_charges_them_to_the_first_user():
    common = {"seeds": [0, 1], "overrides": {"num-facilities": 4, "num-server-rounds": 3}}
    a = spec_from_mapping("a", {"methods": ["fedavg", "centralized"]}, "x", common)
    b = spec_from_mapping(
        "b",
        {"methods": ["fedavg"], "protocols": {"": {}, "long": {"num-server-rounds": 6}}},
        "x",
        common,
    )
    plan = plan_jobs([a, b])
    budget = plan_budget(plan)
    total = budget["total"]
    assert (total["jobs"], total["federated_jobs"], total["pooled_jobs"]) == (6, 4, 2)
    # fedavg x 2 seeds at T = 3 (shared by a and b's unnamed protocol) and at T = 6
    assert total["facility_rounds"] == 2 * 4 * 3 + 2 * 4 * 6
    ea, eb = budget["experiments"]["a"][""], budget["experiments"]["b"]
    assert (ea["jobs"], ea["own_jobs"], ea["seeds"]) == (4, 4, [0, 1])
    assert (eb[""]["jobs"], eb[""]["own_jobs"]) == (2, 0)  # a ran them first
    assert eb[""]["facility_rounds"] == 2 * 4 * 3
    assert eb[""]["own_facility_rounds"] == 0
    assert eb["long"]["rounds"] == [6]
    own = (
        ea["own_facility_rounds"]
        + eb[""]["own_facility_rounds"]
        + eb["long"]["own_facility_rounds"]
    )
    assert own == total["facility_rounds"]
    final = sum(
        e["own_final_eval_facility_days"]
        for p in budget["experiments"].values()
        for e in p.values()
    )
    assert final == pytest.approx(total["final_eval_facility_days"])
    assert "total" in format_budget(budget)
    # the manifest's budget is the plan's
    manifest = {
        "jobs": {j.name: {"overrides": dict(j.overrides), "kind": j.kind} for j in plan.jobs},
        "experiments": {
            e.name: {"rows": [r.to_dict() for r in plan.rows_of(e.name)]} for e in plan.experiments
        },
    }
    assert manifest_budget(manifest) == budget


def test_stale_one_protocol_summaries_are_not_read_as_a_protocol(tmp_path):
    (tmp_path / "paper").mkdir()
    (tmp_path / "paper" / "table2.json").write_text(json.dumps({"experiment": "table2"}))
    (tmp_path / "table2.json").write_text(json.dumps({"experiment": "old"}))  # a leftover
    (tmp_path / "run.json").write_text(json.dumps({"protocols": {"paper": {}}}))
    assert read_summaries(tmp_path).names == ["paper"]


def test_the_results_copy_mirrors_the_summaries(tmp_path):
    from hierfedcea.experiments.report import _mirror

    source, out = tmp_path / "summary", tmp_path / "results"
    (source / "paper").mkdir(parents=True)
    (source / "paper" / "table2.json").write_text("{}")
    (source / "run.json").write_text("{}")
    out.mkdir()
    (out / "table2.json").write_text("{}")  # the one-protocol layout of an earlier run
    (out / "table2-main.csv").write_text("")
    (out / "README").write_text("kept")  # not a summary
    _mirror(source, out)
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert files == ["README", "paper/table2.json", "run.json"]
