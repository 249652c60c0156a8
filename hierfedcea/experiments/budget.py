"""What a reproduction costs before it runs: jobs x facilities x rounds, evaluation days.

The wall-time targets (the whole reproduction in 3 hours, Table II of one protocol in 15
minutes) can only be checked against what the jobs *are*: this module adds them up from
their resolved configurations, either from a plan (before running, ``hierfedcea-experiments
... run=false summarize=false`` prints it) or from a run's manifest (the report shows it).

Per job (federated):

* ``facility_rounds = K T`` (each is one local round of E SGD steps, one message each way);
* ``sgd_steps = K T E``;
* ``round_eval_facility_days = K T h / 24`` (each facility's per-round closed-loop
  evaluation of ``eval.round-hours`` h of the model it received);
* ``final_eval_facility_days = K D`` (the final evaluation, ``eval.final-days`` D);

per pooled job: its SGD steps (Centralized ``K T E``, Current-TL ``K ((K - 1) T E + T E)``:
every facility pre-trains its own model) and ``K D`` final-evaluation facility-days.

A job shared by several experiments (or protocols) counts once in the total, and is charged
(``own_*``) to the first experiment that uses it, so that the experiments' own figures add
up to the total; ``jobs`` counts every job an experiment uses.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.experiments.pooled import pooled_budget
from hierfedcea.experiments.spec import Plan

__all__ = ["COST_KEYS", "JobCost", "budget", "format_budget", "manifest_budget", "plan_budget"]

#: The additive cost figures of a job (see the module docstring).
COST_KEYS = (
    "facility_rounds",
    "sgd_steps",
    "round_eval_facility_days",
    "final_eval_facility_days",
)


@dataclass(frozen=True)
class JobCost:
    """The cost of one job (see the module docstring for each figure)."""

    kind: str
    facilities: int
    rounds: int
    local_steps: int
    round_eval_hours: float
    final_eval_days: float
    facility_rounds: int
    sgd_steps: int
    round_eval_facility_days: float
    final_eval_facility_days: float

    @classmethod
    def of(cls, cfg: RunConfig, kind: str) -> JobCost:
        """The cost of a job of configuration ``cfg`` and kind ``federated`` / ``pooled``."""
        k, t, e = cfg.fleet.num_facilities, cfg.num_server_rounds, cfg.training.local_steps
        hours, days = cfg.eval.round_hours, cfg.eval.final_days
        if kind == "pooled":
            b = pooled_budget(cfg)
            per_model = b.pretrain_steps + b.finetune_steps
            steps = per_model * (k if cfg.strategy.name == "current-tl" else 1)
            return cls(kind, k, t, e, 0.0, days, 0, steps, 0.0, k * days)
        return cls(kind, k, t, e, hours, days, k * t, k * t * e, k * t * hours / 24.0, k * days)


def _settings(costs: Iterable[JobCost]) -> dict[str, list[Any]]:
    """The distinct settings of some jobs (usually one value each)."""
    out: dict[str, list[Any]] = {}
    for c in costs:
        for key in ("facilities", "rounds", "local_steps", "round_eval_hours", "final_eval_days"):
            if c.kind == "pooled" and key == "round_eval_hours":
                continue
            values = out.setdefault(key, [])
            if getattr(c, key) not in values:
                values.append(getattr(c, key))
    return {k: sorted(v) for k, v in out.items()}


def budget(
    rows: Iterable[tuple[str, str, int, str]], costs: Mapping[str, JobCost]
) -> dict[str, Any]:
    """Add up the costs of the jobs that ``rows`` use.

    Parameters
    ----------
    rows : iterable of (experiment, protocol, seed, job)
        Every row of every experiment, in the experiments' order.
    costs : mapping of job name to JobCost

    Returns
    -------
    dict
        ``total`` (each job once: jobs, federated and pooled jobs, :data:`COST_KEYS`) and
        ``experiments`` -> experiment -> protocol -> ``jobs``, ``federated_jobs``,
        ``seeds``, the settings (distinct facilities, rounds, local steps, evaluation
        hours and days), the cost figures of every job it uses and ``own_*`` of the jobs
        charged to it.
    """
    owner: dict[str, tuple[str, str]] = {}
    used: dict[tuple[str, str], dict[str, None]] = {}
    seeds: dict[tuple[str, str], set[int]] = {}
    for experiment, protocol, seed, job in rows:
        owner.setdefault(job, (experiment, protocol))
        used.setdefault((experiment, protocol), {})[job] = None
        seeds.setdefault((experiment, protocol), set()).add(int(seed))

    def add(jobs: Iterable[str], prefix: str = "") -> dict[str, float]:
        out = dict.fromkeys((prefix + k for k in COST_KEYS), 0.0)
        for job in jobs:
            for key in COST_KEYS:
                out[prefix + key] += float(getattr(costs[job], key))
        return out

    experiments: dict[str, dict[str, Any]] = {}
    for (experiment, protocol), jobs in used.items():
        mine = [j for j in jobs if owner[j] == (experiment, protocol)]
        entry: dict[str, Any] = {
            "jobs": len(jobs),
            "federated_jobs": sum(costs[j].kind == "federated" for j in jobs),
            "own_jobs": len(mine),
            "seeds": sorted(seeds[(experiment, protocol)]),
            **_settings(costs[j] for j in jobs),
            **add(jobs),
            **add(mine, "own_"),
        }
        experiments.setdefault(experiment, {})[protocol] = entry
    total: dict[str, Any] = {
        "jobs": len(owner),
        "federated_jobs": sum(costs[j].kind == "federated" for j in owner),
        "pooled_jobs": sum(costs[j].kind == "pooled" for j in owner),
        **add(owner),
    }
    return {"total": total, "experiments": experiments}


def plan_budget(plan: Plan) -> dict[str, Any]:
    """The budget of a plan (before running)."""
    costs = {j.name: JobCost.of(j.config, j.kind) for j in plan.jobs}
    return budget(((r.experiment, r.protocol, r.seed, r.job) for r in plan.rows), costs)


def manifest_budget(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """The budget of a run's manifest (what it planned, whether or not every job finished)."""
    jobs = manifest.get("jobs", {})
    costs = {
        name: JobCost.of(with_overrides(RunConfig(), e["overrides"]), e.get("kind", "federated"))
        for name, e in jobs.items()
    }
    rows = [
        (name, str(r.get("protocol", "")), int(r["seed"]), r["job"])
        for name, meta in manifest.get("experiments", {}).items()
        for r in meta.get("rows", [])
        if r["job"] in costs
    ]
    return budget(rows, costs)


def _num(value: float) -> str:
    return f"{value:,.0f}" if value >= 10 or value == 0 else f"{value:.1f}"


def format_budget(data: Mapping[str, Any]) -> str:
    """The budget as a plain-text table (one line per experiment and protocol, then the total)."""
    header = (
        f"{'experiment':<14} {'protocol':<9} {'jobs':>5} {'own':>5} {'seeds':>5} "
        f"{'K x T':>10} {'final d':>7} {'fac-rounds':>11} {'final fac-days':>14}"
    )
    lines = [header]
    for experiment, protocols in data["experiments"].items():
        for protocol, e in protocols.items():
            shape = "/".join(
                f"{k}x{t}" for k in e.get("facilities", []) for t in e.get("rounds", [])
            )
            days = "/".join(f"{d:g}" for d in e.get("final_eval_days", []))
            rounds, final = e["own_facility_rounds"], e["own_final_eval_facility_days"]
            lines.append(
                f"{experiment:<14} {protocol or '-':<9} {e['jobs']:>5} {e['own_jobs']:>5} "
                f"{len(e['seeds']):>5} {shape:>10} {days:>7} {_num(rounds):>11} {_num(final):>14}"
            )
    t = data["total"]
    lines.append(
        f"{'total':<14} {'':<9} {t['jobs']:>5} {'':>5} {'':>5} {'':>10} {'':>7} "
        f"{_num(t['facility_rounds']):>11} {_num(t['final_eval_facility_days']):>14}"
    )
    return "\n".join(lines)
