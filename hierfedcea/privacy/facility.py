"""Facility-level DP: clip each tier's round update and add Gaussian noise (Algorithm 1, l. 11-12).

For every released tier t with received parameters theta_t^(r) and locally trained
theta_t, the facility sends::

    theta_t^(r) + Delta_t * min(1, C_t / ||Delta_t||) + N(0, z_t^2 C_t^2 I),
    Delta_t = theta_t - theta_t^(r)

(the paper sends the noised delta; the record contract of this project carries parameters,
and the server subtracts what it sent, so both carry the same information).

Privacy unit: one facility.  Replacing a facility's data by none (its update by zero)
moves each tier's clipped update by at most C_t, so one round is a Gaussian mechanism of
multiplier z_t per tier and z_joint = (sum_t z_t^-2)^-1/2 jointly, composed over the rounds
the facility takes part in (:mod:`hierfedcea.privacy.accounting`).  Whatever the facility
computes from its own data before clipping (local steps, its local tier, the proximal
term) is inside the mechanism and covered.  For an adversary who may swap a facility's
data for *other* data (replace-one), the shift is up to 2 C_t: halve every z.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.noise import RandomSource
from hierfedcea.tiers import TierMap

__all__ = [
    "FacilityRelease",
    "privatize_update",
]


@dataclass(frozen=True)
class FacilityRelease:
    """What a facility releases for one round under facility-level DP.

    Parameters
    ----------
    params : dict of str to torch.Tensor
        The released parameters of the noised tiers (reference + clipped update + noise).
    update_norms : dict of str to float
        L2 norm of each tier's update before clipping (local diagnostics; not private).
    clipped : dict of str to bool
        Whether each tier's update was scaled down.
    """

    params: dict[str, torch.Tensor]
    update_norms: dict[str, float]
    clipped: dict[str, bool]


def _as_tensor(value: torch.Tensor | np.ndarray, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(np.asarray(value) if not isinstance(value, torch.Tensor) else value).to(
        like.dtype
    )


@torch.no_grad()
def privatize_update(
    trained: Mapping[str, torch.Tensor],
    reference: Mapping[str, torch.Tensor | np.ndarray],
    *,
    tier_map: TierMap,
    noise: TierNoise,
    source: RandomSource,
) -> FacilityRelease:
    """Clip each noised tier's update to C_t (L2) and add N(0, z_t^2 C_t^2 I).

    Parameters
    ----------
    trained : mapping of str to torch.Tensor
        The facility's parameters after local training (at least the noised tiers).
    reference : mapping of str to tensor or array
        The parameters it received this round (same names and shapes).
    tier_map : TierMap
        Parameter name -> tier.
    noise : TierNoise
        Tiers to release, their C_t and z_t.
    source : RandomSource
        Noise source (seeded or CSPRNG).

    Returns
    -------
    FacilityRelease
        New tensors; the inputs are not modified.
    """
    params: dict[str, torch.Tensor] = {}
    norms: dict[str, float] = {}
    clipped: dict[str, bool] = {}
    for tier, clip, z in zip(noise.tiers, noise.clip_norms, noise.noise_multipliers, strict=True):
        names = tier_map.names(tier)
        missing = [n for n in names if n not in trained or n not in reference]
        if missing:
            raise ConfigError(f"tier {tier!r} parameters missing from the update: {missing}")
        refs = [_as_tensor(reference[n], trained[n]) for n in names]
        for name, r in zip(names, refs, strict=True):
            if r.shape != trained[name].shape:
                raise ConfigError(
                    f"reference {name!r} has shape {tuple(r.shape)}, "
                    f"expected {tuple(trained[name].shape)}"
                )
        delta = torch.cat(
            [(trained[n].detach() - r).reshape(-1) for n, r in zip(names, refs, strict=True)]
        )
        norm = float(torch.linalg.vector_norm(delta))
        factor = min(1.0, clip / norm) if norm > 0 else 1.0
        released = delta * factor
        if z > 0:
            released = released + source.normal(delta.numel()).to(delta.dtype) * (z * clip)
        offset = 0
        for name, r in zip(names, refs, strict=True):
            k = r.numel()
            params[name] = r + released[offset : offset + k].reshape(r.shape)
            offset += k
        norms[tier] = norm
        clipped[tier] = factor < 1.0
    return FacilityRelease(params, norms, clipped)
