"""Did every facility keep its state? Lost state updates, counted from a job's own records.

A facility's reply carries its cumulative ``local-steps``, which it reads from and writes
back to ``context.state`` each round. If one round's state update is lost (Flower's
simulation engine keeps whichever copy of a node's context comes back last, so two messages
of one facility in flight at once can overwrite each other; see
:class:`hierfedcea.config.EngineConfig` ``window``), the next reply repeats the previous
count: the local tier and the privacy ledger of that round were lost with it, and the
facility's reported epsilon misses that round. This module counts such repeats so that the
report can say how many of a run's facility-rounds were affected, instead of assuming none.

Counted per job from ``rounds.jsonl`` (consecutive participations of a facility whose count
did not grow) and ``final.json`` (a final count below the last round's).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from typing import Any

__all__ = ["StateAudit", "audit_job", "merge_audits"]

STEPS_KEY = "local-steps"


@dataclass(frozen=True)
class StateAudit:
    """Lost state updates of one job (or a sum of jobs).

    Attributes
    ----------
    facility_rounds : int
        Facility replies that carried a step count.
    lost : int
        Of those, the state updates found lost (including the final round's).
    facilities_affected : int
        Facilities with at least one lost update.
    max_lost_per_facility : int
        Most updates lost by one facility (rounds missing from its privacy ledger).
    jobs : int
        Jobs audited.
    jobs_affected : int
        Jobs with at least one lost update.
    """

    facility_rounds: int = 0
    lost: int = 0
    facilities_affected: int = 0
    max_lost_per_facility: int = 0
    jobs: int = 0
    jobs_affected: int = 0

    def to_dict(self) -> dict[str, int]:
        """As a plain dict."""
        return asdict(self)


def _steps(metrics: Mapping[str, Any]) -> float | None:
    value = metrics.get(STEPS_KEY)
    return float(value) if isinstance(value, int | float) else None


def audit_job(
    rounds: Iterable[Mapping[str, Any]], final: Mapping[str, Any] | None = None
) -> StateAudit:
    """Count lost state updates in one job's per-round records (and its final record).

    Parameters
    ----------
    rounds : iterable of mapping
        The job's ``rounds.jsonl`` records (``round`` and ``facilities`` ->
        ``{facility id: metrics}``), in any order.
    final : mapping, optional
        Its ``final.json`` (``facilities`` -> metrics with the count after the last round).
    """
    last: dict[str, float] = {}
    lost: dict[str, int] = {}
    replies = 0
    for record in sorted(rounds, key=lambda r: int(r.get("round", 0))):
        for fid, metrics in dict(record.get("facilities", {})).items():
            steps = _steps(metrics)
            if steps is None:
                continue
            replies += 1
            if fid in last and steps <= last[fid]:
                lost[fid] = lost.get(fid, 0) + 1
            last[fid] = steps
    for fid, metrics in dict((final or {}).get("facilities", {})).items():
        steps = _steps(metrics)
        if steps is not None and fid in last and steps < last[fid]:
            lost[fid] = lost.get(fid, 0) + 1
    total = sum(lost.values())
    return StateAudit(
        facility_rounds=replies,
        lost=total,
        facilities_affected=sum(1 for v in lost.values() if v),
        max_lost_per_facility=max(lost.values(), default=0),
        jobs=1,
        jobs_affected=int(total > 0),
    )


def merge_audits(audits: Iterable[StateAudit]) -> StateAudit:
    """The sum of several jobs' audits (maximum of the per-facility maxima)."""
    out = StateAudit()
    for a in audits:
        out = StateAudit(
            facility_rounds=out.facility_rounds + a.facility_rounds,
            lost=out.lost + a.lost,
            facilities_affected=out.facilities_affected + a.facilities_affected,
            max_lost_per_facility=max(out.max_lost_per_facility, a.max_lost_per_facility),
            jobs=out.jobs + a.jobs,
            jobs_affected=out.jobs_affected + a.jobs_affected,
        )
    return out
