"""A FedAvg sweep through this project's Flower path and through Apple's pfl, side by side.

The sweep: J FedAvg jobs (default 35, seeds 0..J-1), each over the same K = 30 facilities'
datasets of its seed, the 7-3-3 MLP from the seed's round-0 model, E = 5 local steps of
expected batch B = 64, lr 0.01, no DP, T = 100 rounds, training only (no per-round
closed-loop evaluation, a zero-day final evaluation).

(a) ours: one ``flwr run`` of the J jobs multiplexed (``python -m hierfedcea.launch``'s
    private SuperLink, Flower's simulation engine, one Ray worker per core), messages
    bundled (``engine.bundle``, one message per facility per round) and the jobs' local
    rounds batched at each facility. Its facilities load the datasets from the dataset cache
    (``HIERFEDCEA_DATA_CACHE``, set to the work directory), where the export below put them.
(b) pfl 0.6 (PyTorch backend) in its own virtual environment (created once under
    ``~/.cache/hierfedcea/pfl-venv``: ``torch==2.13.0`` CPU from the local wheel store,
    then ``pfl[pytorch]==0.6.0``), running ``benchmarks/pfl_fedavg.py`` on the same
    datasets exported to ``.npz`` (the export is timed separately and not charged to pfl):
    in-process simulation, a cohort of all K users per round, its ``PyTorchModel`` and
    ``FederatedAveraging``; the J jobs split over one process per core.

Both are checked to reach the same training loss (mean per-example loss of the last round's
local batches, over facilities and jobs) within 5 %. Prints both wall times and, last,
``{"ratio": ours / pfl, ...}``.

Usage: ``python benchmarks/sweep_vs_pfl.py [--jobs 35] [--rounds 100] [--procs 2]``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from hierfedcea.clients.facility import facility_data
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.launch import LocalSuperLink, flwr_run
from hierfedcea.model import state_arrays
from hierfedcea.results import read_rounds
from hierfedcea.strategies.registry import initial_model

ROOT = Path(__file__).resolve().parents[1]
PFL_VENV = Path.home() / ".cache" / "hierfedcea" / "pfl-venv"
PFL_REQUIREMENTS = ("torch==2.13.0", "pfl[pytorch]==0.6.0")  # torch first: the CPU build
TOLERANCE = 0.05


def pfl_python() -> Path:
    """The pfl venv's interpreter, creating the venv once (a stamp marks it complete)."""
    python = PFL_VENV / "bin" / "python"
    stamp = PFL_VENV / ".hierfedcea-pfl-installed"
    if stamp.exists() and stamp.read_text() == "\n".join(PFL_REQUIREMENTS):
        return python
    print(f"creating pfl's virtual environment in {PFL_VENV} (once)", flush=True)
    subprocess.run([sys.executable, "-m", "venv", str(PFL_VENV)], check=True)
    for requirement in PFL_REQUIREMENTS:
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", requirement], check=True)
    stamp.write_text("\n".join(PFL_REQUIREMENTS))
    return python


def sweep_config(jobs: int, rounds: int, facilities: int, bundle: bool, out: Path) -> RunConfig:
    entries = [
        {"name": f"fedavg-seed{s:02d}", "strategy": "fedavg", "seed": s} for s in range(jobs)
    ]
    return with_overrides(
        RunConfig(),
        {
            "num-facilities": facilities,
            "num-server-rounds": rounds,
            "jobs": json.dumps(entries),
            "privacy.mode": "none",
            "training.local-steps": 5,
            "training.batch-size": 64,
            "training.lr": 0.01,
            "eval.round-hours": 0.0,
            "eval.final-days": 0.0,
            "engine.checkpoint-every": 0,
            "engine.bundle": bundle,
            "output-dir": str(out),
        },
    )


def _export_job(name: str, job: RunConfig, directory: Path) -> Path:
    arrays: dict[str, np.ndarray] = {
        f"init/{k}": v for k, v in state_arrays(initial_model(job)).items()
    }
    for k in range(job.fleet.num_facilities):
        data = facility_data(job, k)  # built once: also written to the dataset cache
        arrays[f"X/{k}"] = data.X_train.numpy()
        arrays[f"Y/{k}"] = data.Y_train.numpy()
    arrays["seed"] = np.asarray(job.seed, dtype=np.int64)
    path = directory / f"{name}.npz"
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


def export(cfg: RunConfig, directory: Path, procs: int) -> list[Path]:
    """One ``.npz`` per job for pfl: its round-0 model and every facility's training data.

    The datasets are built once, here, and also land in the dataset cache,
    from which (a)'s facilities load them: both sides train on the same data and neither
    pays for building it.
    """
    directory.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(procs, mp_context=mp.get_context("spawn")) as pool:
        futures = [
            pool.submit(_export_job, str(name), job, directory) for name, job in cfg.job_entries()
        ]
        return [f.result() for f in futures]


def run_ours(cfg: RunConfig, work: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    with LocalSuperLink(work / "home-ours") as link:
        code = flwr_run(
            ROOT,
            superlink=link,
            run_config=to_run_config(cfg),
            num_supernodes=cfg.fleet.num_facilities,
            log_path=work / "ours.log",
            echo=False,
        )
    wall = time.perf_counter() - t0
    if code != 0:
        raise SystemExit(f"our run failed ({code}); see {work / 'ours.log'}")
    losses, ends, per_round = [], [], []
    for name, _ in cfg.job_entries():
        rounds = read_rounds(Path(cfg.output_dir) / str(name))
        if len(rounds) != cfg.num_server_rounds:
            raise SystemExit(f"job {name} ran {len(rounds)} of {cfg.num_server_rounds} rounds")
        last = rounds[-1]["facilities"]
        losses.append(float(np.mean([m["train-loss"] for m in last.values()])))
        ends.append([float(r["ended_at"]) for r in rounds])
        per_round.append([float(r["round_seconds"]) for r in rounds])
    first_end = min(e[0] for e in ends)
    return {
        "wall_s": wall,
        "loss": float(np.mean(losses)),
        # rounds 2..T (after the first, which builds every facility's datasets)
        "rounds_after_first_s": max(e[-1] for e in ends) - first_end,
        "first_round_s": float(np.median([r[0] for r in per_round])),
    }


def run_pfl(paths: list[Path], rounds: int, procs: int, work: Path) -> dict[str, float]:
    python = pfl_python()
    script = ROOT / "benchmarks" / "pfl_fedavg.py"
    groups = [paths[i::procs] for i in range(procs) if paths[i::procs]]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    running = [
        subprocess.Popen(
            [
                *(str(python), str(script), "--rounds", str(rounds)),
                *("--out", str(work / "pfl-out"), "--data", *map(str, group)),
            ],
            stdout=subprocess.PIPE,
            stderr=open(work / f"pfl-{i}.log", "w"),  # noqa: SIM115
            text=True,
            env=env,
        )
        for i, group in enumerate(groups)
    ]
    outputs = [p.communicate()[0] for p in running]
    wall = time.perf_counter() - t0
    if any(p.returncode for p in running):
        raise SystemExit(f"pfl failed; see {work}/pfl-*.log")
    results = [json.loads(out.strip().splitlines()[-1]) for out in outputs]
    jobs = [j for r in results for j in r["jobs"]]
    return {
        "wall_s": wall,
        "loss": float(np.mean([j["last_round_loss"] for j in jobs])),
        "in_process_s": max(r["wall_s"] for r in results),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--jobs", type=int, default=35)
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--facilities", type=int, default=30)
    parser.add_argument("--procs", type=int, default=os.cpu_count() or 1, help="pfl processes")
    parser.add_argument("--no-bundle", action="store_true", help="(a) with one message per job")
    parser.add_argument(
        "--keep", type=Path, help="keep the work directory here (and reuse its exported data)"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="sweep-vs-pfl-") as tmp:
        work = args.keep.resolve() if args.keep else Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        # the export below and (a)'s workers (the launcher passes the environment on) share
        # one dataset cache, so neither side is charged for building the datasets
        os.environ["HIERFEDCEA_DATA_CACHE"] = str(work / "dataset-cache")
        cfg = sweep_config(
            args.jobs, args.rounds, args.facilities, not args.no_bundle, work / "ours"
        )
        pfl_python()  # before any timing
        t0 = time.perf_counter()
        paths = [work / "data" / f"{name}.npz" for name, _ in cfg.job_entries()]
        if args.keep and all(p.exists() for p in paths):  # a kept directory's export
            print(f"reusing the {len(paths)} jobs' exported datasets in {work}", flush=True)
        else:
            paths = export(cfg, work / "data", args.procs)
        export_s = time.perf_counter() - t0
        print(f"exported {len(paths)} jobs' datasets for pfl in {export_s:.0f} s", flush=True)
        ours = run_ours(cfg, work)
        print(
            f"(a) hierfedcea, flwr run, {args.jobs} jobs multiplexed"
            f"{'' if args.no_bundle else ', bundled'}: {ours['wall_s']:.1f} s "
            f"(first round {ours['first_round_s']:.1f} s, rounds 2-{args.rounds} "
            f"{ours['rounds_after_first_s']:.1f} s); training loss {ours['loss']:.5f}",
            flush=True,
        )
        pfl = run_pfl(paths, args.rounds, args.procs, work)
        print(
            f"(b) pfl 0.6, PyTorch, {args.procs} processes: {pfl['wall_s']:.1f} s "
            f"(in-process simulation {pfl['in_process_s']:.1f} s); "
            f"training loss {pfl['loss']:.5f}",
            flush=True,
        )
    gap = abs(ours["loss"] / pfl["loss"] - 1.0)
    if gap > TOLERANCE:
        raise SystemExit(f"training losses differ by {gap:.1%} (> {TOLERANCE:.0%})")
    print(
        json.dumps(
            {
                "ratio": ours["wall_s"] / pfl["wall_s"],
                "ours_wall_s": ours["wall_s"],
                "pfl_wall_s": pfl["wall_s"],
                "ours_loss": ours["loss"],
                "pfl_loss": pfl["loss"],
                "loss_gap": gap,
                "export_s": export_s,
                "jobs": args.jobs,
                "facilities": args.facilities,
                "rounds": args.rounds,
                "bundle": not args.no_bundle,
                "pfl_procs": args.procs,
            }
        )
    )


if __name__ == "__main__":
    main()
