"""The oracle: closed-loop dominance over detuned gains and the default; physically sane gains."""

from __future__ import annotations

import numpy as np
import pytest

from hierfedcea.sim import features as F  # noqa: N812
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import evaluate, simulate
from hierfedcea.sim.fleet import make_facility, make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import ScaledPolicy, default_policy


@pytest.mark.slow
@pytest.mark.parametrize("start_day", [10, 200])
def test_oracle_beats_half_double_and_default_gains_on_most_facilities(start_day: int) -> None:
    """30 facilities, full heterogeneity, one day in winter and in summer.

    Measured here: the oracle has the lowest VPD RMSE of the four on 24-25 of 30 facilities
    (the exceptions are greenhouses in extreme climates, whose vents and boilers limit
    control whatever the gains, and one fast integrated HVAC-D room that prefers x0.7).
    """
    fleet = make_fleet(30, "full", seed=0)
    candidates = {
        "oracle": [oracle_policy(f) for f in fleet],
        "x0.5": [ScaledPolicy.uniform(oracle_policy(f), 0.5) for f in fleet],
        "x2": [ScaledPolicy.uniform(oracle_policy(f), 2.0) for f in fleet],
        "default": [default_policy(f) for f in fleet],
    }
    rmse = {
        name: np.array([r.rmse_vpd_kpa for r in evaluate(fleet, pols, days=1.0, seed=3,
                                                          start_day=start_day)])
        for name, pols in candidates.items()
    }  # fmt: skip
    best = (rmse["oracle"] < rmse["x0.5"]) & (rmse["oracle"] < rmse["x2"])
    best &= rmse["oracle"] < rmse["default"]
    assert best.sum() >= 21, best.sum()
    indoor = np.array([f.facility_type == "indoor" for f in fleet])
    assert best[indoor].mean() >= 0.9
    # and by a margin on the fleet: the default is far worse, like the paper's Local-Only
    assert np.median(rmse["oracle"]) < 0.75 * np.median(rmse["x0.5"])
    assert np.median(rmse["oracle"]) < 0.6 * np.median(rmse["default"])


def test_oracle_gains_are_positive_finite_and_scale_to_order_one() -> None:
    fleet = make_fleet(30, "full", seed=0)
    res = simulate(fleet, [default_policy(f) for f in fleet], days=1.0, seed=1, trace_every_s=900.0)
    ys = []
    for i, f in enumerate(fleet):
        d = res.traces.for_facility(i).reshape(-1, L.N_TRACE)
        y = oracle_policy(f)(d[:, L.T_XT0 : L.T_XT6 + 1])
        assert np.all(np.isfinite(y))
        assert np.all(y > 0.0)
        ys.append(F.scale_gains(y))
    scaled = np.concatenate(ys)
    assert np.all(np.abs(scaled.mean(axis=0)) < 0.6)
    assert np.all((scaled.std(axis=0) > 0.3) & (scaled.std(axis=0) < 2.0))


def test_oracle_follows_the_physics_of_its_operating_point() -> None:
    """More dehumidifier capacity means lower gains; lights off and less gain scheduling."""
    small = make_facility("lettuce", "4A", "integrated_hvacd", seed=1, sizing_factor=0.7)
    large = make_facility("lettuce", "4A", "integrated_hvacd", seed=1, sizing_factor=1.4)
    x = np.array([[23.0, 71.0, 22.5, 1000.0, 280.0, 0.0, 200.0]])
    g_small, g_large = oracle_policy(small)(x)[0], oracle_policy(large)(x)[0]
    # Kc ~ 1 / (initial VPD slope per unit output): halving the capacity halves the moisture
    # and heat paths of that slope, not the cascade's share
    assert 1.4 < g_small[0] / g_large[0] < 2.0
    # a slower dehumidifier (rooftop: 240 s dead time) calls for lower Kp and more Kd / Kp
    slow = make_facility("lettuce", "4A", "rooftop_reheat", seed=1)
    g_slow = oracle_policy(slow)(x)[0]
    assert g_slow[0] < g_small[0]
    assert g_slow[2] / g_slow[0] > g_large[2] / g_large[0]
    # the gains depend on the operating point (day vs night canopy, temperature)
    night = x.copy()
    night[0, 4] = 0.0
    night[0, 0] = 19.0
    assert not np.allclose(oracle_policy(large)(night), oracle_policy(large)(x))
