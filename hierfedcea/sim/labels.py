"""Oracle labels at the integrator the oracle itself would hold (the ``"tuned"`` labels).

The SIMC rule (:mod:`hierfedcea.sim.oracle`) reads the integrator ``I`` to tell which
actuator carries the load, and ``I`` scales with ``1 / Ki`` of whoever ran the loop; what
carries over between controllers is the integral action ``a = Ki I``.  A label is therefore
taken at the root of ``I Ki_oracle(x, I) = a`` (:func:`consistent_integrator`), and
:func:`oracle_labels` returns the oracle's gains there.

The root is found per row by the same steps on two backends:

* ``"numba"`` (default): one compiled loop over the rows (:func:`_solve_rows`), the SIMC rule
  inlined as a scalar function, each row iterating only as long as it needs to;
* ``"numpy"``: the reference, the same steps on arrays of the rows still unsettled
  (:func:`_integrators_numpy`).

Both take the steps of the original vectorised solver: from the saturated side's guess
``a / Ki(sign(a) 1000 kPa s)``, three fixed-point steps ``I <- a / Ki(I)``; a row whose
residual ``|I Ki(I) - a|`` then exceeds ``1e-9 |a|`` is bisected between 0 and a bracket
grown from that ``I`` (doubled up to 30 times until it holds the root), ``iterations``
times.  ``Ki`` depends on ``I`` only through the actuator blend ``0.5 (1 + tanh(I / 20
kPa s))``; the arithmetic is the same on both backends (the kernel's shared scalar code,
:mod:`hierfedcea.sim.vecmath`), so their labels agree to the last bit or within a few ulp
of float64 (``tests/sim/test_labels.py``), far below the float32 the datasets keep.
Measured speed-up on an on-policy day: ``benchmarks/oracle_labels.py``.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim._jit import njit_cached
from hierfedcea.sim.features import check_features
from hierfedcea.sim.oracle import OraclePolicy, oracle_gains
from hierfedcea.sim.policies import ScaledPolicy

__all__ = ["LABEL_BACKENDS", "consistent_integrator", "oracle_labels"]

FloatArray = NDArray[np.float64]

#: Backends of the root finder (module docstring).
LABEL_BACKENDS: tuple[str, ...] = ("numba", "numpy")

_GUESS_I = 1e3  # kPa s: the saturated side's integrator, the first guess
_FIXED_POINT_STEPS = 3
_GROW_STEPS = 30
_RTOL = 1e-9
_KI_FLOOR = 1e-12


def _chain(oracle: OraclePolicy | ScaledPolicy) -> tuple[OraclePolicy, list[FloatArray]]:
    """The SIMC oracle under ``oracle`` and its scale factors, outermost first."""
    scales: list[FloatArray] = []
    policy: Any = oracle
    while isinstance(policy, ScaledPolicy):
        scales.append(np.asarray(policy.scale))
        policy = policy.base
    if not isinstance(policy, OraclePolicy):
        raise ConfigError(
            f"labels need the SIMC oracle or a scaled one. Found {type(policy).__name__}"
        )
    return policy, scales


def _ki_scale(scales: list[FloatArray]) -> float:
    scale = np.ones(3)
    for s in scales:
        scale = scale * s
    return float(scale[1])


def _check_backend(backend: str) -> str:
    if backend not in LABEL_BACKENDS:
        raise ConfigError(f"label backend must be one of {LABEL_BACKENDS}. Found {backend!r}")
    return backend


def _integrators_numpy(
    base: OraclePolicy, ki_scale: float, pts: FloatArray, a: FloatArray, iterations: int
) -> FloatArray:
    """Reference path: the solver's steps on arrays of rows (module docstring)."""

    def ki(rows: NDArray[np.intp], integ: FloatArray) -> FloatArray:
        sub = pts[rows].copy()
        sub[:, 6] = integ
        return np.asarray(np.maximum(base(sub)[:, 1] * ki_scale, _KI_FLOOR), dtype=np.float64)

    every = np.arange(a.size)
    integ = a / ki(every, np.sign(a) * _GUESS_I)
    for _ in range(_FIXED_POINT_STEPS):
        integ = a / ki(every, integ)
    tol = _RTOL * np.maximum(np.abs(a), _KI_FLOOR)
    todo = np.flatnonzero(np.abs(integ * ki(every, integ) - a) > tol)
    if todo.size:
        aa, sign = a[todo], np.sign(a[todo])
        lo, hi = np.zeros(todo.size), integ[todo]
        for _ in range(_GROW_STEPS):  # grow the bracket until it holds the root
            short = sign * (hi * ki(todo, hi) - aa) < 0
            if not short.any():
                break
            hi = np.where(short, 2.0 * hi, hi)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            below = sign * (mid * ki(todo, mid) - aa) < 0
            lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
        integ[todo] = 0.5 * (lo + hi)
    return np.asarray(integ)


def _solve_rows(  # type: ignore[no-untyped-def]
    p, pts, a, ki_scale, dt, iterations, integ_out, gains_out
):  # pragma: no cover  (compiled; the numpy path is its reference)
    """Per row: the solver's steps (module docstring), then the SIMC gains at the root.

    One evaluation of the SIMC rule per pass of a small state machine (``phase``: 0 the
    guess and fixed point, 1 the residual check, 2 the bracket, 3 the bisection, 4 the
    gains at the root), so that numba inlines the rule once.
    """
    for i in range(pts.shape[0]):
        x0, x1, x2, x3 = pts[i, 0], pts[i, 1], pts[i, 2], pts[i, 3]
        x4, x5, ai = pts[i, 4], pts[i, 5], a[i]
        sign = 1.0 if ai > 0.0 else (-1.0 if ai < 0.0 else 0.0)
        val, lo, hi = sign * _GUESS_I, 0.0, 0.0
        phase, k = 0, 0
        while True:
            g = oracle_gains(p, x0, x1, x2, x3, x4, x5, val, dt)
            ki = max(g[1] * ki_scale, _KI_FLOOR)
            if phase == 0:  # the guess, then the fixed-point steps
                val = ai / ki
                k += 1
                if k > _FIXED_POINT_STEPS:
                    phase = 1
            elif phase == 1:  # settled?
                if not abs(val * ki - ai) > _RTOL * max(abs(ai), _KI_FLOOR):
                    break
                lo, hi, phase, k = 0.0, val, 2, 0
            elif phase == 2:  # grow the bracket until it holds the root
                short = sign * (hi * ki - ai) < 0.0
                k += 1
                if short:
                    hi = 2.0 * hi
                if short and k < _GROW_STEPS:
                    val = hi
                else:
                    phase, k = (3 if iterations > 0 else 4), 0
                    val = 0.5 * (lo + hi)
            elif phase == 3:  # bisect
                if sign * (val * ki - ai) < 0.0:
                    lo = val
                else:
                    hi = val
                k += 1
                if k >= iterations:
                    phase = 4
                val = 0.5 * (lo + hi)
            else:  # the gains at the root
                break
        integ_out[i] = val
        gains_out[i, 0], gains_out[i, 1], gains_out[i, 2] = g[0], g[1], g[2]


@functools.cache
def _solver() -> Any:
    """The compiled :func:`_solve_rows` (compiled on first call, then from the disk cache)."""
    return njit_cached(_solve_rows, nogil=True, error_model="numpy")


def _solve_numba(
    base: OraclePolicy, ki_scale: float, pts: FloatArray, a: FloatArray, iterations: int
) -> tuple[FloatArray, FloatArray]:
    integ, gains = np.empty(a.size), np.empty((a.size, 3))
    pts_c = np.ascontiguousarray(pts, dtype=np.float64)
    _solver()(base.params, pts_c, a, float(ki_scale), float(base.dt_s), int(iterations),
              integ, gains)  # fmt: skip
    return integ, gains


def _inputs(x: ArrayLike, integral_action: ArrayLike) -> tuple[FloatArray, FloatArray]:
    pts = check_features(x).copy()
    a = np.asarray(integral_action, dtype=np.float64).reshape(-1)
    if a.shape != (pts.shape[0],) or not np.all(np.isfinite(a)):
        raise ConfigError(f"integral_action must be {pts.shape[0]} finite values")
    return pts, a


def consistent_integrator(
    oracle: OraclePolicy | ScaledPolicy,
    x: ArrayLike,
    integral_action: ArrayLike,
    iterations: int = 20,
    *,
    backend: str = "numba",
) -> FloatArray:
    """The integrator ``I`` (kPa s) the oracle would hold while carrying ``integral_action``.

    Solves ``I Ki(x with feature 6 = I) = a`` (``a`` the integral action ``Ki I``,
    dimensionless).  ``Ki`` depends on ``I`` only through the blend of the two actuators,
    which saturates within a few tens of kPa s, so a few fixed-point steps from the
    saturated side settle most points; the others are bisected between 0 and a bracket grown
    from ``a / Ki`` (``I Ki(I)`` is continuous with the sign of ``I``: a root lies in it).

    Parameters
    ----------
    oracle : OraclePolicy or ScaledPolicy of one
    x : array_like, shape (n, 7)
        Operating points (feature 6 is ignored).
    integral_action : array_like, shape (n,)
        ``Ki I`` of the loop at those points.
    iterations : int
        Bisection steps for the points the fixed point does not settle (each halves the
        bracket: 20 leave ~1e-6 of it, far below what the blend resolves).
    backend : {"numba", "numpy"}
        The compiled per-row solver or the array reference (module docstring).
    """
    base, scales = _chain(oracle)
    pts, a = _inputs(x, integral_action)
    if _check_backend(backend) == "numpy":
        return _integrators_numpy(base, _ki_scale(scales), pts, a, iterations)
    return _solve_numba(base, _ki_scale(scales), pts, a, iterations)[0]


def oracle_labels(
    oracle: OraclePolicy | ScaledPolicy,
    x: ArrayLike,
    integral_action: ArrayLike,
    *,
    backend: str = "numba",
) -> FloatArray:
    """Oracle gains (n, 3) at operating points ``x`` where the loop carries ``integral_action``.

    Feature 6 of ``x`` is replaced by :func:`consistent_integrator`, so the label does not
    depend on the gains of the controller that happened to run the loop.  ``backend`` as
    there.
    """
    if _check_backend(backend) == "numpy":
        pts = check_features(x).copy()
        pts[:, 6] = consistent_integrator(oracle, pts, integral_action, backend="numpy")
        return np.asarray(oracle(pts), dtype=np.float64)
    base, scales = _chain(oracle)
    pts, a = _inputs(x, integral_action)
    gains = _solve_numba(base, _ki_scale(scales), pts, a, 20)[1]
    for s in reversed(scales):  # innermost first, as the ScaledPolicy chain multiplies
        gains = gains * s
    return np.asarray(gains)
