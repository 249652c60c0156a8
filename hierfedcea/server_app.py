"""The ServerApp that ``flwr run .`` loads: one or several jobs over the simulated fleet.

It reads the run configuration (:func:`hierfedcea.config.from_run_config`), checks that
the federation has exactly ``num-facilities`` SuperNodes, tunes the Grid's poll interval,
builds one job per entry of ``jobs`` (or one job), runs them in lockstep with
:class:`hierfedcea.engine.MultiplexRunner`, and writes per-round and final JSON under
``output-dir``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from logging import INFO
from pathlib import Path

from flwr.app import ConfigRecord, Context, Message, MessageType, RecordDict
from flwr.serverapp import Grid, ServerApp
from flwr.supercore import log

from hierfedcea.clients.facility import facility_of
from hierfedcea.config import RunConfig, from_run_config, to_run_config
from hierfedcea.engine import Job, MultiplexRunner
from hierfedcea.errors import ConfigError
from hierfedcea.prepare import prepare_facilities
from hierfedcea.progress import RoundPrinter
from hierfedcea.results import JobRecorder, atomic_write_json
from hierfedcea.strategies.records import FACILITY_RECORD, config_str
from hierfedcea.strategies.registry import build_strategy

__all__ = ["app", "identify_nodes", "job_name", "output_root", "run_jobs"]

app = ServerApp()

_NODE_WAIT_S = 60.0


def job_name(cfg: RunConfig) -> str:
    """Directory name of a job: ``<strategy>-<heterogeneity>-seed<seed>`` (+ suffixes)."""
    name = f"{cfg.strategy.name}-{cfg.fleet.heterogeneity}-seed{cfg.seed}"
    if cfg.attack.kind != "none":
        name += f"-{cfg.attack.kind}{round(cfg.attack.fraction * 100)}"
    if cfg.coldstart.facility >= 0:
        name += f"-join{cfg.coldstart.facility}at{cfg.coldstart.join_round}"
    return name


def output_root(cfg: RunConfig) -> Path:
    """Absolute output directory of the run (``outputs/run-<time>`` when not given)."""
    if cfg.output_dir:
        return Path(cfg.output_dir).expanduser().resolve()
    return (Path.cwd() / "outputs" / time.strftime("run-%Y%m%d-%H%M%S")).resolve()


def _wait_for_nodes(grid: Grid, expected: int, wait_s: float) -> list[int]:
    deadline = time.monotonic() + wait_s
    nodes = list(grid.get_node_ids())
    while len(nodes) < expected and time.monotonic() < deadline:
        time.sleep(0.2)
        nodes = list(grid.get_node_ids())
    if len(nodes) != expected:
        raise ConfigError(
            f"num-facilities is {expected} but the federation has {len(nodes)} SuperNodes; "
            f'run with --federation-config "num-supernodes={expected}" or set '
            f'--run-config "num-facilities={len(nodes)}"'
        )
    return nodes


def identify_nodes(grid: Grid, nodes: list[int], timeout: float) -> dict[str, int]:
    """Ask every node which facility it is: ``{facility id: node id}``."""
    queries = [
        Message(
            content=RecordDict({"config": ConfigRecord({"job-index": 0, "server-round": 0})}),
            message_type=MessageType.QUERY,
            dst_node_id=n,
        )
        for n in nodes
    ]
    found: dict[str, int] = {}
    for reply in grid.send_and_receive(queries, timeout=timeout):
        if reply.has_error() or not reply.has_content():
            continue
        fid = config_str(reply.content.config_records.get(FACILITY_RECORD), "facility-id")
        if fid is not None:
            found[fid] = reply.metadata.src_node_id
    return found


def _late_joiner(
    job_cfg: RunConfig, nodes: list[int], identities: dict[str, int]
) -> Callable[[int], set[int] | None] | None:
    """``active_nodes`` for a job with a late joiner: everyone but it before its round."""
    cs = job_cfg.coldstart
    if cs.facility < 0:
        return None
    fid = facility_of(job_cfg, cs.facility).facility_id
    if fid not in identities:
        raise ConfigError(f"no node answered as the late joiner {fid!r} (coldstart.facility)")
    others = set(nodes) - {identities[fid]}
    return lambda server_round: others if server_round < cs.join_round else None


def run_jobs(
    grid: Grid, cfg: RunConfig, *, echo: bool = True, node_wait_s: float = _NODE_WAIT_S
) -> Path:
    """Run every job of ``cfg`` over ``grid``; return the run's output directory.

    Parameters
    ----------
    grid : Grid
        The ServerApp's grid.
    cfg : RunConfig
        The run (its ``jobs`` are run in lockstep).
    echo : bool
        Print progress lines.
    node_wait_s : float
        How long to wait for ``num-facilities`` SuperNodes to connect before refusing.
    """
    pull = getattr(grid, "pull_interval", None)
    if pull is not None:
        grid.pull_interval = cfg.engine.pull_interval  # type: ignore[attr-defined]
    entries = cfg.job_entries()
    jobs_cfg = [c for _, c in entries]
    for job_cfg in jobs_cfg:
        if job_cfg.fleet.num_facilities != cfg.fleet.num_facilities:
            raise ConfigError(
                "every job must use the run's num-facilities "
                f"({cfg.fleet.num_facilities}). Found {job_cfg.fleet.num_facilities}"
            )
    nodes = _wait_for_nodes(grid, cfg.fleet.num_facilities, node_wait_s)
    root = output_root(cfg)
    root.mkdir(parents=True, exist_ok=True)
    names = [given or job_name(c) for given, c in entries]
    if len(set(names)) != len(names):
        names = [f"{n}-j{i}" for i, n in enumerate(names)]
    identities = (
        identify_nodes(grid, nodes, cfg.engine.round_timeout)
        if any(c.coldstart.facility >= 0 for c in jobs_cfg)
        else {}
    )
    jobs = []
    for index, (name, job_cfg) in enumerate(zip(names, jobs_cfg, strict=True)):
        strategy, initial = build_strategy(job_cfg, len(nodes))
        recorder = JobRecorder(root / name if len(jobs_cfg) > 1 else root)
        recorder.write_config({"run_config": to_run_config(job_cfg), "job": name, "index": index})
        jobs.append(
            Job(
                name=name,
                index=index,
                strategy=strategy,
                initial_arrays=initial,
                num_rounds=job_cfg.num_server_rounds,
                recorder=recorder,
                active_nodes=_late_joiner(job_cfg, nodes, identities),
            )
        )
    log(INFO, "hierfedcea: %d job(s), %d facilities, writing to %s", len(jobs), len(nodes), root)
    printer = RoundPrinter(echo=echo)
    runner = MultiplexRunner(
        grid,
        jobs,
        round_timeout=cfg.engine.round_timeout,
        pull_interval=cfg.engine.pull_interval,
        checkpoint_every=cfg.engine.checkpoint_every,
        bytes_every=cfg.engine.bytes_every,
        window=cfg.engine.window,
        max_in_flight=cfg.engine.max_in_flight,
        progress=printer,
        bundle=cfg.engine.bundle,
    )
    prepare_s, _ = prepare_facilities(
        grid,
        nodes,
        len(jobs),
        cfg.engine.round_timeout,
        exchange=lambda messages: runner.exchange(messages).values(),
    )
    t0 = time.perf_counter()
    runner.run()
    summary = {
        "jobs": {j.name: {"failed": j.failed, "dir": str(j.recorder.directory)} for j in jobs},
        "wall_seconds": time.perf_counter() - t0,
        "prepare_s": prepare_s,
    }
    atomic_write_json(root / "run.json", summary)
    printer.final(jobs)
    if echo:
        print(json.dumps({"output_dir": str(root), **summary}, default=str), flush=True)
    return root


@app.main()
def main(grid: Grid, context: Context) -> None:
    """Entry point of the ServerApp."""
    run_jobs(grid, from_run_config(context.run_config))
