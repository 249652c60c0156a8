"""The ServerApp that ``flwr run .`` loads: one or several jobs over the simulated fleet.

It reads the run configuration (:func:`hierfedcea.config.from_run_config`), checks that
the federation has exactly ``num-facilities`` SuperNodes, tunes the Grid's poll interval,
builds one job per entry of ``jobs`` (or one job), runs them in lockstep with
:class:`hierfedcea.engine.MultiplexRunner`, and writes per-round and final JSON under
``output-dir``.  With ``resume`` it continues the run already there
(:mod:`hierfedcea.resume`); without, it refuses an ``output-dir`` that holds one.  If any job
failed it raises after writing everything, so that the run itself is marked failed (and
``flwr run``, the launcher and the entry points exit non-zero).
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from logging import ERROR, INFO, WARNING
from pathlib import Path

from flwr.app import ConfigRecord, Context, Message, MessageType, RecordDict
from flwr.serverapp import Grid, ServerApp
from flwr.supercore import log
from flwr.superlink.grid import InMemoryGrid

from hierfedcea.clients.facility import facility_of
from hierfedcea.clients.observations import (
    ObservationReader,
    facility_store_base,
    job_directory,
)
from hierfedcea.config import RunConfig, from_run_config, to_run_config
from hierfedcea.engine import Job, MultiplexRunner
from hierfedcea.errors import ConfigError, HierFedCEAError
from hierfedcea.exchange import Exchanger
from hierfedcea.logs import configure_app_logging
from hierfedcea.prepare import prepare_facilities
from hierfedcea.progress import ReplyProgress, RoundPrinter
from hierfedcea.results import JobRecorder, atomic_write_json
from hierfedcea.resume import check_output_dir, restore_job
from hierfedcea.strategies.records import FACILITY_RECORD, config_str
from hierfedcea.strategies.registry import build_strategy
from hierfedcea.summary import finish_run

__all__ = ["app", "identify_nodes", "job_name", "output_root", "run_jobs"]

app = ServerApp()

_NODE_WAIT_S = 60.0
#: In Flower's simulation every SuperNode is registered as the run starts.
_SIMULATION_NODE_WAIT_S = 3.0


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
        message = (
            f"num-facilities is {expected} but the federation has {len(nodes)} SuperNodes; "
            f'run with --federation-config "num-supernodes={expected}" or set '
            f'--run-config "num-facilities={len(nodes)}"'
        )
        log(ERROR, "hierfedcea: %s", message)  # one clear line before Flower's traceback
        raise ConfigError(message)
    return nodes


def identify_nodes(exchanger: Exchanger, nodes: list[int]) -> dict[str, int]:
    """Ask every node which facility it is: ``{facility id: node id}``.

    The queries go through ``exchanger``: a node's first message may pay its cold start
    (``first_reply_timeout``).
    """
    queries = [
        Message(
            content=RecordDict({"config": ConfigRecord({"job-index": 0, "server-round": 0})}),
            message_type=MessageType.QUERY,
            dst_node_id=n,
        )
        for n in nodes
    ]
    found: dict[str, int] = {}
    for reply in exchanger.exchange(queries).replies.values():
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


def _run_id(grid: Grid) -> int:
    try:
        return int(grid.run.run_id)
    except (AttributeError, TypeError, ValueError):
        return 0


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
    if isinstance(grid, InMemoryGrid):
        node_wait_s = min(node_wait_s, _SIMULATION_NODE_WAIT_S)
    nodes = _wait_for_nodes(grid, cfg.fleet.num_facilities, node_wait_s)
    root = output_root(cfg)
    check_output_dir(root, cfg.resume)
    root.mkdir(parents=True, exist_ok=True)
    names = [given or job_name(c) for given, c in entries]
    if len(set(names)) != len(names):
        names = [f"{n}-j{i}" for i, n in enumerate(names)]
    e = cfg.engine
    exchanger = Exchanger(
        grid,
        round_timeout=e.round_timeout,
        first_reply_timeout=e.first_reply_timeout,
        drain_timeout=e.drain_timeout,
        pull_interval=e.pull_interval,
        window=e.window,
        max_in_flight=e.max_in_flight,
    )
    identities = (
        identify_nodes(exchanger, nodes) if any(c.coldstart.facility >= 0 for c in jobs_cfg) else {}
    )
    run_key = uuid.uuid4().hex  # kept from config.json by a resume
    jobs = []
    # simulation: the facilities' stores are on this machine (the omniscient observer)
    stores = facility_store_base({}, cfg.output_dir, _run_id(grid))
    notes: dict[str, list[str]] = {}
    for index, (name, job_cfg) in enumerate(zip(names, jobs_cfg, strict=True)):
        strategy, initial = build_strategy(job_cfg, len(nodes))
        recorder = JobRecorder(root / name if len(jobs_cfg) > 1 else root)
        job_notes = list(job_cfg.privacy.notes())
        if job_notes:
            notes[name] = job_notes
        job = Job(
            name=name,
            index=index,
            strategy=strategy,
            initial_arrays=initial,
            num_rounds=job_cfg.num_server_rounds,
            recorder=recorder,
            active_nodes=_late_joiner(job_cfg, nodes, identities),
            observations=ObservationReader(stores, job_directory(name, index)),
            run_key=run_key,
        )
        if cfg.resume:
            restore_job(job, to_run_config(job_cfg))
        recorder.write_config(
            {
                "run_config": to_run_config(job_cfg),
                "job": name,
                "index": index,
                "run_key": job.run_key,
                "privacy_notes": job_notes,
            }
        )
        jobs.append(job)
    for note in sorted({n for ns in notes.values() for n in ns}):
        log(WARNING, "privacy: %s (jobs: %s)", note, [j for j, ns in notes.items() if note in ns])
    log(INFO, "hierfedcea: %d job(s), %d facilities, writing to %s", len(jobs), len(nodes), root)
    printer = RoundPrinter(echo=echo)
    runner = MultiplexRunner(
        grid,
        jobs,
        exchanger=exchanger,
        expected_nodes=cfg.fleet.num_facilities,
        node_wait=e.node_wait,
        max_failed_rounds=e.max_failed_rounds,
        checkpoint_every=e.checkpoint_every,
        bytes_every=e.bytes_every,
        progress=printer,
        bundle=cfg.engine.bundle,
        on_replies=ReplyProgress(len(nodes), len(jobs), echo=echo),
    )
    prepare_s, _ = prepare_facilities(
        lambda msgs: runner.exchange(msgs, stage=("prepare", 0)), nodes, len(jobs)
    )
    t0 = time.perf_counter()
    runner.run()
    wall = time.perf_counter() - t0
    summary = {
        "jobs": {j.name: {"failed": j.failed, "dir": str(j.recorder.directory)} for j in jobs},
        "wall_seconds": wall,
        "prepare_s": prepare_s,
        "privacy_notes": notes,
    }
    atomic_write_json(root / "run.json", summary)
    for name, job_notes in notes.items():
        for note in job_notes:
            log(WARNING, "privacy: job %s: %s", name, note)
    finish_run(root, [j.recorder.directory for j in jobs], prepare_s + wall, echo=echo)
    failed = {j.name: j.failed for j in jobs if j.failed}
    if failed:
        raise HierFedCEAError(f"{len(failed)} of {len(jobs)} jobs failed: {failed}")
    return root


@app.main()
def main(grid: Grid, context: Context) -> None:
    """Entry point of the ServerApp."""
    configure_app_logging()
    run_jobs(grid, from_run_config(context.run_config))
