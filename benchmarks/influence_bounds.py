"""How far Byzantine facilities move HierFedCEA, with and without the influence bounds.

Runs, as jobs of one in-process run (the real facilities: DP-SGD local rounds, closed-loop
final evaluation; :class:`hierfedcea.inprocess.InProcessGrid`), on one fleet:

``clean``           no attacker;
``boost1``          one facility multiplies its update by 1e6 from round 2 (``scale``);
``garbage30``       30 % of the facilities send arbitrary finite values up to 1e6
                    (``garbage``) from round 2;
``garbage30-n1e3``  the same, and they claim 1000 x their number of examples;

each with the bounds on (``bounds.mode=clip``, the default) and off (``-off``: the paper's
Algorithm 1 as written).  Prints, per job, whether it finished all rounds, the global
tier's norm at the end relative to the clean run's (bar: <= 10 with one x1e6 attacker), and
the honest facilities' mean final RMSE of VPD relative to the clean run's (bar: at most
+10 % with 30 % garbage); the last line is a JSON object of those figures.

Usage: ``python benchmarks/influence_bounds.py [--facilities 10] [--rounds 10]``
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from hierfedcea.checkpoint import checkpoint_arrays
from hierfedcea.client_app import app as client_app
from hierfedcea.clients.algorithms import attackers
from hierfedcea.clients.facility import facility_of
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.errors import HierFedCEAError
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs
from hierfedcea.strategies.records import record_to_arrays


def attacks(facilities: int) -> dict[str, dict[str, Any]]:
    """The jobs' attack overrides (one attacker: a fraction of 1 / facilities)."""
    return {
        "clean": {},
        "boost1": {
            "attack.kind": "scale",
            "attack.factor": 1e6,
            "attack.fraction": 1.0 / facilities,
            "attack.start-round": 2,
        },
        "garbage30": {
            "attack.kind": "garbage",
            "attack.factor": 1e6,
            "attack.fraction": 0.3,
            "attack.start-round": 2,
        },
        "garbage30-n1e3": {
            "attack.kind": "garbage",
            "attack.factor": 1e6,
            "attack.fraction": 0.3,
            "attack.start-round": 2,
            "attack.num-examples-factor": 1e3,
        },
    }


def _global_norm(directory: Path) -> float:
    """Norm of the job's final global tier (from its checkpoint)."""
    found = checkpoint_arrays(directory / "checkpoint")
    if found is None:
        return float("nan")
    arrays = record_to_arrays(found[1])
    return float(
        np.linalg.norm(
            np.concatenate([a.ravel() for k, a in arrays.items() if k.startswith("global/")])
        )
    )


def run(facilities: int, rounds: int, workdir: Path, seed: int = 0) -> dict[str, dict[str, float]]:
    """Run every job; return its figures."""
    base = {
        "num-facilities": facilities,
        "num-server-rounds": rounds,
        "seed": seed,
        "fleet.data-days": 2.0,
        "eval.round-hours": 0.0,
        "eval.final-days": 1.0,
    }
    jobs = []
    for name, attack in attacks(facilities).items():
        jobs.append({"name": name, **attack})
        jobs.append({"name": f"{name}-off", **attack, "bounds.mode": "off"})
    cfg = with_overrides(
        RunConfig(), {**base, "output-dir": str(workdir), "jobs": json.dumps(jobs)}
    )
    grid = InProcessGrid(client_app, facilities, run_config=to_run_config(cfg))
    try:
        run_jobs(grid, cfg, echo=False)
    except HierFedCEAError as err:  # the bounds-off jobs may fail: that is the point
        print(f"(run: {err})")
    entries = {str(name): job_cfg for name, job_cfg in cfg.job_entries()}
    finals = {
        name: read_final(workdir / name) if (workdir / name / "final.json").exists() else {}
        for name in entries
    }

    def rmse(name: str, facilities_ids: list[str]) -> float:
        got = finals[name].get("facilities", {})
        values = [got[f]["rmse_vpd_kpa"] for f in facilities_ids if f in got]
        return float(np.mean(values)) if values else float("nan")

    out: dict[str, dict[str, float]] = {}
    for name, job_cfg in entries.items():
        bad = attackers(job_cfg) if job_cfg.attack.kind != "none" else frozenset()
        # the same honest facilities, under attack and in the clean run
        honest = [facility_of(job_cfg, i).facility_id for i in range(facilities) if i not in bad]
        out[name] = {
            "rounds": float(len(read_rounds(workdir / name))),
            "failed": float(bool(finals[name].get("failed"))),
            "norm_ratio": _global_norm(workdir / name) / _global_norm(workdir / "clean"),
            "honest_rmse_cost": rmse(name, honest) / rmse("clean", honest) - 1.0,
        }
    return out


def main() -> None:
    """Print the table and the JSON line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facilities", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="influence-") as tmp:
        figures = run(args.facilities, args.rounds, Path(tmp), args.seed)
    print(f"{'job':<20} rounds failed  norm/clean  honest RMSE/clean")
    for name, f in figures.items():
        print(
            f"{name:<20} {f['rounds']:>6.0f} {f['failed']:>6.0f} {f['norm_ratio']:>11.3g} "
            f"{f['honest_rmse_cost']:>+17.1%}"
        )
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
