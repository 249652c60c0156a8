"""Vectorisable transcendental functions for the kernel: exp, the logistic sigmoid, tanh.

numba calls libm's ``exp`` one lane at a time (this llvmlite has no SVML), which stops
LLVM from vectorising a loop over lanes.  :func:`exp` is written in plain arithmetic
instead, so that it vectorises:

* range reduction ``x = n ln 2 + r``, ``n = floor(x log2 e + 1/2)``, ``|r| <= ln 2 / 2``,
  with ``ln 2`` split in two (Cody & Waite 1980) so that ``r`` is exact;
* ``exp(r)`` by its Taylor polynomial of degree 12 (truncation below 2e-16 relative on
  ``|r| <= 0.347``), evaluated by Estrin's scheme: pairs ``c_2i + c_2i+1 r``, combined
  with ``r**2``, ``r**4``, ``r**8``, so that its longest dependency chain is 4
  multiply-adds instead of Horner's 12 (the kernel's loops are latency-bound; measured:
  +1-4 % kernel zone-steps per CPU second, docs/performance.md);
* ``2**n`` built from its bits, ``(n + 1023) << 52`` (:func:`bits_f64`).

Measured against numpy's exp on [-700, 700]: at most 4.5e-16 relative (2 ulp).  The
argument is clamped to [-708, 709] (results below ~3e-308 are returned as exp(-708),
never subnormal; above 709 as exp(709)); the kernel's arguments lie in [-5, 5] except the
sigmoid's, whose tail values do not matter.

Flops, counted as written (used by ``benchmarks/sim_throughput.py``): 35 per exp (2 for
the reduction's ``x log2 e + 1/2``, 4 for ``r``, 27 for the polynomial: 3 products
``r**2``, ``r**4``, ``r**8`` and 12 multiply-adds, 1 to add the exponent offset, 1 for the
scaling); floor, clamps and bit operations count 0.

The bit casts have a numpy implementation (``ndarray.view``, the reference path) and a
numba one (an LLVM ``bitcast``), registered with :func:`numba.extending.overload`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from hierfedcea.sim._jit import Real, jitable

__all__ = ["bits_f64", "exp", "f64_bits", "sigmoid", "tanh"]

_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 with its last 32 bits zero: n * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10
_EXP_BIAS = 4503599627370496.0 + 1023.0  # 2**52 + 1023: n + this holds n + 1023 in its low bits
_C = tuple(1.0 / math.factorial(i) for i in range(13))
_C0, _C1, _C2, _C3, _C4, _C5, _C6, _C7, _C8, _C9, _C10, _C11, _C12 = _C


def f64_bits(x: Any) -> Any:
    """The IEEE-754 bits of float64 ``x`` as int64 (numpy: a view; numba: a bitcast)."""
    return np.asarray(x, dtype=np.float64).view(np.int64)


def bits_f64(i: Any) -> Any:
    """The float64 whose IEEE-754 bits are int64 ``i`` (numpy: a view; numba: a bitcast)."""
    return np.asarray(i, dtype=np.int64).view(np.float64)


def _register_numba() -> None:
    """Numba implementations of the bit casts (LLVM bitcasts: free, vectorisable)."""
    from llvmlite import ir  # type: ignore[import-untyped]
    from numba import types
    from numba.extending import intrinsic, overload

    @intrinsic
    def _as_bits(typingctx: Any, x: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.IntType(64))

        return types.int64(types.float64), codegen

    @intrinsic
    def _from_bits(typingctx: Any, i: Any) -> Any:
        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.bitcast(args[0], ir.DoubleType())

        return types.float64(types.int64), codegen

    as_bits: Any = _as_bits
    from_bits: Any = _from_bits

    @overload(f64_bits, inline="always")
    def _ov_f64_bits(x):  # type: ignore[no-untyped-def]
        if isinstance(x, types.Float):
            return lambda x: as_bits(np.float64(x))
        return None

    @overload(bits_f64, inline="always")
    def _ov_bits_f64(i):  # type: ignore[no-untyped-def]
        if isinstance(i, types.Integer):
            return lambda i: from_bits(np.int64(i))
        return None


_register_numba()


@jitable
def exp(x: Real) -> Real:
    """e**x, vectorisable (see the module docstring; 2 ulp)."""
    x = np.minimum(np.maximum(x, -708.0), 709.0)
    n = np.floor(x * _LOG2E + 0.5)
    r = x - n * _LN2_HI
    r = r - n * _LN2_LO
    r2 = r * r  # Estrin's scheme: a dependency chain of 4 multiply-adds instead of 12
    r4 = r2 * r2
    q01, q23, q45 = _C1 * r + _C0, _C3 * r + _C2, _C5 * r + _C4
    q67, q89, q1011 = _C7 * r + _C6, _C9 * r + _C8, _C11 * r + _C10
    q03 = q23 * r2 + q01
    q47 = q67 * r2 + q45
    q811 = q1011 * r2 + q89
    q07 = q47 * r4 + q03
    q812 = _C12 * r4 + q811
    q = q812 * (r4 * r4) + q07
    return q * bits_f64(f64_bits(n + _EXP_BIAS) << 52)


@jitable
def sigmoid(a: Real) -> Real:
    """The logistic function 1 / (1 + e**-a), without overflow for large |a|."""
    e = exp(-np.abs(a))
    inv = 1.0 / (1.0 + e)
    return (a >= 0.0) * inv + (a < 0.0) * (e * inv)


@jitable
def tanh(x: Real) -> Real:
    """Tanh x = sign(x) (1 - e**-2|x|) / (1 + e**-2|x|)."""
    e = exp(-2.0 * np.abs(x))
    return np.sign(x) * (1.0 - e) / (1.0 + e)
