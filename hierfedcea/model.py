"""The 7-3-3 PID auto-tuning MLP of the paper, eq. (1), built so each tier is whole tensors.

Paper, eq. (1)::

    h = sigmoid(W1 x + b1),   [Kp, Ki, Kd]^T = W2 h + b2

with ``W1`` (3, 7), ``b1`` (3,), ``W2`` (3, 3), ``b2`` (3,): 36 parameters.  The paper's
tiers cut through ``W1`` (columns 0:5 vs 5:7) and ``b2`` (entries 0:2 vs 2), so the module
is assembled from stock :class:`torch.nn.Linear` pieces whose parameters are whole tiers
(Opacus computes exact per-sample gradients of stock ``Linear``):

========================  =====================  =====  =======
module parameter          paper view             count  tier
========================  =====================  =====  =======
``phys.weight`` (3, 5)    ``W1[:, 0:5]``         15     global
``phys.bias`` (3,)        ``b1``                 3      global
``err.weight`` (3, 2)     ``W1[:, 5:7]``         6      cluster
``out_pi.weight`` (2, 3)  ``W2[0:2, :]``         6      cluster
``out_pi.bias`` (2,)      ``b2[0:2]``            2      cluster
``out_d.weight`` (1, 3)   ``W2[2, :]``           3      cluster
``out_d.bias`` (1,)       ``b2[2]``              1      local
========================  =====================  =====  =======

Global 18, cluster 17, local 1.  Inputs are the *scaled* features and outputs the *scaled*
gains defined in :mod:`hierfedcea.sim.features` (fixed affine maps, documented there);
:func:`to_policy` wraps a model as a closed-loop policy in physical units.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from hierfedcea.errors import TierMapError
from hierfedcea.tiers import Tier, TierMap

__all__ = [
    "NUM_FEATURES",
    "NUM_GAINS",
    "NUM_HIDDEN",
    "PAPER_TIER_MAP",
    "PIDMLP",
    "load_arrays",
    "load_paper_view",
    "paper_view",
    "state_arrays",
]

NUM_FEATURES = 7
NUM_HIDDEN = 3
NUM_GAINS = 3
_NUM_ENV = 5  # T_air, RH, T_leaf, CO2, PPFD; the last two features are the VPD error signals

#: The paper's tier map (section IV-A): 18 global, 17 cluster, 1 local.
PAPER_TIER_MAP = TierMap.from_groups(
    {
        Tier.GLOBAL: ["phys.weight", "phys.bias"],
        Tier.CLUSTER: ["err.weight", "out_pi.weight", "out_pi.bias", "out_d.weight"],
        Tier.LOCAL: ["out_d.bias"],
    }
)


class PIDMLP(nn.Module):
    """7-3-3 sigmoid MLP mapping scaled features to scaled PID gains.

    Parameters
    ----------
    generator : torch.Generator, optional
        Source of the initial weights (default: a generator seeded with 0, so an unseeded
        model is still deterministic and torch's global RNG is never touched); PyTorch's
        default ``Linear`` init,
        U(-1/sqrt(fan_in), 1/sqrt(fan_in)) with fan_in 7 for the hidden layer and 3 for
        the output layer, as for an unsplit ``Linear(7, 3)`` / ``Linear(3, 3)``).  The local
        tier (``out_d.bias``) starts at 0, as in the paper's cold-start protocol.
    """

    def __init__(self, generator: torch.Generator | None = None) -> None:
        super().__init__()
        # built on the meta device, then materialised: no draw from torch's global RNG (the
        # weights come from ``generator``) and no wasted default initialisation
        self.phys = nn.Linear(_NUM_ENV, NUM_HIDDEN, device="meta")
        self.err = nn.Linear(NUM_FEATURES - _NUM_ENV, NUM_HIDDEN, bias=False, device="meta")
        self.out_pi = nn.Linear(NUM_HIDDEN, 2, device="meta")
        self.out_d = nn.Linear(NUM_HIDDEN, 1, device="meta")
        self.to_empty(device="cpu")
        self._init(generator)

    @torch.no_grad()
    def _init(self, generator: torch.Generator | None) -> None:
        generator = generator if generator is not None else torch.Generator().manual_seed(0)
        hidden = 1.0 / np.sqrt(NUM_FEATURES)
        out = 1.0 / np.sqrt(NUM_HIDDEN)
        targets = (
            (self.phys.weight, hidden),
            (self.phys.bias, hidden),
            (self.err.weight, hidden),
            (self.out_pi.weight, out),
            (self.out_pi.bias, out),
            (self.out_d.weight, out),
        )
        draws = torch.rand(sum(p.numel() for p, _ in targets), generator=generator) * 2.0 - 1.0
        offset = 0
        for p, bound in targets:
            p.copy_(draws[offset : offset + p.numel()].view(p.shape) * bound)
            offset += p.numel()
        self.out_d.bias.zero_()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Map scaled features ``x`` (n, 7) to scaled gains (n, 3) = [Kp, Ki, Kd]."""
        h = torch.sigmoid(self.phys(x[:, :_NUM_ENV]) + self.err(x[:, _NUM_ENV:]))
        return torch.cat([self.out_pi(h), self.out_d(h)], dim=1)


def state_arrays(model: nn.Module) -> dict[str, NDArray[np.float32]]:
    """Copy every named parameter of ``model`` to a float32 numpy array."""
    return {
        name: p.detach().cpu().numpy().astype(np.float32, copy=True)
        for name, p in model.named_parameters()
    }


@torch.no_grad()
def load_arrays(model: nn.Module, arrays: Mapping[str, NDArray[np.generic]]) -> None:
    """Copy ``arrays`` into the same-named parameters of ``model`` (a subset is allowed).

    Raises
    ------
    TierMapError
        If a name is not a parameter of ``model`` or a shape differs.
    """
    params = dict(model.named_parameters())
    for name, value in arrays.items():
        if name not in params:
            raise TierMapError(f"{name!r} is not a parameter of {type(model).__name__}")
        tensor = torch.as_tensor(np.array(value, copy=True), dtype=params[name].dtype)
        if tensor.shape != params[name].shape:
            raise TierMapError(
                f"parameter {name!r} has shape {tuple(params[name].shape)}, "
                f"got {tuple(tensor.shape)}"
            )
        params[name].copy_(tensor)


def paper_view(model: PIDMLP | Mapping[str, NDArray[np.generic]]) -> dict[str, NDArray[np.float64]]:
    """Return the paper's ``W1`` (3, 7), ``b1`` (3,), ``W2`` (3, 3), ``b2`` (3,).

    Parameters
    ----------
    model : PIDMLP or mapping of str to ndarray
        The model, or its parameters by name (as :func:`state_arrays` gives them).
    """
    arrays = state_arrays(model) if isinstance(model, nn.Module) else model
    a = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
    return {
        "W1": np.concatenate([a["phys.weight"], a["err.weight"]], axis=1),
        "b1": a["phys.bias"],
        "W2": np.concatenate([a["out_pi.weight"], a["out_d.weight"]], axis=0),
        "b2": np.concatenate([a["out_pi.bias"], a["out_d.bias"]]),
    }


def load_paper_view(
    model: PIDMLP,
    W1: NDArray[np.floating],
    b1: NDArray[np.floating],
    W2: NDArray[np.floating],
    b2: NDArray[np.floating],
) -> None:
    """Inverse of :func:`paper_view`: write the paper's matrices into ``model``."""
    W1, b1, W2, b2 = (np.asarray(m, dtype=np.float64) for m in (W1, b1, W2, b2))
    expected = {"W1": (3, 7), "b1": (3,), "W2": (3, 3), "b2": (3,)}
    for key, arr in zip(expected, (W1, b1, W2, b2), strict=True):
        if arr.shape != expected[key]:
            raise TierMapError(f"{key} must have shape {expected[key]}, got {arr.shape}")
    load_arrays(
        model,
        {
            "phys.weight": W1[:, :_NUM_ENV],
            "phys.bias": b1,
            "err.weight": W1[:, _NUM_ENV:],
            "out_pi.weight": W2[:2],
            "out_pi.bias": b2[:2],
            "out_d.weight": W2[2:],
            "out_d.bias": b2[2:],
        },
    )
