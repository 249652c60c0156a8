"""Continuing a killed run in its own output directory (``resume=true``).

A run writes, per job, ``config.json``, one line per round to ``rounds.jsonl`` and a
checkpoint after every ``engine.checkpoint-every`` rounds (:mod:`hierfedcea.checkpoint`).
When it is killed, the rounds after its last checkpoint are in ``rounds.jsonl`` (up to the
round in flight) but in no checkpoint.  Resuming:

1. refuses a configuration that differs from the saved one (other than ``resume`` itself
   and the ``engine.*`` knobs, which do not change results), naming the keys;
2. per job: a job whose ``final.json`` is complete is done and is not run again; otherwise
   its checkpoint (if any) restores the strategy and the model, ``rounds.jsonl`` is cut
   back to the checkpoint's round, and the job starts at the next round (round 1 without a
   checkpoint), so no round is lost or recorded twice;
3. the facilities restore their own state (local tier, SCAFFOLD variate, cumulative steps)
   as of that round from their node-local stores, and keep their privacy ledger as it is
   (every release they made counts, including those of the rounds re-run); see
   :mod:`hierfedcea.clients.durable`.

Without ``resume``, an output directory that already holds a run is refused (appending to
it would duplicate rounds).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from logging import INFO
from pathlib import Path
from typing import Any

from flwr.supercore import log

from hierfedcea.checkpoint import load_checkpoint
from hierfedcea.engine import Job
from hierfedcea.errors import ConfigError
from hierfedcea.results import read_rounds

__all__ = [
    "IGNORED_ON_RESUME",
    "check_output_dir",
    "check_same_config",
    "holds_a_run",
    "restore_job",
]

#: Run-config keys (or key prefixes ending in ".") that may differ when resuming.
IGNORED_ON_RESUME: tuple[str, ...] = ("resume", "engine.")


def _ignored(key: str) -> bool:
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in IGNORED_ON_RESUME)


def holds_a_run(directory: Path) -> bool:
    """Whether ``directory`` already has a run's outputs (a config, rounds, a checkpoint)."""
    d = Path(directory)
    if not d.is_dir():
        return False
    places = [d, *(c for c in d.iterdir() if c.is_dir())]
    return any((p / n).exists() for p in places for n in ("config.json", "rounds.jsonl"))


def check_output_dir(root: Path, resume: bool) -> None:
    """Refuse to start a fresh run in a directory that holds one.

    Raises
    ------
    ConfigError
        If ``root`` holds a run and ``resume`` is false.
    """
    if not resume and holds_a_run(root):
        raise ConfigError(
            f"output-dir {str(root)!r} already holds a run; set resume=true to continue it "
            "from its last checkpoint, or choose another output-dir"
        )


def check_same_config(saved: Mapping[str, Any], current: Mapping[str, Any], where: Path) -> None:
    """Refuse to resume with a run configuration other than the saved one.

    Raises
    ------
    ConfigError
        Naming the keys that differ (kebab case, as in the run config).
    """
    keys = sorted(k for k in set(saved) | set(current) if not _ignored(k))
    differ = [k for k in keys if saved.get(k) != current.get(k)]
    if differ:
        shown = ", ".join(f"{k} (saved {saved.get(k)!r}, now {current.get(k)!r})" for k in differ)
        raise ConfigError(f"resume: the run in {where} was made with another config: {shown}")


def _final_complete(directory: Path) -> bool:
    path = directory / "final.json"
    if not path.exists():
        return False
    data = json.loads(path.read_text(encoding="utf-8"))
    return not data.get("failed") and not data.get("missing_replies")


def restore_job(job: Job, run_config: Mapping[str, Any]) -> str:
    """Prepare ``job`` to continue from its checkpoint; return what was done (for the log).

    Parameters
    ----------
    job : Job
        A job built for the run (fresh strategy and initial arrays).
    run_config : mapping
        The job's flat run config now (compared with its saved ``config.json``).
    """
    directory = job.recorder.directory
    config_file = directory / "config.json"
    if config_file.exists():
        data = json.loads(config_file.read_text(encoding="utf-8"))
        check_same_config(data.get("run_config", {}), run_config, directory)
        job.run_key = str(data.get("run_key") or job.run_key)
    if _final_complete(directory):
        job.finished = True
        return f"job {job.name}: already finished"
    (directory / "final.json").unlink(missing_ok=True)
    restored = load_checkpoint(directory / "checkpoint", job.strategy)
    last = 0
    if restored is not None:
        last, job.arrays = restored
        job.checkpoint_round = last
    job.start_round = last + 1
    dropped = len([r for r in read_rounds(directory) if int(r.get("round", 0)) > last])
    job.recorder.truncate_rounds_after(last)
    message = (
        f"job {job.name}: resuming after round {last} ({dropped} recorded rounds after it "
        "will be run again)"
    )
    log(INFO, "%s", message)
    return message
