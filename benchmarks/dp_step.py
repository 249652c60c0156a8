"""The DP-SGD local step against a non-private step on the same batch, side by side.

Both steps are :meth:`hierfedcea.training.LocalTrainer.step` on the paper's 7-3-3 model with
batch 64 and the proximal term on: the non-private step is autograd's batch gradient, the
DP step is tiered DP-SGD (Opacus per-sample gradients, per-tier clipping and noise, three
tiers), with a seeded generator, with a generator seeded from OS entropy for the step, and with
the OS-CSPRNG source.  For reference the same batch also goes through a textbook
``torch.optim.SGD`` step and through stock Opacus (``GradSampleModule`` + ``DPOptimizer``, one
clip, one noise std).  Timings are interleaved in blocks (median per function).  Then whole
local rounds (E = 5 Poisson steps on n = 8000 records, accounting included) are timed the same
way with each source of DP randomness: the default secret (``secure_rng``: every draw from the
OS CSPRNG), a generator seeded from OS entropy once per round (``secure_rng=False``) and the
seeded, reproducible opt-in (``reproducible_noise=True``).

Threads: a 36-parameter model gains nothing from intra-op threads, and on a 2-core machine
shared with other work two OpenMP threads make every tiny op wait for a descheduled thread
(10-25x slower steps were measured here under load).  The steps are therefore timed with
``--threads`` intra-op threads (default 1, what a facility process should use:
``torch.set_num_threads(1)``) and again with torch's default; both ratios are printed.

Prints the figures; the last line is a JSON object whose ``ratio`` is DP step / plain step.
Usage: ``python benchmarks/dp_step.py [--blocks 15] [--steps 300]``.
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time
import warnings
from collections.abc import Callable, Mapping

import torch
from opacus import GradSampleModule
from opacus.optimizers import DPOptimizer

from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy import PrivacyConfig, SecureRandom, TorchRandom, plan_privacy
from hierfedcea.privacy.dpsgd import mse_per_example
from hierfedcea.privacy.noise import secret_generator
from hierfedcea.training import LocalTrainer

BATCH = 64


def _time(fn: Callable[[], object], n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - start) / n


def _side_by_side(fns: Mapping[str, Callable[[], object]], blocks: int, n: int) -> dict[str, float]:
    """Median seconds per call of each function, timed in interleaved blocks."""
    for fn in fns.values():
        _time(fn, max(10, n // 10))  # warm up
    samples: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(blocks):
        for name, fn in fns.items():
            samples[name].append(_time(fn, n))
    return {k: statistics.median(v) for k, v in samples.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--blocks", type=int, default=15)
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    args = parser.parse_args()
    default_threads = torch.get_num_threads()

    gen = torch.Generator().manual_seed(0)
    x = torch.randn(BATCH, 7, generator=gen)
    y = torch.randn(BATCH, 3, generator=gen)
    source = TorchRandom(torch.Generator().manual_seed(1))
    secure = SecureRandom()
    noised = PrivacyConfig(noise_global=0.52, noise_cluster=0.65, noise_local=0.52)

    plain = LocalTrainer(PIDMLP(torch.Generator().manual_seed(2)), PAPER_TIER_MAP)
    dp = LocalTrainer(PIDMLP(torch.Generator().manual_seed(2)), PAPER_TIER_MAP, privacy=noised)
    ref_plain, ref_dp = plain.reference(None), dp.reference(None)

    textbook = PIDMLP(torch.Generator().manual_seed(2))
    sgd = torch.optim.SGD(textbook.parameters(), lr=0.01)

    def textbook_step() -> None:
        sgd.zero_grad(set_to_none=True)
        torch.autograd.backward(mse_per_example(textbook(x), y).mean())
        sgd.step()

    stock_model = PIDMLP(torch.Generator().manual_seed(2))
    gsm = GradSampleModule(stock_model, loss_reduction="sum")
    stock = DPOptimizer(
        torch.optim.SGD(stock_model.parameters(), lr=0.01),
        noise_multiplier=0.52,
        max_grad_norm=1.0,
        expected_batch_size=BATCH,
        loss_reduction="sum",
    )

    def stock_step() -> None:
        stock.zero_grad(set_to_none=True)
        torch.autograd.backward(mse_per_example(gsm(x), y).sum())
        stock.step()

    steps = {
        "plain": lambda: plain.step(x, y, source, BATCH, ref_plain),
        "dp": lambda: dp.step(x, y, source, BATCH, ref_dp),
        "dp_secure_rng": lambda: dp.step(x, y, secure, BATCH, ref_dp),
        "dp_os_seeded": lambda: dp.step(x, y, TorchRandom(secret_generator()), BATCH, ref_dp),
        "textbook_sgd": textbook_step,
        "stock_opacus_dp": stock_step,
    }
    timings: dict[int, dict[str, float]] = {}
    for threads in dict.fromkeys((args.threads, default_threads)):
        torch.set_num_threads(threads)
        with warnings.catch_warnings():  # GradSampleModule's full backward hooks warn each call
            warnings.simplefilter("ignore", UserWarning)
            timings[threads] = _side_by_side(steps, args.blocks, args.steps)
        print(f"torch threads: {threads}   batch {BATCH}, 36 parameters, 3 tiers")
        for name, sec in timings[threads].items():
            rel = sec / timings[threads]["plain"]
            print(f"  {name:16s} {sec * 1e6:8.1f} us/step   {rel:5.2f} x plain")
    torch.set_num_threads(args.threads)
    t = timings[args.threads]
    t_default = timings[default_threads]
    ratio = t["dp"] / t["plain"]

    # whole local rounds: E = 5 Poisson steps on n = 8000, ledger and RDP accounting included
    n = 8000
    X = torch.randn(n, 7, generator=gen)
    Y = torch.randn(n, 3, generator=gen)
    r_plain = LocalTrainer(PIDMLP(), PAPER_TIER_MAP)
    sources = {  # privacy settings that differ only in where the DP randomness comes from
        "dp_secure": PrivacyConfig(),
        "dp_os_seeded": PrivacyConfig(secure_rng=False),
        "dp_reproducible": PrivacyConfig(reproducible_noise=True),
    }
    trainers = {
        name: LocalTrainer(
            PIDMLP(),
            PAPER_TIER_MAP,
            privacy=plan_privacy(cfg, PAPER_TIER_MAP, rounds=100, num_examples=n),
            accountants=("rdp",),
        )
        for name, cfg in sources.items()
    }
    start = state_arrays(r_plain.model)
    ledgers = {
        name: t.train(X, Y, generator=gen if "repro" in name else None).ledger
        for name, t in trainers.items()
    }  # warms the accountant's cache

    def round_plain() -> None:
        r_plain.load(start)
        r_plain.train(X, Y, generator=gen)

    def round_dp(name: str) -> None:
        trainers[name].load(start)
        seeded = gen if name == "dp_reproducible" else None
        trainers[name].train(X, Y, generator=seeded, ledger=ledgers[name])

    fns: dict[str, Callable[[], object]] = {"plain": round_plain}
    for name in trainers:
        fns[name] = functools.partial(round_dp, name)
    rounds = _side_by_side(fns, 5, 40)
    print(f"local round (E=5, n={n}, load + train + RDP accounting, cached), {args.threads} thr:")
    for name, sec in rounds.items():
        print(f"  {name:16s} {sec * 1e3:8.2f} ms/round")
    print(
        json.dumps(
            {
                "ratio": round(ratio, 3),
                "plain_step_us": round(t["plain"] * 1e6, 1),
                "dp_step_us": round(t["dp"] * 1e6, 1),
                "dp_secure_rng_step_us": round(t["dp_secure_rng"] * 1e6, 1),
                "textbook_sgd_step_us": round(t["textbook_sgd"] * 1e6, 1),
                "stock_opacus_dp_step_us": round(t["stock_opacus_dp"] * 1e6, 1),
                "stock_opacus_ratio_vs_textbook": round(
                    t["stock_opacus_dp"] / t["textbook_sgd"], 3
                ),
                "dp_os_seeded_step_us": round(t["dp_os_seeded"] * 1e6, 1),
                "dp_round_ms": round(rounds["dp_secure"] * 1e3, 3),
                "dp_os_seeded_round_ms": round(rounds["dp_os_seeded"] * 1e3, 3),
                "dp_reproducible_round_ms": round(rounds["dp_reproducible"] * 1e3, 3),
                "plain_round_ms": round(rounds["plain"] * 1e3, 3),
                "secure_vs_reproducible_round": round(
                    rounds["dp_secure"] / rounds["dp_reproducible"], 3
                ),
                "torch_threads": args.threads,
                "ratio_default_threads": round(t_default["dp"] / t_default["plain"], 3),
                "default_threads": default_threads,
            }
        )
    )


if __name__ == "__main__":
    main()
