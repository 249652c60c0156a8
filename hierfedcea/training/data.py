"""Tensor helpers of local training: checked inputs, the SGD update, predictions, MSE."""

from __future__ import annotations

import weakref
from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from hierfedcea.errors import ConfigError

__all__ = ["ArrayLike", "as_matrix", "mse", "predict", "sgd_update"]

#: A 2-D float array (numpy or torch), e.g. scaled features (n, 7) or gains (n, 3).
ArrayLike = NDArray[np.floating] | torch.Tensor


#: Tensors already found finite (by id: a weak reference and the version counter at the
#: time). A facility's cached dataset is checked once, not on every round; any in-place
#: change bumps the version, and an entry dies with its tensor.
_FINITE: dict[int, tuple[weakref.ref[torch.Tensor], int]] = {}


def _known_finite(t: torch.Tensor) -> bool:
    entry = _FINITE.get(id(t))
    return entry is not None and entry[0]() is t and entry[1] == t._version


def _mark_finite(t: torch.Tensor) -> None:
    key = id(t)
    _FINITE[key] = (weakref.ref(t, lambda _: _FINITE.pop(key, None)), t._version)


def as_matrix(a: ArrayLike, dtype: torch.dtype, name: str) -> torch.Tensor:
    """``a`` as a 2-D tensor of ``dtype`` (no copy when possible); refuse NaN/Inf."""
    t = a if isinstance(a, torch.Tensor) else torch.from_numpy(np.asarray(a))
    if t.ndim != 2:
        raise ConfigError(f"{name} must be 2-D (n, features). Found shape {tuple(t.shape)}")
    if not _known_finite(t):
        if not bool(torch.isfinite(t).all()):
            raise ConfigError(f"{name} contains NaN or Inf")
        _mark_finite(t)
    return t.to(dtype)


@torch.no_grad()
def sgd_update(
    params: Sequence[nn.Parameter], grad: torch.Tensor, sizes: Sequence[int], lr: float
) -> None:
    """Theta <- theta - lr * grad for ``params`` in place; ``grad`` is their concatenation."""
    steps = [g.view(p.shape) for g, p in zip(torch.split(grad, list(sizes)), params, strict=True)]
    torch._foreach_add_(list(params), steps, alpha=-lr)


@torch.no_grad()
def predict(model: nn.Module, X: ArrayLike) -> NDArray[np.float32]:
    """Model outputs (scaled gains) for scaled features ``X`` (n, 7), float32 numpy."""
    dtype = next(model.parameters()).dtype
    out = model(as_matrix(X, dtype, "X"))
    return np.asarray(out.detach().cpu().numpy(), dtype=np.float32)


@torch.no_grad()
def mse(model: nn.Module, X: ArrayLike, Y: ArrayLike) -> float:
    """Mean squared error of ``model`` on ``(X, Y)`` (scaled gains), e.g. a validation loss."""
    dtype = next(model.parameters()).dtype
    y = as_matrix(Y, dtype, "Y")
    out = model(as_matrix(X, dtype, "X"))
    if out.shape != y.shape:
        raise ConfigError(f"model outputs {tuple(out.shape)} but Y is {tuple(y.shape)}")
    return float((out - y).square().mean())
