"""Turn a run directory into summaries: ``summary/<experiment>.json`` and one CSV per table.

The summaries are small (numbers, curves, no raw rounds) and are what ``results/`` commits:
the report (:mod:`hierfedcea.experiments.report`) reads only them and the paper's figures.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from hierfedcea.experiments.analysis import ANALYSES
from hierfedcea.experiments.collect import Outputs
from hierfedcea.experiments.integrity import StateAudit, audit_job, merge_audits
from hierfedcea.results import atomic_write_json

__all__ = ["busy_seconds", "read_summaries", "summarize", "write_csv"]


def _cell(value: Any) -> Any:
    if isinstance(value, list | tuple | dict):
        return json.dumps(value)
    return value


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Write ``rows`` (dicts) as CSV; columns in first-seen order, lists as JSON."""
    columns = list(dict.fromkeys(k for r in rows for k in r))
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _cell(row.get(k)) for k in columns})


def summarize(output_dir: Path, summary_dir: Path | None = None, *, echo: bool = True) -> Path:
    """Analyse every experiment of ``output_dir``; return the summary directory.

    Writes ``<summary_dir>/<experiment>.json`` (setup, tables, facts, curves, missing jobs),
    ``<experiment>-<table>.csv`` and ``run.json`` (profile, wall times of the runs).
    """
    outputs = Outputs(output_dir)
    summary_dir = Path(summary_dir or outputs.output_dir / "summary")
    summary_dir.mkdir(parents=True, exist_ok=True)
    for name in outputs.experiments:
        analysis = ANALYSES.get(name)
        if analysis is None:
            continue
        t0 = time.perf_counter()
        summary = analysis(outputs, name).to_dict()
        summary["profile"] = outputs.profile
        atomic_write_json(summary_dir / f"{name}.json", summary)
        for table, rows in summary["tables"].items():
            write_csv(summary_dir / f"{name}-{table}.csv", rows)
        if echo:
            print(f"summary {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    manifest = outputs.manifest
    runs = manifest.get("runs", {})
    audit = state_audit(outputs)
    atomic_write_json(
        summary_dir / "run.json",
        {
            "profile": outputs.profile,
            "experiments": outputs.experiments,
            "jobs": len(manifest.get("jobs", {})),
            "runs": {
                name: {k: v for k, v in info.items() if k != "jobs"} | {"jobs": len(info["jobs"])}
                for name, info in runs.items()
            },
            "total_run_seconds": busy_seconds(runs.values()),
            "jobs_per_experiment": {
                e: len(manifest["experiments"][e]["rows"]) for e in outputs.experiments
            },
            # the runs that made the results in use (a superseded run is listed, not counted)
            "experiment_seconds": {
                e: busy_seconds(
                    runs[name]
                    for name in {
                        str(manifest["jobs"].get(row["job"], {}).get("run"))
                        for row in manifest["experiments"][e]["rows"]
                    }
                    if name in runs
                )
                for e in outputs.experiments
            },
            "state_audit": audit,
        },
    )
    return summary_dir


def state_audit(outputs: Outputs) -> dict[str, Any]:
    """Lost state updates (:mod:`hierfedcea.experiments.integrity`) per experiment and per run.

    Only the jobs each experiment uses (from the manifest); pooled baselines have no
    per-round facility state and are skipped.
    """
    manifest = outputs.manifest
    per_job: dict[str, StateAudit] = {}
    for name, entry in manifest.get("jobs", {}).items():
        if entry.get("kind") != "federated" or entry.get("status") != "done":
            continue
        job = outputs.job(name)
        per_job[name] = audit_job(job.rounds(), job.final)
        job.drop_rounds()
    by_run: dict[str, list[StateAudit]] = {}
    for name, a in per_job.items():
        by_run.setdefault(str(manifest["jobs"][name].get("run")), []).append(a)
    experiments = {
        e: merge_audits(
            per_job[r["job"]] for r in manifest["experiments"][e]["rows"] if r["job"] in per_job
        ).to_dict()
        for e in outputs.experiments
    }
    return {
        "experiments": experiments,
        "runs": {run: merge_audits(a).to_dict() for run, a in sorted(by_run.items())},
        "total": merge_audits(per_job.values()).to_dict(),
    }


def busy_seconds(runs: Iterable[dict[str, Any]]) -> float:
    """Wall time covered by ``runs`` (their [start, start + wall] intervals merged).

    Runs that overlap (the pooled baselines run beside the ``flwr run`` s) count once;
    the idle time between two invocations is not counted.
    """
    spans = sorted(
        (float(r["started_at"]), float(r["started_at"]) + float(r.get("wall_seconds", 0.0)))
        for r in runs
        if "started_at" in r
    )
    total, end = 0.0, -math.inf
    for start, stop in spans:
        if stop <= end:
            continue
        total += stop - max(start, end)
        end = stop
    return total


def read_summaries(summary_dir: Path) -> dict[str, dict[str, Any]]:
    """Every ``<experiment>.json`` of ``summary_dir`` (and ``run.json`` as ``"_run"``)."""
    out: dict[str, dict[str, Any]] = {}
    for path in sorted(Path(summary_dir).glob("*.json")):
        key = "_run" if path.stem == "run" else path.stem
        out[key] = json.loads(path.read_text(encoding="utf-8"))
    return out
