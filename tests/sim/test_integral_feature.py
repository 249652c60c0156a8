"""The integral-action feature: the kernel's MLP on Ki I, its scaling, its invariance."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hierfedcea.model import PIDMLP, paper_view
from hierfedcea.sim import features as F  # noqa: N812
from hierfedcea.sim import layout as L  # noqa: N812
from hierfedcea.sim.closed_loop import simulate
from hierfedcea.sim.dataset import make_dataset
from hierfedcea.sim.fleet import make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import MLPPolicy, ScaledPolicy, default_policy

FLEET = make_fleet(30, "full", seed=0)


def _model(seed: int) -> PIDMLP:
    model = PIDMLP(generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        for prm in model.parameters():
            prm.add_(0.3 * torch.randn(prm.shape, generator=torch.Generator().manual_seed(seed)))
    return model


def test_an_integral_action_policy_equals_the_torch_model_on_its_own_scaling() -> None:
    """Folding the feature's scaling into W1, b1 changes nothing the model computes."""
    model = _model(3)
    policy = MLPPolicy.from_paper_view(paper_view(model), "integral-action")
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(15, 30, 50), rng.uniform(40, 90, 50), rng.uniform(14, 30, 50),
                         rng.uniform(400, 1300, 50), rng.uniform(0, 1000, 50),
                         rng.normal(0, 0.1, 50), rng.uniform(-1, 1, 50)])  # fmt: skip
    with torch.no_grad():
        scaled = model.double()(torch.as_tensor(F.scale_features(x, "integral-action"))).numpy()
    np.testing.assert_allclose(policy(x), F.unscale_gains(scaled), rtol=1e-10, atol=1e-10)
    w1, b1 = F.kernel_first_layer(policy.W1, policy.b1, "paper")
    np.testing.assert_array_equal(w1, policy.W1)
    np.testing.assert_array_equal(b1, policy.b1)


def test_in_the_kernel_the_model_sees_the_integral_action_it_was_given() -> None:
    """Closed loop: gains applied = the policy at the recorded features with Ki I as x6.

    And the numba kernel agrees with the numpy reference path.
    """
    fac = FLEET[7]
    policy = MLPPolicy.from_paper_view(paper_view(_model(4)), "integral-action")
    kw = {"days": 0.05, "seed": 2, "start_day": 40, "gain_update_s": 10.0, "trace_every_s": 10.0}
    res = simulate([fac], [policy], **kw)
    ref = simulate([fac], [policy], backend="numpy", **kw)
    np.testing.assert_allclose(res.state, ref.state, rtol=1e-9, atol=1e-9)
    d = res.traces.data[:, :-1]  # the gains of sample k+1 come from the features of sample k
    nxt = res.traces.data[:, 1:]
    x = d[..., L.T_X0 : L.T_X6 + 1].reshape(-1, 7).copy()
    x[:, 6] = (d[..., L.T_KI] * d[..., L.T_X6]).ravel()
    want = np.clip(policy(x), 0.0, F.GAIN_MAX)
    got = nxt[..., [L.T_KP, L.T_KI, L.T_KD]].reshape(-1, 3)
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_the_integral_action_does_not_depend_on_the_logging_controller() -> None:
    """Same facilities and weather, three loggers: Ki I stays put, the integrator does not.

    Measured (docs/simulator.md): median |Ki I| within 0.77-1.1x of the oracle's under other
    controllers, the integrator I 0.23-14x.
    """
    facs = [FLEET[i] for i in (3, 7, 16)]
    loggers = {
        "default": [default_policy(f) for f in facs],
        "oracle": [oracle_policy(f) for f in facs],
        "ki3": [ScaledPolicy(oracle_policy(f), (1.0, 3.0, 1.0)) for f in facs],
    }
    medians: dict[str, dict[str, np.ndarray]] = {}
    for name, pols in loggers.items():
        per = {"ia": [], "i": []}
        for f, p in zip(facs, pols, strict=True):
            paper = make_dataset(f, days=1.0, seed=5, start_day=100, policy=p)
            ia = make_dataset(f, days=1.0, seed=5, start_day=100, policy=p,
                              features="integral-action")  # fmt: skip
            np.testing.assert_array_equal(paper.X[:, :6], ia.X[:, :6])
            per["ia"].append(np.median(np.abs(ia.X[:, 6])))
            per["i"].append(np.median(np.abs(paper.X[:, 6])))
        medians[name] = {k: np.array(v) for k, v in per.items()}
    for name in ("default", "ki3"):
        ratio_ia = medians[name]["ia"] / medians["oracle"]["ia"]
        ratio_i = medians[name]["i"] / medians["oracle"]["i"]
        assert np.all((ratio_ia > 0.75) & (ratio_ia < 1.33)), (name, ratio_ia)
        assert np.all((ratio_i < 0.5) | (ratio_i > 2.0)), (name, ratio_i)
