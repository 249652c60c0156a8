r"""``hierfedcea-experiments``: run the paper's experiments, summarise them, draft the report.

Examples::

    hierfedcea-experiments experiment=table2 profile=full
    hierfedcea-experiments experiment=all profile=quick          # CI smoke test, minutes
    hierfedcea-experiments experiment=all profile=full output_dir=outputs/repro
    hierfedcea-experiments experiment=byzantine profile=full \\
        'experiments.byzantine.seeds=[0,1]'                    # any key of the configs
    hierfedcea-experiments experiment=all profile=full run=false   # re-summarise only
    hierfedcea-experiments experiment=all profile=full run=false summarize=false  # budget only

Composes ``conf/experiments.yaml`` with ``conf/experiment/<experiment>.yaml``, plans the
jobs of the chosen profile (shared jobs once), prints their budget
(:mod:`hierfedcea.experiments.budget`: jobs x facilities x rounds, evaluation days), runs the
unfinished ones
(:func:`hierfedcea.experiments.runner.execute`: few ``flwr run`` s plus the pooled
baselines), writes ``summary/`` (JSON + CSV) and ``report/`` (``results.md`` + PNGs) under
``output_dir``, and prints a JSON line last.  ``hierfedcea-report`` writes the committed
``docs/results.md`` from a run directory's summaries.
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hierfedcea.errors import ConfigError, HierFedCEAError
from hierfedcea.experiments.budget import format_budget, plan_budget
from hierfedcea.experiments.runner import RunnerOptions, execute, read_manifest
from hierfedcea.experiments.spec import (
    ExperimentSpec,
    Plan,
    deep_merge,
    plan_jobs,
    spec_from_mapping,
)
from hierfedcea.processes import Stopped

__all__ = ["ExperimentsConfig", "load_plan", "main"]

#: Hydra's configuration directory (the repository's ``conf/``).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"


@dataclass(frozen=True)
class ExperimentsConfig:
    """The top level of ``conf/experiments.yaml`` (see its comments)."""

    profile: str = "quick"
    output_dir: str = "outputs/experiments/quick"
    run: bool = True
    summarize: bool = True
    report: bool = True
    resume: bool = True
    echo: bool = True
    max_jobs_per_run: int = 64
    pooled_workers: int = 2
    engine: str = "flwr"
    rerun: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "rerun", tuple(str(e) for e in self.rerun))
        if not self.profile:
            raise ConfigError(f"profile must be a non-empty name. Found {self.profile!r}")
        if not self.output_dir:
            raise ConfigError("output_dir must be set")
        self.runner_options()  # validates the runner's settings

    def runner_options(self) -> RunnerOptions:
        """How to execute the plan."""
        return RunnerOptions(
            max_jobs_per_run=self.max_jobs_per_run,
            pooled_workers=self.pooled_workers,
            resume=self.resume,
            echo=self.echo,
            engine=self.engine,
            rerun=self.rerun,
        )


def load_plan(raw: Mapping[str, Any]) -> tuple[ExperimentsConfig, list[ExperimentSpec], Plan]:
    """Settings, experiment specs and job plan of a composed configuration (a plain mapping).

    Raises
    ------
    ConfigError
        On an unknown profile or key, or an invalid experiment.
    """
    known = {f for f in ExperimentsConfig.__dataclass_fields__}
    settings = ExperimentsConfig(**{k: v for k, v in raw.items() if k in known})
    unknown = sorted(set(raw) - known - {"profiles", "experiments", "protocols", "controls"})
    if unknown:
        raise ConfigError(f"unknown keys in conf/experiments.yaml: {unknown}")
    profiles = raw.get("profiles") or {}
    if settings.profile not in profiles:
        raise ConfigError(f"profile must be one of {sorted(profiles)}. Found {settings.profile!r}")
    experiments = raw.get("experiments") or {}
    if not experiments:
        raise ConfigError("no experiment selected (experiment=<name> or experiment=all)")
    protocols = raw.get("protocols") or {}
    if not isinstance(protocols, Mapping):
        raise ConfigError(f"protocols must be a mapping of name -> overrides. Found {protocols!r}")
    # the protocols are part of every experiment's definition; the profile's block (and the
    # experiment's own) may change one or select some
    common = deep_merge({"protocols": protocols} if protocols else {}, profiles[settings.profile])
    specs = [
        spec_from_mapping(name, data, settings.profile, common)
        for name, data in experiments.items()
    ]
    return settings, specs, plan_jobs(specs)


def _failures(manifest: Mapping[str, Any]) -> list[str]:
    """``<job>: <status>`` for every planned job that is not done."""
    return [
        f"{name}: {entry.get('status')}"
        for name, entry in (manifest.get("jobs") or {}).items()
        if entry.get("status") != "done"
    ]


def run(raw: Mapping[str, Any]) -> dict[str, Any]:
    """Everything the command does, on a composed configuration; returns the final record.

    Its ``failures`` list the runs that failed and the jobs that are not done; the
    summaries and the report are still written from what there is.
    """
    settings, specs, plan = load_plan(raw)
    out = Path(settings.output_dir).expanduser().resolve()
    t0 = time.perf_counter()
    budget = plan_budget(plan)
    if settings.echo:
        print(f"budget of profile {settings.profile}:\n{format_budget(budget)}", flush=True)
    failures: list[str] = []
    if settings.run:
        try:
            manifest = execute(
                plan, out, profile=settings.profile, options=settings.runner_options()
            )
        except HierFedCEAError as err:
            failures.append(str(err))
            manifest = read_manifest(out)
        failures += _failures(manifest)
    record: dict[str, Any] = {
        "output_dir": str(out),
        "profile": settings.profile,
        "experiments": [s.name for s in specs],
        "jobs": len(plan.jobs),
        "budget": budget["total"],
        "failures": failures,
    }
    if settings.summarize:
        from hierfedcea.experiments.summarize import summarize

        record["summary_dir"] = str(summarize(out, echo=settings.echo))
        if settings.report:
            from hierfedcea.experiments.report import write_report

            report = write_report(Path(record["summary_dir"]), out / "report")
            record["report"] = str(report)
    record["wall_seconds"] = time.perf_counter() - t0
    return record


def main() -> None:
    """The Hydra application ``hierfedcea-experiments``."""
    import hydra
    from omegaconf import DictConfig, OmegaConf

    @hydra.main(config_path=str(CONF_DIR), config_name="experiments", version_base="1.3")
    def _app(dcfg: DictConfig) -> None:
        raw = OmegaConf.to_container(dcfg, resolve=True)
        if not isinstance(raw, dict):
            raise ConfigError(f"expected a mapping config. Found {type(raw).__name__}")
        try:
            record = run({str(k): v for k, v in raw.items() if k != "hydra"})
        except Stopped as stop:  # everything it started is ended, the manifest written
            print(
                f"hierfedcea-experiments: stopped by signal {stop.signum}; "
                "run again (resume=true) to finish the interrupted jobs",
                file=sys.stderr,
            )
            raise SystemExit(stop.exit_code) from None
        print(json.dumps(record), flush=True)
        if record["failures"]:
            for line in record["failures"]:
                print(f"hierfedcea-experiments: {line}", file=sys.stderr)
            raise SystemExit(1)

    os.environ.setdefault("HYDRA_FULL_ERROR", "1")
    _app()


if __name__ == "__main__":
    main()
