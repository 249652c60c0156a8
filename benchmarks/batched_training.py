"""Batched local training against the one-job path, side by side in one run.

(a) A facility's round of J jobs (default 35 FedAvg jobs, E = 5, B = 64, n = 8,030, no DP;
    and the same with tiered DP-SGD): J calls of ``LocalTrainer.train`` vs one
    ``train_batched`` call.
(b) Current-TL's K per-facility models (pre-train on the others, fine-tune on one's own
    data) for a run of T rounds: ``train_current_tl`` per facility vs
    ``train_current_tl_all``.

One torch thread (as a facility's worker). Prints each timing and, last, a JSON line of the
speed-ups (one-job time / batched time).

Usage: ``python benchmarks/batched_training.py [--jobs 35] [--repeats 5] [--tl-rounds 4]``
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.experiments.pooled import train_current_tl, train_current_tl_all
from hierfedcea.methods import tier_map_named
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.privacy.noise import TorchRandom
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=35)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--facilities", type=int, default=30)
    parser.add_argument("--tl-rounds", type=int, default=4)
    args = parser.parse_args()
    torch.set_num_threads(1)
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
    print(json.dumps(out))


if __name__ == "__main__":
    main()
