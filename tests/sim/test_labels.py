"""Oracle labels: the compiled root finder against the array reference and a root check."""

from __future__ import annotations

import functools

import numpy as np
import pytest

import hierfedcea.sim.dataset as dataset_module
from hierfedcea.errors import ConfigError
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import simulate
from hierfedcea.sim.dataset import make_dataset
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.labels import consistent_integrator, oracle_labels
from hierfedcea.sim.oracle import OraclePolicy, oracle_policy
from hierfedcea.sim.policies import ScaledPolicy, default_policy

FLEET = make_fleet(30, "full", seed=0)
#: herbs 2B fan-coil, tomato 6A integrated, cannabis flower 3A rooftop, cannabis flower 8
#: greenhouse (vent humidity removal), lettuce 5B mini-split: every equipment profile.
FACILITIES = (0, 6, 7, 11, 15)
#: Integral actions at the edges: zero, tiny of either sign, saturating, far past saturation.
EDGE_LOADS = (0.0, 1e-12, -1e-9, 1e-3, -0.5, 0.95, 1.0, 5.0, -5.0, 50.0)


def _oracle(index: int, mode: str) -> OraclePolicy | ScaledPolicy:
    """The SIMC oracle (``"simc"``) or a tuned-like chain of two scalings (``"tuned"``)."""
    base = oracle_policy(FLEET[index])
    if mode == "simc":
        return base
    return ScaledPolicy(ScaledPolicy(base, (1.2, 0.9, 1.1)), (1.0, 1.3, 0.8))


@functools.cache
def _states(index: int) -> tuple[np.ndarray, np.ndarray]:
    """True operating points and integral actions of a traced winter and summer half-day,
    then edge rows: each load of :data:`EDGE_LOADS` at a day and a night state, and
    relative humidity outside [0, 100] % (clipped by the rule)."""
    xs, loads = [], []
    for day in (10, 190):
        res = simulate([FLEET[index]], [default_policy(FLEET[index])], days=0.5, seed=index,
                       start_day=day, trace_every_s=860.0)  # fmt: skip
        d = res.traces.data.reshape(-1, L.N_TRACE)
        xs.append(d[:, L.T_XT0 : L.T_XT6 + 1])
        loads.append(d[:, L.T_KI] * d[:, L.T_XT6])
    x = np.concatenate(xs)
    lit, dark = x[np.argmax(x[:, 4])], x[np.argmin(x[:, 4])]
    edge = np.array([row for row in (lit, dark) for _ in EDGE_LOADS])
    wet, dry = lit.copy(), dark.copy()
    wet[1], dry[1] = 104.0, -3.0
    x = np.concatenate([x, edge, [wet, dry]])
    a = np.concatenate([*loads, np.tile(EDGE_LOADS, 2), [0.4, -0.4]])
    return x, a


@pytest.mark.parametrize("mode", ["simc", "tuned"])
@pytest.mark.parametrize("index", FACILITIES)
def test_compiled_labels_equal_the_array_reference(index: int, mode: str) -> None:
    oracle = _oracle(index, mode)
    x, a = _states(index)
    y, ref = oracle_labels(oracle, x, a), oracle_labels(oracle, x, a, backend="numpy")
    assert np.all(np.isfinite(y))
    assert np.all(y > 0)
    # the same steps in the same arithmetic: equal to float64 round-off (measured: bit-equal)
    np.testing.assert_allclose(y, ref, rtol=1e-12, atol=0)
    np.testing.assert_allclose(
        consistent_integrator(oracle, x, a),
        consistent_integrator(oracle, x, a, backend="numpy"),
        rtol=1e-12,
        atol=1e-300,
    )


@pytest.mark.parametrize("index", FACILITIES)
def test_the_integrator_is_a_root_and_the_label_the_rule_there(index: int) -> None:
    """Independent check with the array SIMC rule: ``|I Ki(I) - a| <= 1e-5 |a|``."""
    oracle = _oracle(index, "tuned")
    x, a = _states(index)
    integ = consistent_integrator(oracle, x, a)
    at_root = x.copy()
    at_root[:, 6] = integ
    gains = oracle(at_root)
    np.testing.assert_array_less(np.abs(integ * gains[:, 1] - a), 1e-5 * np.abs(a) + 1e-15)
    assert np.all(np.sign(integ) == np.sign(a))
    np.testing.assert_allclose(oracle_labels(oracle, x, a), gains, rtol=1e-12, atol=0)
    # and the rule's blend has settled: a 1e-4 relative step of I moves no label by > 1e-3
    nudged = at_root.copy()
    nudged[:, 6] *= 1.0 + 1e-4
    np.testing.assert_allclose(oracle(nudged), gains, rtol=1e-3)


@pytest.mark.parametrize("iterations", [0, 5])
def test_the_bisection_budget_is_honoured_on_both_backends(iterations: int) -> None:
    oracle = _oracle(11, "tuned")
    x, a = _states(11)
    np.testing.assert_allclose(
        consistent_integrator(oracle, x, a, iterations),
        consistent_integrator(oracle, x, a, iterations, backend="numpy"),
        rtol=1e-12,
        atol=1e-300,
    )


def test_make_dataset_labels_equal_the_reference_backends(monkeypatch) -> None:
    fac = FLEET[7]
    oracle = _oracle(7, "tuned")
    kw = {"days": 0.25, "seed": 3, "start_day": 40, "labels": "tuned", "oracle": oracle}
    new = make_dataset(fac, **kw)
    monkeypatch.setattr(
        dataset_module, "oracle_labels", functools.partial(oracle_labels, backend="numpy")
    )
    ref = make_dataset(fac, **kw)
    np.testing.assert_array_equal(new.X, ref.X)
    np.testing.assert_allclose(new.Y, ref.Y, rtol=2e-7, atol=0)  # float32: at most one ulp


def test_bad_backends_and_policies_are_config_errors() -> None:
    x, a = _states(0)
    with pytest.raises(ConfigError, match="backend"):
        oracle_labels(_oracle(0, "simc"), x, a, backend="cuda")
    with pytest.raises(ConfigError, match="SIMC oracle"):
        oracle_labels(default_policy(FLEET[0]), x, a)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="finite"):
        consistent_integrator(_oracle(0, "simc"), x, np.full(a.size, np.nan))
