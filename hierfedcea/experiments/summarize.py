"""Turn a run directory into summaries: ``summary/<protocol>/<experiment>.json`` and CSVs.

The summaries are small (numbers, curves, no raw rounds) and are what ``results/`` commits:
the report (:mod:`hierfedcea.experiments.report`) reads only them and the paper's figures.
Every experiment is analysed once per protocol, on that protocol's rows; a run without
protocols (one unnamed protocol) writes ``summary/<experiment>.json`` as before.
``summary/run.json`` holds what is not per protocol: the runs' wall times, the budget
(:mod:`hierfedcea.experiments.budget`), the protocols' overrides and the state audit.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hierfedcea.experiments.analysis import ANALYSES
from hierfedcea.experiments.budget import manifest_budget
from hierfedcea.experiments.collect import Outputs
from hierfedcea.experiments.integrity import StateAudit, audit_job, merge_audits
from hierfedcea.results import atomic_write_json

__all__ = ["SummarySet", "busy_seconds", "read_summaries", "summarize", "write_csv"]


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
    """Analyse every experiment of ``output_dir`` under each protocol; return the summary dir.

    Writes ``<summary_dir>/<protocol>/<experiment>.json`` (setup, tables, facts, curves,
    missing jobs) and ``<experiment>-<table>.csv`` beside it (directly in ``summary_dir``
    for the unnamed protocol), and ``run.json`` (profile, protocols, wall times of the runs,
    budget, state audit).
    """
    outputs = Outputs(output_dir)
    summary_dir = Path(summary_dir or outputs.output_dir / "summary")
    summary_dir.mkdir(parents=True, exist_ok=True)
    for protocol in outputs.protocols:
        view = outputs.for_protocol(protocol)
        where = summary_dir / protocol if protocol else summary_dir
        where.mkdir(parents=True, exist_ok=True)
        for name in outputs.experiments:
            analysis = ANALYSES.get(name)
            if analysis is None or not view.meta(name)["rows"]:
                continue
            t0 = time.perf_counter()
            summary = analysis(view, name).to_dict()
            summary["profile"] = outputs.profile
            summary["protocol"] = protocol
            atomic_write_json(where / f"{name}.json", summary)
            for table, rows in summary["tables"].items():
                write_csv(where / f"{name}-{table}.csv", rows)
            if echo:
                label = f"{name} ({protocol})" if protocol else name
                print(f"summary {label}: {time.perf_counter() - t0:.1f} s", flush=True)
    atomic_write_json(summary_dir / "run.json", run_record(outputs))
    return summary_dir


def _seconds(outputs: Outputs, runs: dict[str, Any], protocol: str | None) -> dict[str, float]:
    """Busy time of the runs that made each experiment's results in use (one protocol or all)."""
    manifest = outputs.manifest
    view = outputs if protocol is None else outputs.for_protocol(protocol)
    out = {}
    for e in outputs.experiments:
        used = {str(manifest["jobs"].get(r["job"], {}).get("run")) for r in view.meta(e)["rows"]}
        if view.meta(e)["rows"]:
            out[e] = busy_seconds(runs[name] for name in used if name in runs)
    return out


def run_record(outputs: Outputs) -> dict[str, Any]:
    """``run.json``: what the summaries of every protocol share (see the module docstring)."""
    manifest = outputs.manifest
    runs = manifest.get("runs", {})
    return {
        "profile": outputs.profile,
        "experiments": outputs.experiments,
        "protocols": outputs.protocol_overrides(),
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
        "experiment_seconds": _seconds(outputs, runs, None),
        "protocol_experiment_seconds": {
            p: _seconds(outputs, runs, p) for p in outputs.protocols if p
        },
        "budget": manifest_budget(manifest),
        "state_audit": state_audit(outputs),
    }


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
    protocols: dict[str, dict[str, int]] = {}
    for p in outputs.protocols:
        view = outputs.for_protocol(p)
        jobs = {r["job"] for e in outputs.experiments for r in view.meta(e)["rows"]}
        protocols[p] = merge_audits(per_job[j] for j in sorted(jobs) if j in per_job).to_dict()
    return {
        "experiments": experiments,
        "protocols": protocols,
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


@dataclass
class SummarySet:
    """The summaries of one run directory (or of a committed ``results/``).

    Attributes
    ----------
    run : dict
        ``run.json`` (empty if absent).
    protocols : dict
        ``{protocol: {experiment: summary}}`` in the run's protocol order; the unnamed
        protocol ``""`` holds the summaries written directly in the directory (a run
        without protocols, or one summarised before they existed; ignored when
        ``run.json`` names the protocols and ``""`` is not one of them).
    """

    run: dict[str, Any] = field(default_factory=dict)
    protocols: dict[str, dict[str, dict[str, Any]]] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        """The protocols that have summaries."""
        return [p for p, s in self.protocols.items() if s]

    def experiments(self) -> list[str]:
        """Every experiment summarised under some protocol (first-seen order)."""
        return list(dict.fromkeys(e for s in self.protocols.values() for e in s))


def _read_dir(directory: Path) -> dict[str, dict[str, Any]]:
    return {
        path.stem: json.loads(path.read_text(encoding="utf-8"))
        for path in sorted(directory.glob("*.json"))
        if path.stem != "run"
    }


def read_summaries(summary_dir: Path) -> SummarySet:
    """Every summary of ``summary_dir`` (see :class:`SummarySet`)."""
    summary_dir = Path(summary_dir)
    run_path = summary_dir / "run.json"
    run = json.loads(run_path.read_text(encoding="utf-8")) if run_path.exists() else {}
    found = {p.name: _read_dir(p) for p in sorted(summary_dir.iterdir()) if p.is_dir()}
    order = [p for p in run.get("protocols", {}) if p in found]
    protocols: dict[str, dict[str, dict[str, Any]]] = {}
    top = _read_dir(summary_dir)
    if top and ("protocols" not in run or "" in run["protocols"]):  # not a stale leftover
        protocols[""] = top
    for name in order + sorted(set(found) - set(order)):
        if found[name]:
            protocols[name] = found[name]
    return SummarySet(run, protocols)
