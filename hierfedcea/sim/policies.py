"""Policies: callables ``policy(X (n, 7)) -> gains (n, 3)`` in physical units.

Any callable with that signature works in :func:`hierfedcea.sim.evaluate` (it is called once
per facility at each gain update).  The classes here are also recognised by the evaluator
and computed inside the compiled kernel, so they cost nothing per step:

* :class:`FixedGainPolicy` - constant gains (the incumbent / commissioning controllers);
* :class:`MLPPolicy` - the paper's eq. (1) 7-3-3 MLP on scaled features, gains unscaled
  (feature 6 the integrator, or the integral action ``Ki I`` in ``"integral-action"`` mode);
* :class:`~hierfedcea.sim.oracle.OraclePolicy` - SIMC target gains (:func:`oracle_policy`);
* :class:`ScaledPolicy` - any of these with its gains multiplied by constant factors.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Callable, Mapping
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim.control import mlp_gains
from hierfedcea.sim.features import check_feature_mode, check_features, kernel_first_layer
from hierfedcea.sim.fleet import Facility
from hierfedcea.sim.oracle import OraclePolicy, commissioning_gains, oracle_policy

__all__ = [
    "FixedGainPolicy",
    "MLPPolicy",
    "OraclePolicy",
    "Policy",
    "ScaledPolicy",
    "default_policy",
    "oracle_policy",
]

FloatArray = NDArray[np.float64]


@runtime_checkable
class Policy(Protocol):
    """A gain policy: features (n, 7) in physical units -> gains [Kp, Ki, Kd] (n, 3)."""

    def __call__(self, x: ArrayLike, /) -> FloatArray:
        """Gains [Kp, Ki, Kd] (n, 3) at features ``x`` (n, 7)."""
        ...


def _finite_array(name: str, value: ArrayLike, shape: tuple[int, ...]) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ConfigError(f"{name} must have shape {shape}. Found {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name} must be finite. Found {arr[~np.isfinite(arr)].ravel()[0]!r}")
    return arr


@dataclasses.dataclass(frozen=True)
class FixedGainPolicy:
    """Constant gains: Kp (kPa-1), Ki (kPa-1 s-1), Kd (s kPa-1), all finite and >= 0."""

    kp: float
    ki: float
    kd: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ConfigError(f"{name} must be finite and >= 0. Found {value!r}")

    @property
    def gains(self) -> FloatArray:
        """The gains as a (3,) array."""
        return np.array([self.kp, self.ki, self.kd])

    def __call__(self, x: ArrayLike) -> FloatArray:
        """The constant gains, one row per row of ``x``."""
        return np.tile(self.gains, (check_features(x).shape[0], 1))


@dataclasses.dataclass(frozen=True, eq=False)
class MLPPolicy:
    """The 7-3-3 MLP of paper eq. (1) (numpy): scaled features in, physical gains out.

    Parameters
    ----------
    W1, b1, W2, b2 : array_like
        (3, 7), (3,), (3, 3), (3,) weights in the paper's layout
        (``hierfedcea.model.paper_view`` of a trained ``PIDMLP``).
    feature_mode : str
        The features the model was trained on (:data:`hierfedcea.sim.features.FEATURE_MODES`):
        ``"paper"`` (feature 6 the integrator I) or ``"integral-action"`` (feature 6 ``Ki I``,
        with its own scaling; the kernel computes it from the running gains).
    """

    W1: FloatArray
    b1: FloatArray
    W2: FloatArray
    b2: FloatArray
    feature_mode: str = "paper"

    def __post_init__(self) -> None:
        for name, shape in (("W1", (3, 7)), ("b1", (3,)), ("W2", (3, 3)), ("b2", (3,))):
            object.__setattr__(self, name, _finite_array(name, getattr(self, name), shape))
        check_feature_mode(self.feature_mode)

    @classmethod
    def from_paper_view(
        cls, view: Mapping[str, ArrayLike], feature_mode: str = "paper"
    ) -> MLPPolicy:
        """Build from a ``{"W1", "b1", "W2", "b2"}`` mapping (``hierfedcea.model.paper_view``)."""
        w1, b1, w2, b2 = (np.asarray(view[k], dtype=np.float64) for k in ("W1", "b1", "W2", "b2"))
        return cls(w1, b1, w2, b2, feature_mode=feature_mode)

    @property
    def flat(self) -> FloatArray:
        """The 36 kernel parameters: W1 row-major, b1, W2 row-major, b2, in the paper's scaling.

        A model of another feature mode has its scaling of feature 6 folded into W1 and b1
        (:func:`hierfedcea.sim.features.kernel_first_layer`).
        """
        w1, b1 = kernel_first_layer(self.W1, self.b1, self.feature_mode)
        return np.concatenate([w1.ravel(), b1, self.W2.ravel(), self.b2])

    def __call__(self, x: ArrayLike) -> FloatArray:
        """Gains [Kp, Ki, Kd] (physical, unclipped) at features ``x`` (of its feature mode)."""
        arr = check_features(x)
        w = self.flat[:, None]
        return np.stack([np.asarray(g) for g in mlp_gains(w, *arr.T)], axis=1)


@dataclasses.dataclass(frozen=True)
class ScaledPolicy:
    """``base`` with its gains multiplied by ``(kp_scale, ki_scale, kd_scale)``."""

    base: Callable[[ArrayLike], FloatArray]
    scale: tuple[float, float, float]

    def __post_init__(self) -> None:
        scale = self.scale
        if (
            not isinstance(scale, tuple)
            or len(scale) != 3
            or not all(isinstance(c, numbers.Real) and np.isfinite(c) and c >= 0 for c in scale)
        ):
            raise ConfigError(f"scale must be three finite factors >= 0. Found {self.scale!r}")

    @classmethod
    def uniform(cls, base: Callable[[ArrayLike], FloatArray], factor: float) -> ScaledPolicy:
        """All three gains scaled by ``factor``."""
        return cls(base, (float(factor),) * 3)

    def __call__(self, x: ArrayLike) -> FloatArray:
        """The base gains times the scale factors."""
        return np.asarray(np.asarray(self.base(x), dtype=np.float64) * np.asarray(self.scale))


def default_policy(facility: Facility) -> FixedGainPolicy:
    """The incumbent controller of ``facility``: its equipment's commissioning-default PI.

    See :func:`hierfedcea.sim.oracle.commissioning_gains`.
    """
    return FixedGainPolicy(*commissioning_gains(facility))
