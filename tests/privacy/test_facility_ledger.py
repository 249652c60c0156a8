"""The facility's ledger through the ClientApp: every round counted, gaps counted, never less.

The epsilons a facility reports are checked against dp-accounting's own RDP accountant run on
the number of DP-SGD steps the facility really took, so a ledger that is reset, skips a round or
is calibrated for fewer steps than a method takes fails here.
"""

from __future__ import annotations

import json

import dp_accounting
import pytest

from hierfedcea.client_app import app as client_app
from hierfedcea.clients.store import store_base
from hierfedcea.config import to_run_config, with_overrides
from hierfedcea.errors import ConfigError
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.privacy.accounting import account_composed
from hierfedcea.results import read_final
from tests.privacy._runs import (
    Spy,
    by_facility,
    exchange,
    ledger_of,
    message,
    rdp_epsilon,
    run,
    small,
)

E, B = 5, 64


def _eps(reply_metrics: dict[str, float]) -> float:
    return reply_metrics["privacy.epsilon-joint-rdp"]


@pytest.mark.slow
def test_every_round_is_in_the_ledger_through_the_client_app(tmp_path):
    """A ledger reset (or lost) every round would report one round's epsilon after three."""
    spy = Spy()
    run(small(**{"num-server-rounds": 3}), tmp_path, spy)
    delta = 1e-5
    for node, replies in by_facility(spy.of("train")).items():
        ledger = ledger_of(tmp_path, node)
        assert ledger is not None
        assert (ledger.rounds, ledger.steps, ledger.missed_rounds) == (3, 3 * E, 0)
        q = B / replies[0].metrics["num-examples"]
        z = ledger.noise.joint_noise_multiplier
        for k, reply in enumerate(replies, start=1):  # the running epsilon after k rounds
            assert reply.server_round == k
            assert _eps(reply.metrics) == pytest.approx(rdp_epsilon(z, q, k * E, delta), rel=1e-9)
    for metrics in read_final(tmp_path)["facilities"].values():
        assert metrics["privacy.missed-rounds"] == 0.0


def test_a_round_lost_from_the_facility_state_is_counted(tmp_path):
    """Round 2's state update is lost (the state is put back to after round 1): round 3 and
    the final evaluation count it anyway."""
    cfg = small(**{"num-server-rounds": 4, "strategy": "fedavg", "eval.round-hours": 0.0})
    cfg = with_overrides(cfg, {"output-dir": str(tmp_path)})
    grid = InProcessGrid(client_app, 3, run_config=to_run_config(cfg))
    node = 1
    first = exchange(grid, message(cfg, node, "train", 1))
    assert not first.has_error(), first.error
    (saved,) = store_base({}, str(tmp_path), 1).glob("F00/*/state-r*.json")
    after_round_1 = saved.read_bytes()
    exchange(grid, message(cfg, node, "train", 2))
    for version in saved.parent.glob("state-r*.json"):  # the write of round 2 is lost
        version.unlink()
    saved.write_bytes(after_round_1)
    third = exchange(grid, message(cfg, node, "train", 3))
    metrics = dict(third.content.metric_records["metrics"])
    ledger = ledger_of(tmp_path, node)
    assert ledger is not None
    assert (ledger.rounds, ledger.missed_rounds, ledger.steps) == (3, 1, 3 * E)
    assert metrics["privacy.missed-rounds"] == 1.0
    q = B / float(metrics["num-examples"])  # type: ignore[arg-type]
    z = ledger.noise.joint_noise_multiplier
    assert metrics["privacy.epsilon-joint-rdp"] == pytest.approx(rdp_epsilon(z, q, 3 * E, 1e-5))
    # the last round (4) never reached the facility: the final evaluation counts it too
    final = exchange(grid, message(cfg, node, "evaluate", 4))
    fm = dict(final.content.metric_records["metrics"])
    assert fm["privacy.missed-rounds"] == 2.0
    assert fm["privacy.epsilon-joint-rdp"] == pytest.approx(rdp_epsilon(z, q, 4 * E, 1e-5))


@pytest.mark.slow
def test_a_late_joiner_is_accounted_for_the_rounds_it_took_part_in(tmp_path):
    """Facility 1 joins in round 3 of 4: two rounds in its ledger, no gap counted before."""
    spy = Spy()
    cfg = small(
        **{
            "num-server-rounds": 4,
            "coldstart.facility": 1,
            "coldstart.join-round": 3,
            "coldstart.days-per-round": 0.5,  # half a day of data in round 3, a day in round 4
        }
    )
    run(cfg, tmp_path, spy)
    replies = by_facility(spy.of("train"))
    assert [r.server_round for r in replies[2]] == [3, 4]  # node 2 is partition 1
    ledger = ledger_of(tmp_path, 2)
    assert ledger is not None
    assert (ledger.rounds, ledger.missed_rounds, ledger.steps) == (2, 0, 2 * E)
    z = ledger.noise.joint_noise_multiplier
    (q3, s3), (_q4, s4) = ledger.segments  # its data grow, so q falls
    assert (s3, s4) == (E, E)
    assert q3 == pytest.approx(B / replies[2][0].metrics["num-examples"])
    expected = account_composed([ledger], delta=1e-5)["rdp"]
    assert _eps(replies[2][-1].metrics) == pytest.approx(expected)
    assert expected < rdp_epsilon(z, q3, 4 * E, 1e-5)  # not charged for rounds 1-2
    others = [_eps(r[-1].metrics) for n, r in replies.items() if n != 2]
    assert all(_eps(replies[2][-1].metrics) < e for e in others)


@pytest.mark.slow
def test_perfedavg_spends_what_it_is_calibrated_for(tmp_path):
    """Per-FedAvg takes 2E private steps a round; its calibration must count them."""
    spy = Spy()
    cfg = small(strategy="perfedavg", **{"privacy.target-epsilon-joint": 2.0})
    run(cfg, tmp_path, spy)
    for node, replies in by_facility(spy.of("train")).items():
        ledger = ledger_of(tmp_path, node)
        assert ledger is not None
        assert ledger.steps == 2 * 2 * E
        spent = _eps(replies[-1].metrics)
        assert 1.9 < spent <= 2.0 * (1 + 1e-4)


@pytest.mark.slow
def test_the_run_total_composes_every_job_on_the_same_data(tmp_path):
    jobs = [
        {"name": "dp2", "privacy.target-epsilon-joint": 2.0},
        {"name": "dp4", "strategy": "fedavg", "privacy.target-epsilon-joint": 4.0},
        {"name": "other-data", "seed": 1, "privacy.target-epsilon-joint": 4.0},
        {"name": "local", "strategy": "local", "privacy.mode": "none"},
    ]
    grid = run(small(jobs=json.dumps(jobs)), tmp_path)
    finals = {j["name"]: read_final(tmp_path / str(j["name"])) for j in jobs}
    for node in grid.contexts:
        fid = f"F{node - 1:02d}"
        dp2, dp4 = (ledger_of(tmp_path, node, job) for job in (0, 1))
        assert dp2 is not None
        assert dp4 is not None
        f2, f4 = finals["dp2"]["facilities"][fid], finals["dp4"]["facilities"][fid]
        reference = account_composed([dp2, dp4], delta=1e-5)["rdp"]
        # independent: dp-accounting on both jobs' steps (q = B / n for both, same data)
        q = B / f2["num-examples"]
        acc = dp_accounting.rdp.RdpAccountant()
        for ledger in (dp2, dp4):
            step = dp_accounting.PoissonSampledDpEvent(
                q, dp_accounting.GaussianDpEvent(ledger.noise.joint_noise_multiplier)
            )
            acc.compose(dp_accounting.SelfComposedDpEvent(step, ledger.steps))
        assert reference == pytest.approx(acc.get_epsilon(1e-5), rel=1e-9)
        for f in (f2, f4):
            assert f["privacy.run.epsilon-joint-rdp"] == pytest.approx(reference)
            assert f["privacy.run.jobs"] == 2.0  # Local-Only releases nothing; seed 1 is other data
        assert reference > max(f2["privacy.epsilon-joint-rdp"], f4["privacy.epsilon-joint-rdp"])
        other = finals["other-data"]["facilities"][fid]
        assert other["privacy.run.jobs"] == 1.0
        assert other["privacy.run.epsilon-joint-rdp"] == pytest.approx(
            other["privacy.epsilon-joint-rdp"]
        )


@pytest.mark.slow
def test_a_job_without_noise_on_the_same_data_makes_the_run_total_infinite(tmp_path):
    jobs = [{"name": "dp"}, {"name": "plain", "strategy": "fedavg", "privacy.mode": "none"}]
    run(small(jobs=json.dumps(jobs), **{"num-server-rounds": 1}), tmp_path)
    for metrics in read_final(tmp_path / "dp")["facilities"].values():
        assert metrics["privacy.run.unprotected-jobs"] == 1.0
        assert metrics["privacy.run.epsilon-joint-rdp"] is None  # infinite (JSON has no inf)
        assert metrics["privacy.epsilon-joint-rdp"] > 0  # the per-job figure is still there


def test_window_above_one_is_refused_for_dp_runs() -> None:
    with pytest.raises(ConfigError, match=r"engine\.window = 1"):
        small(**{"engine.window": 2})
    assert small(**{"engine.window": 2, "privacy.mode": "none"}).engine.window == 2
    assert small(**{"engine.window": 2, "privacy.mode": "clip-only"}).engine.window == 2
