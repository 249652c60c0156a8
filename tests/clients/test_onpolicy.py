"""On-policy data (the credible protocol): the window holds the deployed models' own days."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hierfedcea.client_app import app as client_app
from hierfedcea.clients import onpolicy
from hierfedcea.clients.durable import durable_state
from hierfedcea.clients.facility import derived_seed, facility_of
from hierfedcea.clients.store import FacilityStore
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.model import PIDMLP, paper_view, state_arrays
from hierfedcea.results import read_rounds
from hierfedcea.server_app import run_jobs
from hierfedcea.sim import MLPPolicy, make_dataset
from hierfedcea.sim.tuning import TunedGains

SMALL = {
    "protocol": "credible",
    "num-facilities": 3,
    "fleet.data-days": 2.0,
    "testbed.window-days": 2,
    "eval.round-hours": 0.0,
    "eval.final-days": 0.25,
    "engine.checkpoint-every": 0,
    "training.local-steps": 3,
}


@pytest.fixture(autouse=True)
def quick_oracle(tmp_path, monkeypatch):
    """A fixed 'tuned' oracle (SIMC x (1, 1.5, 1)) in a private cache: no tuning in tests."""
    monkeypatch.setenv("HIERFEDCEA_CACHE_DIR", str(tmp_path / "cache"))

    def fake(fac, spec):  # type: ignore[no-untyped-def]
        return TunedGains(fac.facility_id, (1.0, 1.5, 1.0), 0.0, 0.0, 0, 0.0)

    monkeypatch.setattr("hierfedcea.sim.tuning.tune_multipliers", fake)


def _model(seed: int) -> dict[str, np.ndarray]:
    model = PIDMLP(generator=torch.Generator().manual_seed(seed))
    return state_arrays(model)


def test_the_window_holds_the_days_the_deployed_models_ran_relabelled(tmp_path) -> None:
    cfg = with_overrides(RunConfig(), SMALL)
    store = FacilityStore(tmp_path / "store", facility_of(cfg, 1).facility_id, "job0")
    a, b = _model(1), _model(2)
    w1 = onpolicy.collect(store, cfg, 1, 1, a, fresh=True)
    assert w1.days == (1, 2)  # the last logged day, then round 1's day under model a
    own = make_dataset(
        facility_of(cfg, 1),
        days=1.0,
        seed=derived_seed(cfg.seed, 1, 5, 2),
        start_day=2,
        policy=MLPPolicy.from_paper_view(paper_view(a), "integral-action"),
        labels="tuned",
        features="integral-action",
    )
    np.testing.assert_array_equal(w1.X[w1.day == 2], own.X)
    np.testing.assert_array_equal(w1.Y[w1.day == 2], own.Y)
    w2 = onpolicy.collect(store, cfg, 1, 2, b, fresh=False)
    assert w2.days == (2, 3)  # the window slid: day 1 left, day 3 (model b) came
    np.testing.assert_array_equal(w2.X[w2.day == 2], own.X)  # kept from the store
    other = onpolicy.collect(store, cfg, 1, 2, a, fresh=False)  # round 2 again, model a
    assert not np.array_equal(other.X[other.day == 3], w2.X[w2.day == 3])
    again = onpolicy.collect(store, cfg, 1, 2, b, fresh=False)
    np.testing.assert_array_equal(again.X, w2.X)  # a re-delivered round replaces its day
    assert onpolicy.collect(store, cfg, 1, 1, a, fresh=True).days == (1, 2)


@pytest.mark.slow
def test_credible_rounds_train_on_the_window_and_the_ledger_counts_each_rounds_rate(
    tmp_path, no_run_figures
):
    cfg = with_overrides(
        RunConfig(), {**SMALL, "num-server-rounds": 3, "output-dir": str(tmp_path)}
    )
    grid = InProcessGrid(client_app, 3, run_config=to_run_config(cfg))
    run_jobs(grid, cfg, echo=False)
    rounds = read_rounds(tmp_path)
    for node, ctx in grid.contexts.items():
        fid = facility_of(cfg, node - 1).facility_id
        sizes = [r["facilities"][fid]["num-examples"] for r in rounds]
        assert all(900 < n < 2 * 1100 for n in sizes)  # two days of ~1,000 states
        durable = durable_state({}, str(tmp_path), ctx.run_id, fid, "hierfedcea-full-seed0")
        assert durable is not None
        state = durable.load(3)  # the facility's state after round 3 (its durable store)
        assert state is not None
        ledger = state.ledger
        assert ledger is not None
        assert ledger.steps == 3 * 3
        rates = {round(64 / n, 12) for n in sizes}
        assert {round(q, 12) for q, _ in ledger.segments} == rates
        store = FacilityStore(tmp_path / "facility-store", fid, "hierfedcea-full-seed0")
        assert onpolicy.load_window(store, cfg, node - 1).days == (3, 4)  # rounds 2 and 3


@pytest.mark.parametrize(("day", "days"), [(12, 3), (11, 3), (13, 1), (9, 10)])
def test_advance_is_with_day_then_last(day: int, days: int) -> None:
    """One pass equals the two it replaces: same samples, same order, for any day and W."""
    rng = np.random.default_rng(0)
    n = 60
    old = onpolicy.Window(
        rng.random((n, 7), dtype=np.float32),
        rng.random((n, 3), dtype=np.float32),
        np.repeat(np.arange(8, 14, dtype=np.int64), 10),  # days 8..13 (some after `day`)
    )
    new = onpolicy.Dataset(
        rng.random((7, 7)), rng.random((7, 3)), np.zeros(7), np.zeros(7, dtype=np.int64), "d"
    )
    expected = old.with_day(day, new).last(days, day)
    got = old.advance(day, new, days)
    for a, b in ((got.X, expected.X), (got.Y, expected.Y), (got.day, expected.day)):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
