"""What a facility has spent over every job of a run that trained on its data.

Several jobs multiplexed in one run (a sweep, a table of methods) each keep their own ledger
and report their own epsilon. When two jobs train on the *same* facility data, that facility's
data have been released through both: its guarantee is the composition of the jobs'
mechanisms, not either one. The facility holds every job's ledger in its own state (its
durable store, where each job's directory notes its job index, or ``context.state``), so it
computes the total itself (:func:`run_spend`) and reports it next to the per-job figure as
``privacy.run.*``.

Which jobs share data: a simulated facility is a pure function of the job's seed, fleet size and
heterogeneity (:func:`data_key`); jobs that differ only in method, privacy, training or
evaluation settings train on the same facility, and windows of different length overlap. A job
that released un-noised updates of those data (``privacy.mode`` ``none`` or ``clip-only``, any
method but Local-Only) makes the total infinite; so does a DP job of the other privacy unit
(record versus facility level), whose mechanism is not accounted in this unit here.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

from hierfedcea.clients.durable import DurableState
from hierfedcea.clients.state import FacilityState
from hierfedcea.clients.store import FacilityStore
from hierfedcea.config import RunConfig
from hierfedcea.methods import method_spec
from hierfedcea.privacy.accounting import account_composed
from hierfedcea.privacy.ledger import PrivacyLedger

__all__ = ["JOB_INDEX", "RUN_PREFIX", "data_key", "mark_job", "run_spend", "stored_states"]

#: The entry of a job's store directory that names its job index (for :func:`stored_states`).
JOB_INDEX = "job-index"

#: Prefix of the run-wide metrics.
RUN_PREFIX = "privacy.run."


def data_key(cfg: RunConfig) -> tuple[int, int, str]:
    """What fixes a simulated facility's data: (seed, number of facilities, heterogeneity)."""
    return (cfg.seed, cfg.fleet.num_facilities, cfg.fleet.heterogeneity)


def run_spend(
    states: Mapping[int, FacilityState], jobs: Sequence[RunConfig], job: int
) -> dict[str, float]:
    """``privacy.run.*`` metrics of one facility for job ``job``.

    Parameters
    ----------
    states : mapping
        The facility's state of each job of the run it holds one for, by job index
        (:func:`stored_states`, or ``context.state``); a job missing here released nothing.
    jobs : sequence of RunConfig
        Every job of the run, in job-index order.
    job : int
        The job being reported.

    Returns
    -------
    dict
        ``privacy.run.jobs`` (jobs that released from these data), ``privacy.run.unprotected-jobs``
        (of them, released without an accounted guarantee in this job's unit) and
        ``privacy.run.epsilon-joint-rdp`` / ``-pld``: the composition at this job's delta
        (infinite if any job was unprotected). Empty if this job accounts nothing.
    """
    own = states.get(job)
    mine = own.ledger if own is not None else None
    if mine is None:
        return {}
    ledgers: list[PrivacyLedger] = []
    unprotected = 0
    for index, cfg in enumerate(jobs):
        if data_key(cfg) != data_key(jobs[job]) or method_spec(cfg.strategy.name).tier_map == (
            "local"
        ):
            continue  # other data, or a method that releases nothing
        fs = states.get(index)
        if fs is None or fs.rounds == 0:
            continue
        if fs.ledger is None or fs.ledger.mode != mine.mode:
            unprotected += 1
        else:
            ledgers.append(fs.ledger)
    out = {
        f"{RUN_PREFIX}jobs": float(len(ledgers) + unprotected),
        f"{RUN_PREFIX}unprotected-jobs": float(unprotected),
    }
    delta = jobs[job].privacy.delta
    spent = (
        {a: math.inf for a in ("rdp", "pld")}
        if unprotected
        else account_composed(
            ledgers, delta=delta, sampling_rate_grid=jobs[job].privacy.sampling_rate_grid
        )
    )
    out.update({f"{RUN_PREFIX}epsilon-joint-{a}": float(v) for a, v in spent.items()})
    return out


def mark_job(store: FacilityStore, job: int) -> None:
    """Note in the job's store directory which job index it belongs to (once)."""
    path = store.path(JOB_INDEX, ".json")
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"job": int(job)}), encoding="utf-8")


def stored_states(base: Path, facility_id: str, run_key: str = "") -> dict[int, FacilityState]:
    """The facility's newest durable state of every job it marked (:func:`mark_job`)."""
    out: dict[int, FacilityState] = {}
    root = Path(base) / facility_id
    if not root.is_dir():
        return out
    for marker in sorted(root.glob(f"*/{JOB_INDEX}.json")):
        try:
            job = int(json.loads(marker.read_text(encoding="utf-8"))["job"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        found = DurableState(FacilityStore(Path(base), facility_id, marker.parent.name)).load(
            2**62, run_key
        )
        if found is not None:
            out[job] = found
    return out
