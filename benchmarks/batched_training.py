"""Batched local training against the one-job path, side by side in one run.

(a) A facility's round of J jobs (default 35 FedAvg jobs, E = 5, B = 64, n = 8,030, no DP;
    and the same with tiered DP-SGD): J calls of ``LocalTrainer.train`` vs one
    ``train_batched`` call.
(b) Current-TL's K per-facility models (pre-train on the others, fine-tune on one's own
    data) for a run of T rounds: ``train_current_tl`` per facility vs
    ``train_current_tl_all``.
(c) CPU time (``time.process_time``) of the terms of the Table II bound: a bundled facility
    round of J FedAvg jobs through the ClientApp (in-process grid), a batched Current-TL
    step, a Centralized step.

One torch thread (as a facility's worker). Prints each timing and, last, a JSON line of the
speed-ups (one-job time / batched time).

Usage: ``python benchmarks/batched_training.py [--jobs 35] [--repeats 5] [--tl-rounds 4]``
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from typing import Any

import torch

import hierfedcea.clients.app as client_app_module
from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.experiments.pooled import (
    train_centralized,
    train_current_tl,
    train_current_tl_all,
)
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.methods import tier_map_named
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.privacy.noise import TorchRandom
from hierfedcea.server_app import run_jobs
from hierfedcea.training import LocalTrainer
from hierfedcea.training.batched import BatchedJob, train_batched


def facility_round(jobs: int, repeats: int, dp: bool) -> tuple[float, float]:
    """Seconds for J jobs' local rounds: one by one, and batched (best of ``repeats``)."""
    n = 8030
    X, Y = torch.randn(n, 7), torch.randn(n, 3)
    if dp:
        plan = plan_privacy(
            PrivacyConfig(noise_global=1.1, noise_cluster=1.3), PAPER_TIER_MAP, rounds=100,
            num_examples=n,
        )  # fmt: skip
        trainer = LocalTrainer(PIDMLP(), PAPER_TIER_MAP, privacy=plan, prox_mu=0.01)
    else:
        trainer = LocalTrainer(PIDMLP(), tier_map_named("flat"), prox_mu=0.0)
    params = [state_arrays(PIDMLP(torch.Generator().manual_seed(j))) for j in range(jobs)]

    def one_by_one() -> None:
        for j in range(jobs):
            trainer.load(params[j])
            trainer.train(
                X, Y, steps=5, prox_ref=params[j], generator=torch.Generator().manual_seed(j)
            )

    def batched() -> None:
        train_batched(
            [
                BatchedJob(
                    trainer,
                    params[j],
                    X,
                    Y,
                    TorchRandom(torch.Generator().manual_seed(j)),
                    5,
                    params[j],
                )
                for j in range(jobs)
            ]
        )

    times = []
    for fn in (one_by_one, batched):
        fn()  # warm-up
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            best = min(best, time.perf_counter() - t0)
        times.append(best)
    return times[0], times[1]


def current_tl(facilities: int, rounds: int) -> tuple[float, float]:
    cfg = with_overrides(
        RunConfig(),
        {"strategy": "current-tl", "num-facilities": facilities, "num-server-rounds": rounds},
    )
    train_current_tl_all(with_overrides(cfg, {"num-server-rounds": 1}))  # data built, warm
    t0 = time.perf_counter()
    for i in range(facilities):
        train_current_tl(cfg, i)
    alone = time.perf_counter() - t0
    t0 = time.perf_counter()
    train_current_tl_all(cfg)
    return alone, time.perf_counter() - t0


def cpu_seconds(jobs: int, facilities: int) -> dict[str, float]:
    """CPU time (``time.process_time``, robust to a shared machine) of the bound's terms."""
    cfg = with_overrides(
        RunConfig(),
        {"strategy": "current-tl", "num-facilities": facilities, "num-server-rounds": 2},
    )
    c0 = time.process_time()
    train_current_tl_all(cfg)
    tl = (time.process_time() - c0) / ((facilities - 1) * 2 * 5 + 2 * 5)
    central = with_overrides(cfg, {"strategy": "centralized"})
    c0 = time.process_time()
    train_centralized(central)
    cs = (time.process_time() - c0) / (facilities * 2 * 5)
    entries = [{"name": f"f{j}", "strategy": "fedavg", "seed": j % 5} for j in range(jobs)]
    run = with_overrides(
        RunConfig(),
        {
            "num-facilities": 2,
            "num-server-rounds": 2,
            "jobs": json.dumps(entries),
            "privacy.mode": "none",
            "eval.round-hours": 0.0,
            "eval.final-days": 0.0,
            "engine.checkpoint-every": 0,
        },
    )
    spent: list[float] = []
    hook = "train_bundle"  # the ClientApp's bundled-train handler, timed in place
    handler = getattr(client_app_module, hook)

    def timed(*args: Any) -> Any:
        c = time.process_time()
        out = handler(*args)
        spent.append(time.process_time() - c)
        return out

    with tempfile.TemporaryDirectory() as tmp:
        for rounds, patched in ((2, False), (5, True)):  # warm (datasets, caches), then timed
            r = with_overrides(run, {"num-server-rounds": rounds, "output-dir": f"{tmp}/{rounds}"})
            grid = InProcessGrid(client_app, 2, run_config=to_run_config(r))
            setattr(client_app_module, hook, timed if patched else handler)
            try:
                run_jobs(grid, r, echo=False)
            finally:
                setattr(client_app_module, hook, handler)
    return {
        "current_tl_cpu_s_per_step": tl,
        "centralized_cpu_s_per_step": cs,
        "bundle_cpu_s": sum(spent) / len(spent),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=35)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--facilities", type=int, default=30)
    parser.add_argument("--tl-rounds", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
    logging.disable(logging.INFO)  # Flower's per-round strategy logs
    out: dict[str, float] = {}
    for dp in (False, True):
        label = "dp" if dp else "plain"
        alone, together = facility_round(args.jobs, args.repeats, dp)
        print(
            f"(a) {args.jobs} jobs' local rounds at one facility, {label}: one by one "
            f"{alone * 1000:.1f} ms, batched {together * 1000:.1f} ms ({alone / together:.1f}x)"
        )
        out[f"facility_round_{label}_speedup"] = alone / together
        out[f"facility_round_{label}_batched_ms"] = together * 1000
    alone, together = current_tl(args.facilities, args.tl_rounds)
    print(
        f"(b) Current-TL, {args.facilities} facilities, {args.tl_rounds} rounds: per facility "
        f"{alone:.1f} s, batched {together:.1f} s ({alone / together:.1f}x)"
    )
    out["current_tl_speedup"] = alone / together
    out["current_tl_batched_s"] = together
    cpu = cpu_seconds(args.jobs, args.facilities)
    print(
        f"(c) CPU time: a bundled facility round of {args.jobs} FedAvg jobs (ClientApp, "
        f"in-process grid) {cpu['bundle_cpu_s'] * 1000:.0f} ms; a batched Current-TL step of "
        f"{args.facilities} models {cpu['current_tl_cpu_s_per_step'] * 1000:.1f} ms; a "
        f"Centralized step {cpu['centralized_cpu_s_per_step'] * 1000:.2f} ms"
    )
    out.update(cpu)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
