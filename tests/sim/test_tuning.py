"""The tuned oracle: closed-loop optimality against its rivals, the cache, label consistency."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import evaluate, simulate
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import ScaledPolicy, default_policy
from hierfedcea.sim.tuning import (
    OracleCache,
    TunedGains,
    TuningSpec,
    consistent_integrator,
    oracle_labels,
    tune_multipliers,
    tuned_gains,
)

FLEET = make_fleet(30, "full", seed=0)
QUICK = TuningSpec(train_days=(5, 185), maxfev=40)


@pytest.mark.slow
@pytest.mark.parametrize("index", [3, 7])  # a mini-split room and a rooftop unit
def test_tuned_oracle_beats_every_simple_rival_on_held_out_days_in_two_seasons(index: int) -> None:
    """Tuned on days 5 and 185, tested on days 20 and 200 with another weather seed.

    Rivals (the credible protocol's 80 % rule): x0.7 and x1.4 of the tuned gains, Ki x0.5
    and x2, the commissioning default.  The plain SIMC rule loses to some rival on these
    facilities (that is why the oracle is tuned).
    """
    fac = FLEET[index]
    gains = tune_multipliers(fac, QUICK)
    assert gains.rmse_tuned < gains.rmse_simc
    m = np.asarray(gains.multipliers)
    base = oracle_policy(fac)

    def scaled(a: tuple[float, float, float]) -> ScaledPolicy:
        s = m * np.asarray(a)
        return ScaledPolicy(base, (float(s[0]), float(s[1]), float(s[2])))

    rivals = [scaled((0.7,) * 3), scaled((1.4,) * 3), scaled((1, 0.5, 1)), scaled((1, 2, 1))]
    rivals.append(default_policy(fac))
    for day in (20, 200):
        pols = [gains.policy(fac), *rivals]
        rmse = [r.rmse_vpd_kpa for r in evaluate([fac] * len(pols), pols, 1.0, 909, day)]
        assert all(rmse[0] < r for r in rmse[1:]), (day, rmse)
    simc = [
        base,
        *(ScaledPolicy(base, a) for a in ((0.7,) * 3, (1.4,) * 3, (1, 0.5, 1), (1, 2, 1))),
    ]
    rmse = [r.rmse_vpd_kpa for r in evaluate([fac] * 5, simc, 1.0, 909, 20)]
    assert min(rmse[1:]) < rmse[0]  # SIMC itself is beaten by one of its rescalings


def test_the_cache_serves_a_fit_once_and_keys_on_facility_spec_and_sources(tmp_path, monkeypatch):
    calls: list[str] = []

    def fake(fac, spec):  # type: ignore[no-untyped-def]
        calls.append(fac.facility_id)
        return TunedGains(fac.facility_id, (1.5, 2.0, 0.5), 0.05, 0.04, 7, 0.1)

    monkeypatch.setattr("hierfedcea.sim.tuning.tune_multipliers", fake)
    cache = OracleCache(tmp_path)
    a = tuned_gains(FLEET[0], QUICK, cache)
    b = tuned_gains(FLEET[0], QUICK, cache)
    assert a == b
    assert calls == ["F00"]
    assert json.loads(cache.path(FLEET[0], QUICK).read_text())["gains"]["multipliers"] == [
        1.5,
        2.0,
        0.5,
    ]
    tuned_gains(FLEET[0], TuningSpec(train_days=(5,), maxfev=40), cache)  # another spec
    tuned_gains(FLEET[1], QUICK, cache)  # another facility
    assert calls == ["F00", "F00", "F01"]
    assert OracleCache.key(FLEET[0], QUICK) != OracleCache.key(FLEET[1], QUICK)
    monkeypatch.setattr("hierfedcea.sim.tuning._digest", lambda: "other physics")
    assert cache.load(FLEET[0], QUICK) is None  # a physics change is a miss
    monkeypatch.undo()
    cache.path(FLEET[0], QUICK).write_text("{not json")
    assert cache.load(FLEET[0], QUICK) is None  # a corrupt entry is a miss, not an error


def test_labels_do_not_depend_on_the_gains_of_the_logging_controller() -> None:
    """At one operating point and load, two loggers' integrators give the same label."""
    fac = FLEET[7]
    oracle = ScaledPolicy(oracle_policy(fac), (0.8, 3.7, 1.6))
    x = np.array([[26.0, 55.0, 25.5, 1100.0, 900.0, 0.02, 0.0]] * 2)
    load = np.array([0.45, 0.45])
    x[0, 6], x[1, 6] = load[0] / 2e-4, load[1] / 2e-2  # a sluggish and a brisk Ki
    y = oracle_labels(oracle, x, load)
    np.testing.assert_allclose(y[0], y[1])
    # the SIMC rule at the logged integrators differs (the paper's labels)
    assert not np.allclose(oracle(x)[0], oracle(x)[1])


def test_consistent_integrator_recovers_the_oracles_own_integrator() -> None:
    fac = FLEET[7]
    oracle = ScaledPolicy(oracle_policy(fac), (0.8, 3.7, 1.6))
    x = np.array([[26.0, 55.0, 25.5, 1100.0, 900.0, 0.02, v] for v in (80.0, 3.0, 0.0, -30.0)])
    load = oracle(x)[:, 1] * x[:, 6]
    np.testing.assert_allclose(
        consistent_integrator(oracle, x, load), x[:, 6], rtol=1e-5, atol=1e-9
    )


def test_under_its_own_control_the_oracles_labels_are_the_gains_it_applies() -> None:
    """Closed loop under the tuned oracle: labels at the true state ~ the gains in use."""
    fac = FLEET[2]
    oracle = ScaledPolicy(oracle_policy(fac), (1.3, 0.9, 1.05))
    res = simulate([fac], [oracle], days=0.25, seed=4, start_day=50, trace_every_s=600.0)
    d = res.traces.data.reshape(-1, L.N_TRACE)[5:]
    y = oracle_labels(oracle, d[:, L.T_XT0 : L.T_XT6 + 1], d[:, L.T_KI] * d[:, L.T_XT6])
    applied = d[:, [L.T_KP, L.T_KI, L.T_KD]]
    # the loop's gains come from noisy measurements up to 60 s old: close, not equal
    assert np.median(np.abs(y / applied - 1.0)) < 0.05
