"""A facility's round through the ClientApp, in process (no Flower engine), by component.

Runs a bundled run of one job per (method, privacy setting) over an in-process grid
(:class:`hierfedcea.inprocess.InProcessGrid`: the real ClientApp and ServerApp, no Ray, no
SuperLink) and times the facility's bundled TRAIN handler (``train_bundle``) of every round
after the first: the methods FedAvg, HierFedCEA, SCAFFOLD, Per-FedAvg and Local-Only, each
with DP-SGD (``privacy.mode=sample``) and clip-only, under the paper protocol and under the
credible one (on-policy days labelled by the tuned oracle; that labelling is reported on its
own line). One torch thread, as a facility's Ray worker.

Two passes per protocol: the handler's CPU time (``time.process_time``) unprofiled, which
gives the per-job facility-round figure, then under cProfile for the split by component
(each component the inclusive time of its entry functions; "training" includes the
accounting it calls; the profiler inflates many small Python calls, so the split is a
share, the unprofiled total is the figure).

``--against DIR`` runs the same measurement with ``PYTHONPATH=DIR`` (e.g. a ``git archive``
of main) in subprocesses alternating with this checkout's, and prints both side by side and
their ratio (this checkout / DIR).

Usage: ``python benchmarks/facility_round.py [--rounds 4] [--facilities 2]
[--protocols paper,credible] [--against DIR] [--repeats 1]``

Prints the per-component table and, last, a JSON line.

Measured (2 facilities, ``--rounds 5``, against ``git archive 814e08f``, load average 9-11
from other jobs on the 2 cores): ms of CPU per job facility-round, this / against, paper
10.43 / 11.27 (0.93, commit 3ae0b68, best of 2) and 10.94 / 9.98 (1.10, commit 3960d27,
one repeat); credible 38.12 / 37.97 (1.00) and 37.82 / 37.65 (1.00): no change beyond the
machine's noise at this size; replies identical (3960d27). The accounting workload: 96,700
dp-accounting curves against, 4,800 this (cold disk), 0 (a second worker). See
``docs/performance.md``, "A facility's round".
"""

from __future__ import annotations

import argparse
import cProfile
import hashlib
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

#: component -> entry functions (file suffix, function name), inclusive time.
COMPONENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "total": (("clients/bundled.py", "train_bundle"),),
    "training (incl. accounting)": (
        ("training/batched.py", "train_batched"),
        ("training/baselines.py", "scaffold_round"),
        ("training/baselines.py", "perfedavg_round"),
    ),
    "accounting": (("privacy/accounting.py", "account"),),
    "round evaluation": (("clients/facility.py", "evaluate_model"),),
    "on-policy day (simulate + label)": (("clients/onpolicy.py", "_day_data"),),
    "window ops (of/with_day/last/advance)": (
        ("clients/onpolicy.py", "of"),
        ("clients/onpolicy.py", "with_day"),
        ("clients/onpolicy.py", "last"),
        ("clients/onpolicy.py", "advance"),
    ),
    "planning examples": (("clients/algorithms.py", "_planning_examples"),),
    "store save/load arrays": (
        ("clients/store.py", "save_arrays"),
        ("clients/store.py", "load_arrays"),
    ),
    "durable state save/load": (
        ("clients/durable.py", "save"),
        ("clients/durable.py", "load"),
    ),
    "observations": (("clients/observations.py", "record"),),
    "bundle pack/unpack": (("hierfedcea/bundle.py", "pack"), ("hierfedcea/bundle.py", "unpack")),
}

#: The accounting workload: facilities, multipliers per facility, rounds.
WORKLOAD = (30, 8, 40)
METHODS = ("fedavg", "hierfedcea", "scaffold", "perfedavg", "local")
PRIVACY = ("sample", "clip-only")


def _inclusive(stats: pstats.Stats, entries: tuple[tuple[str, str], ...]) -> float:
    total = 0.0
    for (filename, _, name), row in stats.stats.items():  # type: ignore[attr-defined]
        if any(filename.endswith(f) and name == n for f, n in entries):
            total += row[3]  # cumulative time
    return total


def measure(
    protocol: str, rounds: int, facilities: int, profile_out: str | None = None
) -> dict[str, Any]:
    """Per-job facility-round ms of ``protocol``'s jobs: unprofiled total and components."""
    import torch

    import hierfedcea.clients.app as client_app_module
    from hierfedcea.client_app import app as client_app
    from hierfedcea.config import RunConfig, to_run_config, with_overrides
    from hierfedcea.inprocess import InProcessGrid
    from hierfedcea.server_app import run_jobs

    torch.set_num_threads(1)
    entries = [
        {"name": f"{m}-{p}", "strategy": m, "privacy.mode": p} for m in METHODS for p in PRIVACY
    ]
    base = with_overrides(
        RunConfig(),
        {
            "protocol": protocol,
            "num-facilities": facilities,
            "num-server-rounds": rounds,
            "jobs": json.dumps(entries),
            "eval.round-hours": 6.0,
            "eval.final-days": 0.01,
            "privacy.reproducible-noise": True,
            "engine.checkpoint-every": 0,
        },
    )
    hook = "train_bundle"  # the ClientApp's bundled-train handler, timed in place
    handler = getattr(client_app_module, hook)
    out: dict[str, Any] = {"protocol": protocol, "jobs": len(entries), "rounds": rounds}
    replies: list[str] = []
    with tempfile.TemporaryDirectory() as tmp:
        for profiled in (False, True):
            spent: list[float] = []
            prof = cProfile.Profile() if profiled else None
            timed = _timed(handler, spent, prof, replies)
            run = with_overrides(base, {"output-dir": f"{tmp}/{int(profiled)}"})
            grid = InProcessGrid(client_app, facilities, run_config=to_run_config(run))
            setattr(client_app_module, hook, timed)
            try:
                run_jobs(grid, run, echo=False)
            finally:
                setattr(client_app_module, hook, handler)
            per = 1000.0 / (len(spent) * len(entries))  # ms per job facility-round
            if prof is None:
                out["job_round_ms"] = sum(spent) * per
                joined = "".join(sorted(replies)).encode()
                out["replies_sha256"] = hashlib.sha256(joined).hexdigest()
            else:
                stats = pstats.Stats(prof)
                if profile_out:
                    stats.dump_stats(str(Path(profile_out) / f"{protocol}.prof"))
                out["profiled_ms"] = {
                    name: _inclusive(stats, fns) * per for name, fns in COMPONENTS.items()
                }
    return out


def _digest(content: Any, digests: list[str]) -> None:
    """Add the digest of a bundled reply's arrays and metrics (not its timings) to ``digests``.

    The run's digest is that of the sorted list: the order in which the facilities' messages
    are answered is not part of a reply (it varies with ``PYTHONHASHSEED``).
    """
    digest = hashlib.sha256()
    for key in sorted(content.keys()):
        record = content[key]
        digest.update(key.encode())
        if hasattr(record, "to_numpy_ndarrays"):
            for name in sorted(record.keys()):
                digest.update(name.encode() + record[name].numpy().tobytes())
        else:
            items = sorted((k, v) for k, v in record.items() if "seconds" not in k)
            digest.update(repr(items).encode())
    digests.append(digest.hexdigest())


def _timed(
    handler: Any, spent: list[float], prof: cProfile.Profile | None, digests: list[str]
) -> Any:
    """``handler`` timed (CPU) into ``spent`` from round 2 on, under ``prof`` if given."""

    def timed(*args: Any) -> Any:
        keep = _round(args[0]) > 1  # round 1: calibration, datasets, first compile
        if keep and prof is not None:
            prof.enable()
        c = time.process_time()
        try:
            out = handler(*args)
            if prof is None:
                _digest(out, digests)
            return out
        finally:
            if keep:
                spent.append(time.process_time() - c)
            if keep and prof is not None:
                prof.disable()

    return timed


def accounting_workload(facilities: int, multipliers: int, rounds: int) -> dict[str, Any]:
    """dp-accounting curve computations of a worker's per-round epsilons over a run.

    ``facilities x multipliers`` ledgers (a facility's jobs' joint and tier multipliers),
    each asking ``epsilon`` every round, its rate changing every second round as an
    on-policy window's does.  dp-accounting's per-order series is replaced by a cheap stand-in
    that counts its calls (each real one costs 30-110 ms here): the count is the work.
    """
    from dp_accounting.rdp import rdp_privacy_accountant as rdp_lib

    from hierfedcea.privacy import accounting

    calls = [0]
    real = rdp_lib._compute_rdp_poisson_subsampled_gaussian

    def stand_in(q: float, noise_multiplier: float, orders: Any) -> Any:
        calls[0] += 1
        return q * np.asarray(orders, dtype=float) / noise_multiplier**2

    assert os.environ.get("HIERFEDCEA_RDP_CACHE"), "stand-in curves must not reach a real cache"
    rdp_lib._compute_rdp_poisson_subsampled_gaussian = stand_in
    t0 = time.perf_counter()
    segments: dict[tuple[int, int], list[tuple[float, int]]] = {}
    try:
        for r in range(rounds):
            for f in range(facilities):
                q = 64.0 / (10_000 + 7 * f + r // 2)
                for m in range(multipliers):
                    segs = segments.setdefault((f, m), [])
                    if segs and segs[-1][0] == q:
                        segs[-1] = (q, segs[-1][1] + 5)
                    else:
                        segs.append((q, 5))
                    accounting.epsilon(0.8 + 0.1 * m + 0.01 * f, segs, delta=1e-5)
    finally:
        rdp_lib._compute_rdp_poisson_subsampled_gaussian = real
    return {"curves": calls[0], "wall_s": time.perf_counter() - t0}


def _round(msg: Any) -> int:
    from hierfedcea.bundle import unpack

    for content in unpack(msg.content).values():
        config = getattr(content, "config_records", {}).get("config")
        if config is not None:
            return int(config.get("server-round", 0))
    return 0


def _table(results: dict[str, dict[str, Any]]) -> None:
    labels = list(results)
    for protocol in next(iter(results.values())):
        print(f"\n{protocol} protocol: ms per job facility-round")
        print(f"{'component':36s}" + "".join(f"{label:>14s}" for label in labels))
        row = [results[label][protocol]["job_round_ms"] for label in labels]
        print(f"{'TOTAL (unprofiled CPU)':36s}" + "".join(f"{v:14.2f}" for v in row))
        for name in COMPONENTS:
            row = [results[label][protocol]["profiled_ms"][name] for label in labels]
            print(f"{'  ' + name + ' (profiled)':36s}" + "".join(f"{v:14.2f}" for v in row))


def _child(args: argparse.Namespace, pythonpath: str, *extra: str, rdp: str = "") -> Any:
    env = dict(os.environ)
    env["PYTHONPATH"] = pythonpath
    # a fresh RDP disk cache (cold, as a first reproduction), unless one is given to share
    env["HIERFEDCEA_RDP_CACHE"] = rdp or tempfile.mkdtemp(prefix="rdp-")
    cmd = [sys.executable, __file__, "--rounds", str(args.rounds), "--json-only", *extra]
    cmd += ["--facilities", str(args.facilities), "--protocols", args.protocols]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise SystemExit(f"{cmd} failed:\n{done.stderr[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def _workloads(args: argparse.Namespace, here: str, against: str) -> dict[str, Any]:
    """Curve computations of the accounting workload: against, this cold, this warm."""
    out = {"against": _child(args, against, "--workload")}
    shared = tempfile.mkdtemp(prefix="rdp-")  # two workers of one machine, one after the other
    out["this_cold"] = _child(args, here, "--workload", rdp=shared)
    out["this_warm"] = _child(args, here, "--workload", rdp=shared)
    print(
        f"\naccounting workload ({WORKLOAD[0]} facilities x {WORKLOAD[1]} multipliers x "
        f"{WORKLOAD[2]} rounds, rate changing every 2 rounds): dp-accounting curves computed: "
        f"against {out['against']['curves']}, this {out['this_cold']['curves']} (cold disk), "
        f"{out['this_warm']['curves']} (a second worker, warm disk)"
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--facilities", type=int, default=2)
    parser.add_argument("--protocols", default="paper,credible")
    parser.add_argument("--against", default=None, help="a checkout to compare with")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--profile-out", default=None, help="write <protocol>.prof here")
    parser.add_argument("--workload", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--json-only", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    protocols = [p for p in args.protocols.split(",") if p]
    if args.workload:
        print(json.dumps(accounting_workload(*WORKLOAD)))
        return
    if args.against is None:
        import hierfedcea

        found = {p: measure(p, args.rounds, args.facilities, args.profile_out) for p in protocols}
        found["source"] = str(Path(hierfedcea.__file__).parent)  # type: ignore[assignment]
        if not args.json_only:
            _table({"this": {p: found[p] for p in protocols}})
        print(json.dumps(found))
        return
    here = str(Path(__file__).resolve().parents[1])
    against = str(Path(args.against).resolve())
    workloads = _workloads(args, here, against)
    runs: dict[str, list[dict[str, Any]]] = {"this": [], "against": []}
    for _ in range(args.repeats):  # alternate, so that load changes hit both alike
        runs["this"].append(_child(args, here))
        runs["against"].append(_child(args, against))

    def best(label: str) -> dict[str, Any]:  # the least loaded repeat of each protocol
        return {
            p: min((r[p] for r in runs[label]), key=lambda r: r["job_round_ms"]) for p in protocols
        }

    results = {label: best(label) for label in runs}
    _table(results)
    ratios = {
        p: results["this"][p]["job_round_ms"] / results["against"][p]["job_round_ms"]
        for p in protocols
    }
    for p, r in ratios.items():
        same = results["this"][p]["replies_sha256"] == results["against"][p]["replies_sha256"]
        print(f"{p}: this / against = {r:.3f} per job facility-round; replies identical: {same}")
    print(
        json.dumps(
            {
                "ratio": ratios,
                "this": results["this"],
                "against": results["against"],
                "accounting_workload": workloads,
            }
        )
    )


if __name__ == "__main__":
    main()
