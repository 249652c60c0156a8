"""Facility-level DP: update clipping to C_t and noise N(0, z_t^2 C_t^2 I) per tier."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.facility import privatize_update
from hierfedcea.privacy.noise import TorchRandom
from tests.privacy._stats import assert_normal, assert_std


def _params(seed: int, scale: float = 1.0) -> dict[str, torch.Tensor]:
    model = PIDMLP(torch.Generator().manual_seed(seed))
    return {n: p.detach() * scale for n, p in model.named_parameters()}


def _tier_vector(params: dict[str, torch.Tensor], tier: str) -> torch.Tensor:
    return torch.cat([params[n].reshape(-1) for n in PAPER_TIER_MAP.names(tier)])


def test_update_is_clipped_to_c_t_without_noise() -> None:
    ref = _params(0)
    trained = _params(1, scale=3.0)  # a large update
    noise = TierNoise(("global", "cluster"), (0.5, 0.1), (0.0, 0.0))
    out = privatize_update(
        trained, ref, tier_map=PAPER_TIER_MAP, noise=noise, source=TorchRandom(torch.Generator())
    )
    assert set(out.params) == set(PAPER_TIER_MAP.names("global")) | set(
        PAPER_TIER_MAP.names("cluster")
    )
    for tier, c in (("global", 0.5), ("cluster", 0.1)):
        delta = _tier_vector(trained, tier) - _tier_vector(ref, tier)
        released = _tier_vector(out.params, tier) - _tier_vector(ref, tier)
        assert out.clipped[tier]
        assert out.update_norms[tier] == pytest.approx(float(delta.norm()))
        assert float(released.norm()) == pytest.approx(c, rel=1e-5)
        # the direction is kept
        torch.testing.assert_close(released / released.norm(), delta / delta.norm())
    # inputs untouched
    torch.testing.assert_close(trained["phys.weight"], _params(1, scale=3.0)["phys.weight"])


def test_small_update_passes_unchanged() -> None:
    ref = _params(0)
    trained = {n: p + 1e-3 for n, p in ref.items()}
    noise = TierNoise(("global",), (1.0,), (0.0,))
    out = privatize_update(
        trained, ref, tier_map=PAPER_TIER_MAP, noise=noise, source=TorchRandom(torch.Generator())
    )
    assert not out.clipped["global"]
    for name in PAPER_TIER_MAP.names("global"):
        torch.testing.assert_close(out.params[name], trained[name])


def test_noise_std_is_z_t_c_t() -> None:
    ref = _params(0)
    noise = TierNoise(("global", "cluster"), (0.5, 2.0), (3.0, 0.7))
    source = TorchRandom(torch.Generator().manual_seed(5))
    draws: dict[str, list[np.ndarray]] = {"global": [], "cluster": []}
    for _ in range(2000):
        out = privatize_update(ref, ref, tier_map=PAPER_TIER_MAP, noise=noise, source=source)
        for tier in draws:
            draws[tier].append((_tier_vector(out.params, tier) - _tier_vector(ref, tier)).numpy())
    for tier in draws:
        sigma = noise.noise_multiplier(tier) * noise.clip_norm(tier)
        assert_std(np.stack(draws[tier]), sigma)
        assert_normal(np.stack(draws[tier]), sigma)


def test_reference_may_be_numpy_and_bad_shapes_are_refused() -> None:
    ref = {n: v.numpy() for n, v in _params(0).items()}
    trained = _params(0)
    noise = TierNoise(("cluster",), (1.0,), (0.0,))
    source = TorchRandom(torch.Generator())
    out = privatize_update(trained, ref, tier_map=PAPER_TIER_MAP, noise=noise, source=source)
    torch.testing.assert_close(out.params["err.weight"], trained["err.weight"])
    bad = dict(ref, **{"err.weight": np.zeros((2, 3), dtype=np.float32)})
    with pytest.raises(ConfigError, match=re.escape("err.weight")):
        privatize_update(trained, bad, tier_map=PAPER_TIER_MAP, noise=noise, source=source)
    missing = {k: v for k, v in ref.items() if k != "out_pi.bias"}
    with pytest.raises(ConfigError, match=re.escape("out_pi.bias")):
        privatize_update(trained, missing, tier_map=PAPER_TIER_MAP, noise=noise, source=source)
