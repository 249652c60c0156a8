"""Tiered DP-SGD: per-example gradients, per-tier clipping and per-tier noise."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from opacus import GradSampleModule
from torch import nn

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.dpsgd import (
    CLIP_STABILIZER,
    PerSampleGradients,
    TieredDPSGD,
    mse_per_example,
)
from hierfedcea.privacy.noise import TorchRandom
from hierfedcea.tiers import TierMap
from tests.privacy._stats import assert_normal, assert_std

#: torch warns when a full backward hook fires for inputs without grad (GradSampleModule).
FULL_HOOK = pytest.mark.filterwarnings("ignore:Full backward hook:UserWarning")

TIERS3 = TierNoise(("global", "cluster", "local"), (0.5, 0.2, 0.05), (1.0, 2.0, 3.0))


def _data(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, 7, generator=g), torch.randn(n, 3, generator=g)


def _reference_per_example(model: nn.Module, names: list[str], x: torch.Tensor, y: torch.Tensor):
    """Per-example gradients by one autograd call per example (independent of Opacus)."""
    params = dict(model.named_parameters())
    rows = []
    for i in range(x.shape[0]):
        loss = mse_per_example(model(x[i : i + 1]), y[i : i + 1]).sum()
        grads = torch.autograd.grad(loss, [params[n] for n in names])
        rows.append(torch.cat([g.reshape(-1) for g in grads]))
    return torch.stack(rows)


@FULL_HOOK
def test_per_example_gradients_match_per_example_autograd_and_opacus() -> None:
    model = PIDMLP(torch.Generator().manual_seed(0))
    dp = TieredDPSGD(model, PAPER_TIER_MAP, TIERS3)
    assert dp.per_sample.lean
    assert dp.dim == 36
    x, y = _data(32)
    grads, losses = dp.per_sample(x, y, mse_per_example)
    ref = _reference_per_example(model, dp.names, x, y)
    torch.testing.assert_close(grads, ref, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(losses, mse_per_example(model(x), y).detach())
    # Opacus's own GradSampleModule on a copy of the model
    twin = PIDMLP()
    twin.load_state_dict(model.state_dict())
    gsm = GradSampleModule(twin, loss_reduction="sum")
    mse_per_example(gsm(x), y).sum().backward()
    named = dict(twin.named_parameters())
    opacus = torch.cat([named[n].grad_sample.reshape(32, -1) for n in dp.names], dim=1)
    torch.testing.assert_close(grads, opacus, rtol=1e-5, atol=1e-7)


class _Scaled(nn.Module):
    """A layer Opacus has no grad sampler for (a raw parameter): exercises the fallback."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(7, 3)
        self.scale = nn.Parameter(torch.tensor([0.5, 1.5, -1.0]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.lin(x) * self.scale


@FULL_HOOK
def test_fallback_to_grad_sample_module_for_unsupported_layers() -> None:
    torch.manual_seed(0)
    model = _Scaled()
    tmap = TierMap.from_groups({"global": ["lin.weight", "lin.bias"], "cluster": ["scale"]})
    dp = TieredDPSGD(model, tmap, TierNoise(("global", "cluster"), (1.0, 1.0), (1.0, 1.0)))
    assert not dp.per_sample.lean
    x, y = _data(16, seed=1)
    grads, _ = dp.per_sample(x, y, mse_per_example)
    torch.testing.assert_close(grads, _reference_per_example(model, dp.names, x, y))


def test_models_with_buffers_are_refused() -> None:
    model = nn.Sequential(nn.Linear(7, 3), nn.BatchNorm1d(3))
    tmap = TierMap.uniform([n for n, _ in model.named_parameters()])
    with pytest.raises(ConfigError, match="BatchNorm"):
        PerSampleGradients(model, list(model.parameters()))
    with pytest.raises(ConfigError):
        TieredDPSGD(model, tmap, TierNoise(("global",), (1.0,), (1.0,)))


class _NoNoise:
    """A RandomSource whose Gaussian draws are 0: privatize's output is then its clipped sum."""

    secure = False

    def uniform(self, n: int) -> torch.Tensor:
        return torch.rand(n, dtype=torch.float64)

    def normal(self, n: int) -> torch.Tensor:
        return torch.zeros(n)


def test_privatize_output_norms_per_tier_are_at_most_c_t() -> None:
    """The real output of ``privatize`` (noise term 0): each example's tier t moves <= C_t."""
    model = PIDMLP(torch.Generator().manual_seed(2))
    dp = TieredDPSGD(model, PAPER_TIER_MAP, TIERS3)
    x, y = _data(256, seed=2)
    x = x * 5.0  # large gradients: most examples are clipped in every tier
    grads, _ = dp.per_sample(x, y, mse_per_example)
    source = _NoNoise()
    outputs = torch.stack([dp.privatize(grads[i : i + 1], source, 1.0) for i in range(len(x))])
    batch = dp.privatize(grads, source, 64.0)
    for g, tier in enumerate(TIERS3.tiers):
        cols = dp.coord_group == g
        c = TIERS3.clip_norm(tier)
        before = grads[:, cols].norm(dim=1)
        after = outputs[:, cols].norm(dim=1)
        assert bool((after <= c).all()), (tier, float(after.max()), c)
        assert bool((before > c).any())  # the test exercises clipping
        small = before <= c
        # examples under the bound are untouched up to Opacus's 1e-6 stabiliser
        torch.testing.assert_close(
            after[small], before[small], rtol=2 * CLIP_STABILIZER / c, atol=0
        )
        # a clipped example keeps its direction: its output is a positive multiple of it
        cos = (outputs[:, cols] * grads[:, cols]).sum(dim=1) / (after * before)
        torch.testing.assert_close(cos, torch.ones_like(cos), rtol=1e-5, atol=0)
        # a batch's tier moves by at most |b| C_t / B (its output is the sum / B)
        assert float(batch[cols].norm()) <= len(x) * c / 64.0
        torch.testing.assert_close(batch[cols], outputs[:, cols].sum(dim=0) / 64.0)


def test_zero_noise_and_unreachable_clip_give_the_plain_gradient() -> None:
    model = PIDMLP(torch.Generator().manual_seed(3)).double()
    noise = TierNoise(("global", "cluster", "local"), (1e9, 1e9, 1e9), (0.0, 0.0, 0.0))
    dp = TieredDPSGD(model, PAPER_TIER_MAP, noise)
    x, y = (t.double() for t in _data(40, seed=3))
    private, _ = dp.gradient(x, y, TorchRandom(torch.Generator()), 64.0)
    loss = mse_per_example(model(x), y).sum() / 64.0
    plain = torch.autograd.grad(loss, dp.params)
    torch.testing.assert_close(
        private, torch.cat([g.reshape(-1) for g in plain]), rtol=1e-12, atol=1e-15
    )


def test_noise_std_per_tier_matches_z_t_c_t_over_b() -> None:
    model = PIDMLP()
    dp = TieredDPSGD(model, PAPER_TIER_MAP, TIERS3)
    source = TorchRandom(torch.Generator().manual_seed(4))
    b = 64.0
    zero = torch.zeros(0, dp.dim)
    draws = torch.stack([dp.privatize(zero, source, b) for _ in range(3000)]).numpy()
    for g, tier in enumerate(TIERS3.tiers):
        cols = (dp.coord_group == g).numpy()
        sigma = TIERS3.noise_multiplier(tier) * TIERS3.clip_norm(tier) / b
        assert_std(draws[:, cols], sigma)
        assert_normal(draws[:, cols], sigma)


def test_empty_batch_gives_pure_noise() -> None:
    model = PIDMLP()
    dp = TieredDPSGD(model, PAPER_TIER_MAP, TIERS3)
    x, y = _data(0)
    grad, losses = dp.gradient(x, y, TorchRandom(torch.Generator().manual_seed(0)), 64.0)
    assert grad.shape == (36,)
    assert losses.shape == (0,)
    assert bool(torch.isfinite(grad).all())
    assert float(grad.abs().sum()) > 0


def test_only_noised_tiers_are_columns() -> None:
    model = PIDMLP()
    noise = TierNoise(("global", "cluster"), (1.0, 1.0), (1.0, 1.0))
    dp = TieredDPSGD(model, PAPER_TIER_MAP, noise)
    assert dp.dim == 35
    assert "out_d.bias" not in dp.names
    assert np.bincount(dp.coord_group.numpy()).tolist() == [18, 17]
