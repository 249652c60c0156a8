"""The lost-state-update audit on hand-made per-round records."""

from __future__ import annotations

from hierfedcea.experiments.integrity import StateAudit, audit_job, merge_audits


def rounds_of(steps: dict[str, list[float | None]]) -> list[dict]:
    """Per-round records where facility ``f`` reports ``steps[f][r]`` in round r + 1."""
    n = max(len(v) for v in steps.values())
    return [
        {
            "round": r + 1,
            "facilities": {
                f: {"local-steps": v[r]}
                for f, v in steps.items()
                if r < len(v) and v[r] is not None
            },
        }
        for r in range(n)
    ]


def test_a_repeated_count_is_one_lost_update():
    records = rounds_of({"F00": [5, 10, 10, 15], "F01": [5, 10, 15, 20]})
    audit = audit_job(reversed(records))  # order of the records does not matter
    assert audit == StateAudit(
        facility_rounds=8,
        lost=1,
        facilities_affected=1,
        max_lost_per_facility=1,
        jobs=1,
        jobs_affected=1,
    )


def test_late_joiners_and_missing_replies_are_not_losses():
    records = rounds_of({"F00": [None, None, 5, 10], "F01": [5, None, 15, 20]})
    assert audit_job(records).lost == 0


def test_the_final_state_is_checked_against_the_last_round():
    records = rounds_of({"F00": [5, 10], "F01": [5, 10]})
    final = {"facilities": {"F00": {"local-steps": 10.0}, "F01": {"local-steps": 5.0}}}
    audit = audit_job(records, final)
    assert (audit.lost, audit.facilities_affected) == (1, 1)


def test_consecutive_losses_add_up_and_merge_sums_jobs():
    a = audit_job(rounds_of({"F00": [5, 5, 5, 10]}))
    b = audit_job(rounds_of({"F00": [5, 10], "F01": [5, 10]}))
    assert a.lost == a.max_lost_per_facility == 2
    total = merge_audits([a, b])
    assert (total.jobs, total.jobs_affected, total.lost, total.facility_rounds) == (2, 1, 2, 8)
    assert total.max_lost_per_facility == 2
    assert merge_audits([]) == StateAudit()
