"""The smoothed refinement rule end to end: movers are told, re-fit their local tier, counted."""

from __future__ import annotations

import pytest
from flwr.app import Message

from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.results import read_rounds
from hierfedcea.server_app import run_jobs

EAGER = {  # refine after rounds 2 and 4, on any gain, into any cluster
    "num-facilities": 6,
    "num-server-rounds": 4,
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.0,
    "eval.final-days": 0.0,
    "engine.checkpoint-every": 0,
    "privacy.mode": "none",
    "aggregation.t-warm": 1,
    "aggregation.refine-every": 2,
    "aggregation.tau": 0.0,
    "aggregation.min-cluster-size": 1,
    "aggregation.hysteresis": 0.0,
    "aggregation.handoff-steps": 7,
}


def _run(tmp_path, rule: str) -> tuple[list[dict], list[Message]]:
    cfg = with_overrides(
        RunConfig(), {**EAGER, "aggregation.refinement": rule, "output-dir": str(tmp_path)}
    )
    sent: list[Message] = []
    client = client_app

    def spy(msg: Message, context):  # type: ignore[no-untyped-def]
        sent.append(msg)
        return client(msg, context)

    grid = InProcessGrid(spy, 6, run_config=to_run_config(cfg))
    run_jobs(grid, cfg, echo=False)
    return read_rounds(tmp_path), sent


@pytest.mark.slow
def test_movers_get_the_flag_and_take_the_handoff_steps(tmp_path) -> None:
    rounds, sent = _run(tmp_path, "smoothed")
    moved = {m["facility"] for m in rounds[1]["strategy"]["moves"]}  # refinement after round 2
    assert moved, "tau 0 and no size limit: someone moves"
    flagged = {
        r.metadata.dst_node_id
        for r in sent
        if r.metadata.message_type == "train"
        and int(r.content.config_records["config"].get("server-round", 0)) == 3
        and int(r.content.config_records["config"].get("cluster-moved", 0)) == 1
    }
    assert len(flagged) == len(moved)
    before, after = rounds[1]["facilities"], rounds[2]["facilities"]
    for fid in after:
        taken = after[fid]["local-steps"] - before[fid]["local-steps"]
        assert taken == (5 + 7 if fid in moved else 5), fid
    totals = rounds[-1]["strategy"]
    assert totals["moves_total"] == sum(len(r["strategy"]["moves"]) for r in rounds)
    assert rounds[-1]["aggregated"]["moves-total"] == totals["moves_total"]


@pytest.mark.slow
def test_the_papers_rule_sends_no_handoff(tmp_path) -> None:
    rounds, sent = _run(tmp_path, "paper")
    assert not any(int(r.content.config_records["config"].get("cluster-moved", 0)) for r in sent)
    for f in rounds[2]["facilities"]:
        assert (
            rounds[2]["facilities"][f]["local-steps"] - rounds[1]["facilities"][f]["local-steps"]
            == 5
        )
