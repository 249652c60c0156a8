"""Seconds per round and peak memory of the default HierFedCEA job as the fleet grows.

For each fleet size N (default 30, 100, 300 and 1,000 facilities) one ``flwr run`` of the
default job (HierFedCEA, tiered DP-SGD, trust weighting, clustering) goes through this
project's launcher (a private loopback SuperLink) and Flower's simulation engine (one Ray
worker per core), with small data and short evaluations so that the *engine's* per-round
cost, not the facilities' compute, is what grows:

* ``fleet.data-days = 1`` (a day of local data per facility instead of 10),
* ``eval.round-hours = 0`` (no closed-loop evaluation per round instead of 2 h) and
  ``eval.final-days = 0`` (no final evaluation),
* ``num-server-rounds = --rounds`` (default 4: round 1 is a warm-up, the others are timed).

Reported per size: ``s_per_round`` (the mean time between the ends of the timed rounds, from
the run's ``rounds.jsonl``: everything the ServerApp and the engine do in a round),
``sim_cpu_s_per_round`` (CPU seconds of the simulation process, ``flwr-simulation``, per
timed round: the ServerApp, Flower's engine and its message scan; far less sensitive than
wall time to what else the machine runs), ``first_round_s``, ``prepare_s`` (the
preparation phase), the round's own phases as the
engine records them (configure, exchange, aggregate), the facilities' summed compute
per round (``client_s``, from the replies' ``client-seconds``) and ``peak_rss_gb`` /
``peak_pss_gb``: the peak over the run of the summed RSS (and PSS, which splits shared
pages among the processes) of the whole process tree (SuperLink, SuperExec, the simulation
process, Ray's processes and workers), sampled every ``--sample`` seconds.

``--compare DIR`` also runs, for each size and right after this checkout's run, the app in
``DIR`` (e.g. an export of an older commit: ``git archive <commit> | tar -x -C DIR``), so the
two are measured side by side; each size then prints the ratio.

The last line is JSON: ``{"sizes": {N: {...}}, ...}``.

Usage: ``python benchmarks/fleet_scaling.py [--sizes 30 100 300 1000] [--rounds 4]
[--compare DIR] [--set KEY=VALUE ...] [--timeout 3600]``
"""

from __future__ import annotations

import argparse
import bisect
import json
import os
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import psutil

from hierfedcea.launch import LocalSuperLink, flwr_run
from hierfedcea.results import read_rounds

ROOT = Path(__file__).resolve().parents[1]

#: The benchmark's settings on top of the default run (see the module docstring).
SETTINGS: dict[str, bool | int | float | str] = {
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.0,
    "eval.final-days": 0.0,
}


class TreeMemory:
    """Peak summed RSS and PSS of a process and all its descendants, sampled in a thread.

    Also records, at every sample, ``(time.time(), CPU seconds)`` of the simulation process
    (``flwr-simulation``: the ServerApp, Flower's engine and its in-memory link; the Ray
    workers are other processes) in :attr:`sim_cpu`.
    """

    def __init__(self, pid: int, every: float) -> None:
        self.pid, self.every = pid, every
        self.peak_rss = self.peak_pss = 0
        self.peak_procs = 0
        self.sim_cpu: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self) -> None:
        try:
            root = psutil.Process(self.pid)
            procs = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            return
        rss = pss = 0
        sim = 0.0
        for p in procs:
            try:
                info = p.memory_full_info()
                if any("flwr-simulation" in part for part in p.cmdline()[:2]):
                    cpu = p.cpu_times()
                    sim += cpu.user + cpu.system
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                continue
            rss += info.rss
            pss += getattr(info, "pss", info.rss)
        self.peak_rss, self.peak_pss = max(self.peak_rss, rss), max(self.peak_pss, pss)
        self.peak_procs = max(self.peak_procs, len(procs))
        if sim:
            self.sim_cpu.append((time.time(), sim))

    def _run(self) -> None:
        while not self._stop.wait(self.every):
            self._sample()

    def __enter__(self) -> TreeMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def _cpu_between(samples: list[tuple[float, float]], t0: float, t1: float) -> float | None:
    """CPU seconds spent between wall times ``t0`` and ``t1`` (linear between samples)."""
    if len(samples) < 2 or not samples[0][0] <= t0 < t1 <= samples[-1][0]:
        return None
    times = [t for t, _ in samples]
    cpus = [c for _, c in samples]

    def at(t: float) -> float:
        i = max(1, bisect.bisect_left(times, t))
        (ta, ca), (tb, cb) = (times[i - 1], cpus[i - 1]), (times[i], cpus[i])
        return ca + (cb - ca) * (t - ta) / (tb - ta) if tb > ta else cb

    return at(t1) - at(t0)


def _mean(values: list[float]) -> float:
    return sum(values) / len(values) if values else float("nan")


def measure(
    app_dir: Path,
    size: int,
    rounds: int,
    workdir: Path,
    extra: Mapping[str, bool | int | float | str],
    sample: float,
    timeout: float,
) -> dict[str, Any]:
    """One run of ``size`` facilities; what it took per round, and its peak memory."""
    out = workdir / "out"
    run_config = {
        **SETTINGS,
        "num-facilities": size,
        "num-server-rounds": rounds,
        "output-dir": str(out),
        **extra,
    }
    load_before = os.getloadavg()[0]
    t0 = time.monotonic()
    with LocalSuperLink(workdir / "home") as link:
        assert link.process is not None
        watchdog = threading.Timer(timeout, link.stop)  # a run past the budget is stopped
        watchdog.start()
        try:
            with TreeMemory(link.process.pid, sample) as memory:
                code = flwr_run(
                    app_dir,
                    superlink=link,
                    run_config=run_config,
                    num_supernodes=size,
                    log_path=workdir / "run.log",
                    echo=False,
                )
        finally:
            watchdog.cancel()
    wall = time.monotonic() - t0
    done = read_rounds(out)
    result: dict[str, Any] = {
        "facilities": size,
        "exit_code": code,
        "rounds_done": len(done),
        "wall_s": wall,
        "load_before": load_before,
        "load_after": os.getloadavg()[0],
        "peak_rss_gb": memory.peak_rss / 2**30,
        "peak_pss_gb": memory.peak_pss / 2**30,
        "peak_processes": memory.peak_procs,
        "log": str(workdir / "run.log"),
    }
    run_json = out / "run.json"
    if run_json.exists():
        result["prepare_s"] = float(json.loads(run_json.read_text()).get("prepare_s", "nan"))
    if not done:
        return result
    ends = [float(r["ended_at"]) for r in done]
    timed = done[1:]
    sim_cpu = _cpu_between(memory.sim_cpu, ends[0], ends[-1]) if len(ends) > 1 else None
    result.update(
        {
            "first_round_s": float(done[0]["round_seconds"]),
            "s_per_round": (ends[-1] - ends[0]) / (len(ends) - 1) if len(ends) > 1 else None,
            "configure_s": _mean([float(r["timing"].get("configure_s", 0.0)) for r in timed]),
            "exchange_s": _mean([float(r["timing"].get("exchange_s", 0.0)) for r in timed]),
            "aggregate_s": _mean([float(r["timing"].get("aggregate_s", 0.0)) for r in timed]),
            "client_s": _mean(
                [
                    sum(float(m.get("client-seconds", 0.0)) for m in r["facilities"].values())
                    for r in timed
                ]
            ),
            "replies": _mean([float(r["replies"]) for r in timed]),
            "sim_cpu_s_per_round": sim_cpu / (len(ends) - 1) if sim_cpu is not None else None,
        }
    )
    return result


def _line(label: str, r: Mapping[str, Any]) -> str:
    if r.get("s_per_round") is None:
        return (
            f"{label} N={r['facilities']:5d}: no timed round (exit {r['exit_code']}, "
            f"{r['rounds_done']} rounds in {r['wall_s']:.0f} s; see {r['log']})"
        )
    return (
        f"{label} N={r['facilities']:5d}: {r['s_per_round']:7.2f} s/round "
        f"(exchange {r['exchange_s']:.2f}, configure {r['configure_s']:.3f}, aggregate "
        f"{r['aggregate_s']:.3f}; facilities' compute {r['client_s']:.2f} s), first round "
        f"{r['first_round_s']:.1f} s, simulation process CPU "
        f"{r.get('sim_cpu_s_per_round') or float('nan'):.2f} s/round, "
        f"preparation {r.get('prepare_s', float('nan')):.1f} s, "
        f"peak RSS {r['peak_rss_gb']:.2f} GB (PSS {r['peak_pss_gb']:.2f}), "
        f"load {r['load_before']:.1f}->{r['load_after']:.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[30, 100, 300, 1000])
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--compare", type=Path, default=None, metavar="DIR")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a run_config key of this checkout's runs (JSON value)",
    )
    parser.add_argument("--sample", type=float, default=1.0, help="memory sampling period, s")
    parser.add_argument("--timeout", type=float, default=3600.0, help="budget per run, s")
    parser.add_argument("--keep", type=Path, default=None, help="keep logs and outputs here")
    args = parser.parse_args()
    if args.rounds < 2:
        parser.error("--rounds must be >= 2 (round 1 is not timed)")
    extra = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="fleet-scaling-") as tmp_dir:
        tmp = args.keep.resolve() if args.keep else Path(tmp_dir)
        for size in args.sizes:
            entry: dict[str, Any] = {}
            work = tmp / f"this-{size}"
            entry["this"] = measure(ROOT, size, args.rounds, work, extra, args.sample, args.timeout)
            print(_line("this", entry["this"]), flush=True)
            if args.compare is not None:
                work = tmp / f"base-{size}"
                entry["base"] = measure(
                    args.compare.resolve(), size, args.rounds, work, {}, args.sample, args.timeout
                )
                print(_line("base", entry["base"]), flush=True)
            base_s = entry.get("base", {}).get("s_per_round")
            this_s = entry["this"].get("s_per_round")
            if base_s and this_s:
                entry["speedup"] = base_s / this_s
                print(f"     N={size:5d}: {entry['speedup']:.2f}x faster per round", flush=True)
            results[str(size)] = entry
    print(
        json.dumps(
            {
                "sizes": results,
                "rounds": args.rounds,
                "settings": SETTINGS,
                "overrides": extra,
                "compare": str(args.compare) if args.compare else None,
                "cpus": os.cpu_count(),
            }
        )
    )


if __name__ == "__main__":
    main()
