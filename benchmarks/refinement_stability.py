"""How stable is HierFedCEA's cluster refinement?  The paper's rule against the smoothed one.

Runs HierFedCEA with ``aggregation.refinement=paper`` (Algorithm 1: one round's DP-noised
tier-2 update, move when the similarity gain exceeds tau) and ``=smoothed`` (ours: the mean
similarity since the last refinement, hysteresis for facilities that moved before, a
local-tier handoff for movers) as two jobs of one in-process run of the project's ServerApp
job loop and ClientApp, on the default fleet, under ``--protocol`` (default ``paper``, with
its DP-SGD), for ``--rounds`` rounds (refinements after rounds 30, 40, ...).

Prints, per rule, every move (round, facility, from, to, gain), the moves and flip-backs
(moves back to the cluster a facility last left) of the run, and the fleet-mean per-round
RMSE just before and after each refinement; the last line is JSON.

    python benchmarks/refinement_stability.py [--facilities 30] [--rounds 70]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import read_rounds
from hierfedcea.server_app import run_jobs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--facilities", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=70)
    parser.add_argument("--protocol", default="paper")
    parser.add_argument("--round-hours", type=float, default=6.0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    rules = ("paper", "smoothed")
    jobs = [{"name": f"refine-{r}", "aggregation.refinement": r} for r in rules]
    summary: dict[str, Any] = {"facilities": args.facilities, "rounds": args.rounds}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = with_overrides(RunConfig(), {
            "protocol": args.protocol, "num-facilities": args.facilities,
            "num-server-rounds": args.rounds, "eval.round-hours": args.round_hours,
            "eval.final-days": 0.0, "engine.checkpoint-every": 0, "output-dir": tmp,
            "jobs": json.dumps(jobs),
        })  # fmt: skip
        grid = InProcessGrid(client_app, args.facilities, run_config=to_run_config(cfg))
        run_jobs(grid, cfg, echo=False)
        for rule in rules:
            rounds = read_rounds(Path(tmp) / f"refine-{rule}")
            curve = {r["round"]: r["fleet_eval"].get("rmse_vpd_kpa.mean") for r in rounds}
            moves, jumps = [], []
            for r in rounds:
                for m in r["strategy"].get("moves", []):
                    moves.append((r["round"], m["facility"], m["source"], m["target"],
                                  round(m["gain"], 3)))  # fmt: skip
                if r["strategy"].get("refined"):
                    # round t's refinement first shows in round t + 2's evaluation
                    before, after = curve.get(r["round"] + 1), curve.get(r["round"] + 2)
                    if before is not None and after is not None:
                        jumps.append(after - before)
            last = rounds[-1]["strategy"]
            summary[rule] = {
                "moves": last.get("moves_total", 0),
                "flip_backs": last.get("flip_backs_total", 0),
                "movers": sorted({m[1] for m in moves}),
                "max_jump_kpa": max(jumps, default=0.0),
                "final_rmse": curve[max(curve)],
            }
            print(f"{rule}: {summary[rule]['moves']} moves, {summary[rule]['flip_backs']} "
                  f"flip-backs, largest fleet jump after a refinement "
                  f"{summary[rule]['max_jump_kpa']:+.4f} kPa")  # fmt: skip
            for m in moves:
                print(f"  round {m[0]}: {m[1]} {m[2]} -> {m[3]} (gain {m[4]})")
    summary["seconds"] = time.perf_counter() - t0
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
