"""The numba and numpy drivers agree; runs are deterministic in their seed; bad input fails."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim.closed_loop import evaluate, simulate
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import FixedGainPolicy, MLPPolicy, ScaledPolicy, default_policy


def _mixed_policies(facs):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(0)
    oracle0 = oracle_policy(facs[0])
    return [
        oracle0,
        # small weights: gains that vary a little with the operating point, a stable loop
        MLPPolicy(
            rng.normal(0, 0.1, (3, 7)),
            rng.normal(0, 0.1, 3),
            rng.normal(0, 0.1, (3, 3)),
            rng.normal(0, 0.1, 3),
        ),
        default_policy(facs[2]),
        ScaledPolicy((lambda x: 0.8 * oracle_policy(facs[3])(x)), (1.0, 2.0, 0.5)),  # Python-side
        ScaledPolicy.uniform(oracle_policy(facs[4]), 0.7),
        default_policy(facs[5]),
        default_policy(facs[6]),
    ]


def test_numba_and_numpy_paths_agree_to_round_off() -> None:
    """Records, traces, ledger and end state: rtol 1e-9 (atol 1e-9 x the channel's scale).

    The numba kernel is compiled with fastmath and uses libm's exp where numpy uses its own
    SIMD exp, so results differ in the last bits (about 1e-10 relative here).  That holds for
    stable closed loops.  A chaotic one amplifies round-off like any floating-point simulation:
    an MLP with large random weights that makes humidifier and vents fight, or the oracle in
    a cold-climate greenhouse in winter (venting cold air first cools, lowering VPD, then
    dries, raising it: an inverse response that, with high gains and saturations, turns the
    loop chaotic) diverge after hours at the 1e-3 level.
    """
    fleet = make_fleet(30, "full", seed=0)
    # all five equipment profiles (two greenhouses) and every kind of policy; stable loops
    facs = [fleet[i] for i in (0, 7, 18, 26, 14, 13, 27)]
    pols = _mixed_policies(facs)
    kw = {"days": 0.25, "seed": 7, "trace_every_s": 60.0, "ledger": True}
    fast = simulate(facs, pols, backend="numba", **kw)
    ref = simulate(facs, pols, backend="numpy", **kw)
    for a, b in zip(fast.records, ref.records, strict=True):
        da, db = a.as_dict(), b.as_dict()
        for key, value in da.items():
            if isinstance(value, float):
                assert value == pytest.approx(db[key], rel=1e-9, abs=1e-12, nan_ok=True), key
            else:
                assert value == db[key], key
    assert fast.traces is not None
    assert ref.traces is not None
    assert fast.traces.data.shape == ref.traces.data.shape == (70, 360, len(fast.traces.names))
    scale = np.abs(ref.traces.data).max(axis=(0, 1))
    err = np.abs(fast.traces.data - ref.traces.data) / (scale + 1e-300)
    worst = np.unravel_index(np.argmax(err), err.shape)
    assert err.max() < 1e-9, (err.max(), ref.traces.names[worst[2]], worst)
    np.testing.assert_allclose(fast.ledger, ref.ledger, rtol=1e-9, atol=1e-3)
    np.testing.assert_allclose(fast.state, ref.state, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_tracing_only_observes(backend: str) -> None:
    """A traced run equals the untraced one exactly: metrics, end state, RNG, control actions.

    Trace intervals on and off the 60-s gain-update grid (10 s: every step; 70 s and 860 s,
    the dataset's period, fall between gain updates).  The control actions over time: the
    every-step trace (u, v, the four actuator outputs, gains, ...) subsampled equals the
    coarser traces, sample for sample.
    """
    fleet = make_fleet(30, "full", seed=0)
    facs = [fleet[i] for i in (0, 7, 18, 26, 14, 13, 27)]  # every kind of policy
    pols = _mixed_policies(facs)
    kw = {"days": 0.1, "seed": 5, "backend": backend, "ledger": True}
    plain = simulate(facs, pols, **kw)
    assert plain.traces is None
    every_step = None
    for every in (10.0, 70.0, 860.0):
        traced = simulate(facs, pols, trace_every_s=every, **kw)
        assert traced.traces is not None
        assert traced.traces.data.shape[1] == 864 // round(every / 10.0)
        if every_step is None:
            every_step = traced.traces.data  # every 10-s step: the control actions over time
        else:  # the same samples, whatever else was traced
            r = round(every / 10.0)
            np.testing.assert_array_equal(traced.traces.data, every_step[:, r - 1 :: r])
        for a, b in zip(traced.records, plain.records, strict=True):
            np.testing.assert_equal(a.as_dict(), b.as_dict())  # identical, NaN == NaN
        np.testing.assert_array_equal(traced.state, plain.state)
        np.testing.assert_array_equal(traced.ledger, plain.ledger)


def test_same_seed_same_metrics_other_seed_differs() -> None:
    facs = make_fleet(4, "full", seed=1)
    pols = [oracle_policy(f) for f in facs]
    a = evaluate(facs, pols, days=0.25, seed=3)
    b = evaluate(facs, pols, days=0.25, seed=3)
    c = evaluate(facs, pols, days=0.25, seed=4)
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_equal(ra.as_dict(), rb.as_dict())  # identical, NaN == NaN
    assert [r.rmse_vpd_kpa for r in a] != [r.rmse_vpd_kpa for r in c]
    # a record is a frozen dataclass with as_dict()
    with pytest.raises(dataclasses.FrozenInstanceError):
        a[0].rmse_vpd_kpa = 0.0  # type: ignore[misc]
    assert a[0].as_dict()["facility_id"] == facs[0].facility_id


def test_fractional_days_and_start_day() -> None:
    """A quarter day from day 180 is 360 one-minute samples of summer weather, and the
    oracle's RMSE is bounded by the same plant without control, on the same weather."""
    fac = make_fleet(1, "iid", seed=0)  # climate zone 4A: day 180 is summer, day 0 winter
    summer = simulate(fac, [oracle_policy(fac[0])], days=0.25, seed=0, start_day=180,
                      trace_every_s=60.0)  # fmt: skip
    rec = summer.records[0]
    # tracing at the gain-update period observes without perturbing
    plain = evaluate(fac, [oracle_policy(fac[0])], days=0.25, seed=0, start_day=180)[0]
    np.testing.assert_equal(rec.as_dict(), plain.as_dict())  # NaN == NaN
    assert rec.days == 0.25
    assert summer.traces is not None
    t_s = summer.traces.channel("t_s")
    assert t_s.shape == (fac[0].num_zones, 360)
    assert t_s[0, -1] == pytest.approx(0.25 * 86400.0)
    winter = simulate(fac, [oracle_policy(fac[0])], days=0.25, seed=0, start_day=0,
                      trace_every_s=60.0)  # fmt: skip
    assert winter.traces is not None
    t_out_summer = summer.traces.channel("t_out").mean()
    assert t_out_summer > winter.traces.channel("t_out").mean() + 10.0
    # RMSE^2 = std^2 + bias^2 of the same error samples
    assert rec.rmse_vpd_kpa**2 == pytest.approx(rec.std_vpd_kpa**2 + rec.bias_vpd_kpa**2)
    uncontrolled = evaluate(fac, [FixedGainPolicy(0.0, 0.0, 0.0)], days=0.25, seed=0,
                            start_day=180)[0]  # fmt: skip
    assert rec.rmse_vpd_kpa < 0.05 * uncontrolled.rmse_vpd_kpa
    assert rec.rmse_vpd_kpa < fac[0].crop_params.vpd_tol_kpa  # inside the crop's band
    assert rec.time_in_band_pct > 95.0
    assert rec.n_setpoint_steps >= 0


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"days": -1.0}, "days"),
        ({"days": 0.0}, "days"),
        ({"seed": -2}, "seed"),
        ({"backend": "gpu"}, "backend"),
        ({"gain_update_s": 15.0}, "gain_update_s"),
        ({"trace_every_s": 5.0}, "trace_every_s"),
    ],
)
def test_bad_simulation_arguments_name_the_value(kwargs: dict, match: str) -> None:  # type: ignore[type-arg]
    facs = make_fleet(1)
    args = {"days": 0.1, "seed": 0, **kwargs}
    with pytest.raises(ConfigError, match=match):
        simulate(facs, [FixedGainPolicy(1.0, 0.001, 0.0)], **args)


def test_policy_count_and_bad_policy_outputs_are_rejected() -> None:
    facs = make_fleet(2)
    with pytest.raises(ConfigError, match="one policy per facility"):
        evaluate(facs, [FixedGainPolicy(1.0, 0.0, 0.0)], days=0.1)
    with pytest.raises(ConfigError, match="F01"):
        evaluate(
            facs, [FixedGainPolicy(1.0, 0.0, 0.0), lambda x: np.full((len(x), 3), np.nan)], days=0.1
        )
    with pytest.raises(ConfigError, match="not callable"):
        evaluate(facs, [FixedGainPolicy(1.0, 0.0, 0.0), 3.0], days=0.1)  # type: ignore[list-item]


def test_kernel_cache_key_covers_every_module_the_kernel_is_built_from() -> None:
    """The on-disk numba cache is keyed on these modules' sources (see ``_jit``)."""
    import ast
    from pathlib import Path

    from hierfedcea.sim import _jit

    pkg = Path(_jit.__file__).parent
    # modules imported by kernel modules that hold no kernel code or constants
    outside = {"fleet", "crops", "equipment", "weather"}
    for name in _jit.KERNEL_MODULES:
        tree = ast.parse((pkg / f"{name}.py").read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(
                "hierfedcea.sim"
            ):
                mods = (
                    [node.module.split(".")[-1]]
                    if node.module != "hierfedcea.sim"
                    else [a.name for a in node.names]
                )
                for mod in mods:
                    assert mod in _jit.KERNEL_MODULES or mod in outside, (name, mod)
    digest = _jit.sources_digest()
    assert len(digest) == 64
