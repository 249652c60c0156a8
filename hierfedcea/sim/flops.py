"""Floating-point operations per zone-step of the kernel, counted from its code.

:func:`flops_per_zone_step` runs the numpy reference path (``drivers.run_numpy``: the
same ``@jitable`` step functions, in the same order, as the numba driver) on arrays of a
counting subclass of ``numpy.ndarray`` and adds up, per lane, the floating-point
arithmetic the step functions perform.  Convention (the usual one of flop counts, e.g.
LINPACK's):

* ``+ - * /`` and ``sqrt`` count 1 each, also when fused into a multiply-add (which
  therefore counts 2); ``x**2`` counts 1;
* comparisons, ``min``/``max``/``abs``/``sign``/``floor``, negation, selections
  (multiplying by a boolean mask) and integer operations (the xorshift generator, the
  exponent bits of ``exp``) count 0;
* ``exp`` is :func:`hierfedcea.sim.vecmath.exp`, plain arithmetic, so its 35 flops are
  counted as executed; any other transcendental ufunc raises (the count would be a guess).

Arithmetic on Python scalars (per-step constants such as ``dt / 3600``) is not per lane
and is not counted.  The count is of the source: where LLVM merges a repeated
subexpression the machine executes a few flops fewer.  Gain updates (every ``upd``
steps), the canopy step (every ``SLOW_EVERY``) and the extra sensors are included at
their rates by counting whole update periods.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["CountingArray", "flops_per_zone_step"]

_ONE = {np.add, np.subtract, np.multiply, np.true_divide, np.sqrt, np.square}
_FREE = {
    np.maximum, np.minimum, np.fmax, np.fmin, np.absolute, np.sign, np.floor, np.negative,
    np.greater, np.greater_equal, np.less, np.less_equal, np.equal, np.not_equal,
    np.logical_and, np.logical_or, np.logical_not, np.bitwise_and, np.bitwise_or,
    np.bitwise_xor, np.left_shift, np.right_shift, np.positive,
}  # fmt: skip


class CountingArray(np.ndarray):
    """An ndarray that adds the flops of every ufunc applied to it to :attr:`counter`."""

    counter: list[int] = [0]  # noqa: RUF012  (shared on purpose: one count per run)

    def __array_ufunc__(self, ufunc: Any, method: str, *inputs: Any, **kwargs: Any) -> Any:
        args = [np.asarray(x) if isinstance(x, CountingArray) else x for x in inputs]
        if "out" in kwargs:
            kwargs["out"] = tuple(
                np.asarray(o) if isinstance(o, CountingArray) else o for o in kwargs["out"]
            )
        result = getattr(ufunc, method)(*args, **kwargs)
        out = result[0] if isinstance(result, tuple) else result
        is_float = np.issubdtype(np.asarray(out).dtype, np.floating)
        masked = any(np.asarray(a).dtype == np.bool_ for a in args)
        if ufunc in _ONE or (ufunc is np.power and len(args) == 2 and np.all(args[1] == 2)):
            if is_float and not masked and method == "__call__":
                CountingArray.counter[0] += int(np.asarray(out).size)
        elif ufunc not in _FREE and is_float:
            raise TypeError(f"no flop count convention for {ufunc.__name__}")
        if isinstance(result, tuple):
            return tuple(_wrap(r) for r in result)
        return _wrap(result)


def _wrap(x: Any) -> Any:
    return x.view(CountingArray) if isinstance(x, np.ndarray) else x


def flops_per_zone_step(args: tuple[Any, ...], k0: int, n: int, consts: tuple[Any, ...]) -> float:
    """Flops per lane and step of ``drivers.run_numpy(*args, k0, n, k0, *consts)``.

    ``args`` are the 15 array arguments of the driver (copied: the run does not touch
    them); count over a whole number of gain-update periods for a per-step average.
    """
    from hierfedcea.sim.drivers import run_numpy

    counted = [
        np.array(a, copy=True).view(CountingArray) if a.dtype.kind == "f" else np.array(a)
        for a in args
    ]
    CountingArray.counter[0] = 0
    run: Any = run_numpy
    run(*counted, k0, n, k0, *consts)
    n_lanes = int(np.asarray(args[0]).shape[0])
    return CountingArray.counter[0] / (n_lanes * n)
