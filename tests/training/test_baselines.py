"""SCAFFOLD and Per-FedAvg local rounds against closed forms and reductions."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from hierfedcea.model import PIDMLP, state_arrays
from hierfedcea.strategies.scaffold import scaffold_update
from hierfedcea.tiers import Tier, TierMap
from hierfedcea.training import LocalTrainer
from hierfedcea.training.baselines import perfedavg_round, scaffold_round


def _data(n: int = 200, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 7, generator=g), torch.randn(n, 3, generator=g)


def _trainer(lr: float = 0.05) -> LocalTrainer:
    model = PIDMLP(torch.Generator().manual_seed(1))
    flat = TierMap.uniform([n for n, _ in model.named_parameters()], Tier.GLOBAL)
    return LocalTrainer(model, flat, batch_size=32, lr=lr, prox_mu=0.0)


def test_scaffold_with_zero_control_variates_is_plain_sgd():
    X, Y = _data()
    a, b = _trainer(), _trainer()
    x = state_arrays(a.model)
    zero = {n: np.zeros_like(v) for n, v in x.items()}
    scaffold_round(
        a, X, Y, x=x, c=zero, c_k=None, steps=5, generator=torch.Generator().manual_seed(7)
    )
    b.train(X, Y, steps=5, generator=torch.Generator().manual_seed(7), account_spend=False)
    for n, v in state_arrays(b.model).items():
        np.testing.assert_array_equal(state_arrays(a.model)[n], v)


def test_scaffold_corrects_each_step_and_updates_its_control_variate():
    X, Y = _data()
    lr, steps = 0.05, 4
    a, b = _trainer(lr), _trainer(lr)
    x = state_arrays(a.model)
    rng = np.random.default_rng(0)
    c = {n: rng.normal(size=v.shape).astype(np.float32) for n, v in x.items()}
    c_k = {n: rng.normal(size=v.shape).astype(np.float32) for n, v in x.items()}
    _, new_ck, delta = scaffold_round(
        a, X, Y, x=x, c=c, c_k=c_k, steps=steps, generator=torch.Generator().manual_seed(3)
    )
    # reference: the same plain steps with the correction -lr (c - c_k) after each one
    gen = torch.Generator().manual_seed(3)
    named = dict(b.model.named_parameters())
    for _ in range(steps):
        b.train(X, Y, steps=1, generator=gen, account_spend=False)
        with torch.no_grad():
            for n in x:
                named[n].sub_(torch.as_tensor(lr * (c[n].astype(np.float64) - c_k[n])).float())
    y = state_arrays(b.model)
    for n in x:
        np.testing.assert_allclose(state_arrays(a.model)[n], y[n], rtol=1e-6, atol=1e-7)
        expected = c_k[n] - c[n] + (x[n].astype(np.float64) - y[n]) / (steps * lr)
        np.testing.assert_allclose(new_ck[n], expected, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(delta[n], new_ck[n] - c_k[n], rtol=1e-5, atol=1e-6)


def test_scaffold_server_step_is_weighted_mean_and_scaled_control_update():
    rng = np.random.default_rng(1)
    x = {"w": rng.normal(size=(2, 3))}
    c = {"w": rng.normal(size=(2, 3))}
    ys = [{"w": rng.normal(size=(2, 3))} for _ in range(3)]
    dcs = [{"w": rng.normal(size=(2, 3))} for _ in range(3)]
    n = [10.0, 30.0, 60.0]
    new_x, new_c = scaffold_update(x, c, ys, dcs, n, num_total=6)
    np.testing.assert_allclose(new_x["w"], np.average([y["w"] for y in ys], axis=0, weights=n))
    mean_dc = np.average([d["w"] for d in dcs], axis=0, weights=n)
    np.testing.assert_allclose(new_c["w"], c["w"] + 0.5 * mean_dc)


class Scalar(nn.Module):
    """f(w) = mean (w x - y)^2 with x = 1: a quadratic a/2 (w - w*)^2 with a = 2."""

    def __init__(self, w0: float) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.tensor([w0], dtype=torch.float64))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x * self.w).reshape(-1, 1)


def test_perfedavg_first_order_meta_step_on_a_quadratic():
    w0, w_star, lr, steps = 3.0, 1.0, 0.1, 3
    model = Scalar(w0)
    trainer = LocalTrainer(
        model, TierMap.from_dict({"w": "global"}), batch_size=64, lr=lr, prox_mu=0.0
    )
    X = torch.ones(64, 1, dtype=torch.float64)
    Y = torch.full((64, 1), w_star, dtype=torch.float64)
    # batch size == n gives Poisson rate 1: every step sees all data, so gradients are exact
    perfedavg_round(trainer, X, Y, steps=steps, generator=torch.Generator().manual_seed(0))
    a, w = 2.0, w0
    for _ in range(steps):
        inner = w - lr * a * (w - w_star)
        w = w - lr * a * (inner - w_star)  # FO: gradient at the adapted point, applied at w
    assert float(model.w.detach()) == pytest.approx(w, rel=1e-12)
    # and it differs from plain SGD (w <- w - lr a (w - w*)), which a bug could silently be
    plain = w0
    for _ in range(steps):
        plain = plain - lr * a * (plain - w_star)
    assert abs(float(model.w.detach()) - plain) > 1e-3
