"""Which training budget lets methods move?  A sweep of lr, E and T under a protocol.

Every (lr, E) pair runs as one job of one in-process run of the project's own ServerApp
job loop and ClientApp (:class:`hierfedcea.inprocess.InProcessGrid`: the Flower code path
without Ray), ``--rounds`` rounds on ``--facilities`` facilities of the default fleet, with
the protocol's data, labels, features and privacy (DP-SGD calibrated to the default
targets).  T is swept by the rounds of each run: the per-round closed-loop evaluation of
the model each facility received (``eval.round-hours`` from ``--val-day``, a day disjoint
from every data day and from the test window) is the *validation* curve, read at the
rounds of ``--select``.  The selected budget is the (lr, E, T) of lowest fleet-mean
validation RMSE; every job's final model is also tested on held-out days (``--test-days``
from ``--test-day``) so the table shows what selection buys.

For the distance table (``--methods``) the selected budget is run for each method, and each
method's final model is compared with the round-0 model (L2 over the 35 shared
parameters; for personalised methods the mean over facilities of their deployed model),
next to a pooled model trained to convergence on all facilities' first-round data
(``--pooled-steps`` plain SGD steps at ``--pooled-lr``).

    python benchmarks/budget_sweep.py --protocol credible [--lr 0.01,0.05,0.2] [--E 5,20,50]
    python benchmarks/budget_sweep.py --protocol credible --distances-only --lr 0.05 --E 20 \
        --rounds 60 --methods fedavg,fedprox,scaffold,perfedavg,fedper,hierfedcea,local

The last line is JSON (``selected``, ``validation``, ``test``, ``distances``, ``pooled``).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from hierfedcea.client_app import app as client_app
from hierfedcea.clients.durable import durable_state
from hierfedcea.clients.facility import facility_data, facility_of
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.engine import Job, MultiplexRunner
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.methods import tier_map_named
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, load_arrays, state_arrays
from hierfedcea.progress import RoundPrinter
from hierfedcea.results import JobRecorder, read_final, read_rounds
from hierfedcea.strategies.records import record_to_arrays
from hierfedcea.strategies.registry import build_strategy, initial_model
from hierfedcea.tiers import SHARED_TIERS
from hierfedcea.training import LocalTrainer

SHARED = [n for t in SHARED_TIERS for n in PAPER_TIER_MAP.names(t)]


def _overrides(args: argparse.Namespace, lr: float, steps: int, method: str) -> dict[str, Any]:
    return {
        "protocol": args.protocol,
        "strategy": method,
        "num-facilities": args.facilities,
        "num-server-rounds": args.rounds,
        "training.lr": lr,
        "training.local-steps": steps,
        "eval.round-hours": args.val_hours,
        "eval.round-start-day": args.val_day,
        "eval.final-days": args.test_days,
        "eval.final-start-day": args.test_day,
        "engine.checkpoint-every": 0,
        "name": f"{method}-lr{lr:g}-E{steps}",
    }


def run(args: argparse.Namespace, entries: list[dict[str, Any]], root: Path) -> dict[str, Any]:
    """One in-process run of the jobs ``entries``; per job: validation curve, test, distance."""
    flat = {"num-facilities": args.facilities, "output-dir": str(root), "jobs": json.dumps(entries)}
    cfg = with_overrides(RunConfig(), flat)
    grid = InProcessGrid(client_app, args.facilities, run_config=to_run_config(cfg))
    jobs = []
    for index, (name, job_cfg) in enumerate(cfg.job_entries()):
        strategy, initial = build_strategy(job_cfg, args.facilities)
        jobs.append(Job(name=str(name), index=index, strategy=strategy, initial_arrays=initial,
                        num_rounds=job_cfg.num_server_rounds,
                        recorder=JobRecorder(root / str(name))))  # fmt: skip
    MultiplexRunner(grid, jobs, round_timeout=600.0, pull_interval=0.001,
                    checkpoint_every=0, bytes_every=10**6,
                    progress=RoundPrinter(echo=args.echo)).run()  # fmt: skip
    out: dict[str, Any] = {}
    for job, (name, job_cfg) in zip(jobs, cfg.job_entries(), strict=True):
        rounds = read_rounds(root / str(name))
        curve = {int(r["round"]): r["fleet_eval"]["rmse_vpd_kpa.mean"] for r in rounds}
        final = read_final(root / str(name))["fleet"]["rmse_vpd_kpa.mean"]
        out[str(name)] = {
            "validation": curve,
            "test": final,
            "distance": _distance(job_cfg, job.arrays, grid, root, str(name)),
        }
    return out


def _distance(cfg: RunConfig, arrays: Any, grid: InProcessGrid, root: Path, name: str) -> float:
    """L2 distance of the final model(s) from round 0 (see the module docstring)."""
    init = state_arrays(initial_model(cfg))
    final = record_to_arrays(arrays)
    per_facility = []
    clusters = {k.split("/", 1)[0] for k in final if k.startswith("cluster:")}
    for node, ctx in grid.contexts.items():
        model = dict(init)
        fid = facility_of(cfg, node - 1).facility_id
        store = durable_state({}, str(root), ctx.run_id, fid, name)  # the facility's own store
        state = store.load(cfg.num_server_rounds) if store is not None else None
        local = state.local if state is not None else {}
        model.update(local)
        for key, value in final.items():
            prefix, _, name = key.partition("/")
            if prefix in ("global", "cluster") and name in model:
                model[name] = value
        if clusters:  # HierFedCEA: the mean distance over the cluster models
            for c in sorted(clusters):
                m = dict(model)
                m.update({k.split("/", 1)[1]: v for k, v in final.items() if k.startswith(c)})
                per_facility.append(_norm(m, init))
            continue
        per_facility.append(_norm(model, init))
    return float(np.mean(per_facility))


def _norm(model: dict[str, Any], init: dict[str, Any]) -> float:
    return float(np.sqrt(sum(np.sum((np.asarray(model[k], float) - init[k]) ** 2) for k in init)))


def pooled_distance(args: argparse.Namespace) -> dict[str, float]:
    """A pooled model trained to convergence on every facility's first-round data."""
    cfg = with_overrides(RunConfig(), {"protocol": args.protocol, "privacy.mode": "none",
                                       "num-facilities": args.facilities})  # fmt: skip
    parts = [facility_data(cfg, i) for i in range(args.facilities)]
    x = torch.cat([p.X_train for p in parts])
    y = torch.cat([p.Y_train for p in parts])
    model = PIDMLP()
    init = state_arrays(initial_model(cfg))
    load_arrays(model, init)
    trainer = LocalTrainer(model, tier_map_named("flat"), lr=args.pooled_lr, prox_mu=0.0)
    losses = []
    for k in range(0, args.pooled_steps, 1000):
        res = trainer.train(x, y, steps=1000, generator=torch.Generator().manual_seed(k),
                            account_spend=False)  # fmt: skip
        losses.append(res.mean_loss)
    return {"distance": _norm(state_arrays(model), init), "loss_first_1k": losses[0],
            "loss_last_1k": losses[-1], "steps": args.pooled_steps}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--protocol", default="credible")
    parser.add_argument("--facilities", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=60)
    parser.add_argument("--select", default="20,40,60", help="rounds T to select among")
    parser.add_argument("--lr", default="0.01,0.05,0.2")
    parser.add_argument("--E", default="5,20,50")
    parser.add_argument("--sweep-method", default="fedavg")
    parser.add_argument("--methods", default="", help="run the selected budget for these")
    parser.add_argument("--distances-only", action="store_true")
    parser.add_argument("--val-day", type=int, default=300)
    parser.add_argument("--val-hours", type=float, default=12.0)
    parser.add_argument("--test-day", type=int, default=150)
    parser.add_argument("--test-days", type=float, default=2.0)
    parser.add_argument("--pooled-steps", type=int, default=20000)
    parser.add_argument("--pooled-lr", type=float, default=0.05)
    parser.add_argument("--echo", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)  # a 36-parameter model: more threads only wait on each other
    t0 = time.perf_counter()
    lrs = [float(v) for v in args.lr.split(",")]
    es = [int(v) for v in args.E.split(",")]
    select = [int(v) for v in args.select.split(",")]
    summary: dict[str, Any] = {"protocol": args.protocol, "facilities": args.facilities}
    chosen = (lrs[0], es[0], args.rounds)
    if not args.distances_only:
        entries = [_overrides(args, lr, e, args.sweep_method) for lr in lrs for e in es]
        with tempfile.TemporaryDirectory() as tmp:
            res = run(args, entries, Path(tmp))
        table = []
        for entry in entries:
            r = res[entry["name"]]
            # the model of round T is the one received in round T + 1 (evaluated there)
            vals = {t: r["validation"].get(t + 1, r["validation"][max(r["validation"])])
                    for t in select}  # fmt: skip
            table.append((entry["training.lr"], entry["training.local-steps"], vals, r))
            print(f"lr {entry['training.lr']:<6g} E {entry['training.local-steps']:<3d} "
                  + " ".join(f"val(T={t}) {v:.4f}" for t, v in vals.items())
                  + f"  test(T={args.rounds}) {r['test']:.4f}  distance {r['distance']:.3f}",
                  flush=True)  # fmt: skip
        best = min(((v, lr, e, t) for lr, e, vals, _ in table for t, v in vals.items()))
        chosen = (best[1], best[2], best[3])
        summary["validation"] = {f"lr{lr:g}-E{e}": vals for lr, e, vals, _ in table}
        summary["test"] = {f"lr{lr:g}-E{e}": r["test"] for lr, e, _, r in table}
        summary["sweep_distance"] = {f"lr{lr:g}-E{e}": r["distance"] for lr, e, _, r in table}
        summary["selected"] = {"lr": chosen[0], "E": chosen[1], "T": chosen[2],
                               "validation_rmse": best[0]}  # fmt: skip
        print(f"selected: lr {chosen[0]:g}, E {chosen[1]}, T {chosen[2]} "
              f"(validation RMSE {best[0]:.4f})", flush=True)  # fmt: skip
    if args.methods:
        lr, e, t = chosen
        args.rounds = t
        entries = [_overrides(args, lr, e, m) for m in args.methods.split(",")]
        with tempfile.TemporaryDirectory() as tmp:
            res = run(args, entries, Path(tmp))
        summary["distances"] = {}
        for entry in entries:
            r = res[entry["name"]]
            summary["distances"][entry["strategy"]] = {"distance": r["distance"],
                                                       "test": r["test"]}  # fmt: skip
            print(f"{entry['strategy']:12s} distance from round 0 {r['distance']:.3f}  "
                  f"test RMSE {r['test']:.4f}", flush=True)  # fmt: skip
        summary["pooled"] = pooled_distance(args)
        print(f"pooled model, {args.pooled_steps} steps: distance "
              f"{summary['pooled']['distance']:.3f}", flush=True)  # fmt: skip
    summary["seconds"] = time.perf_counter() - t0
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
