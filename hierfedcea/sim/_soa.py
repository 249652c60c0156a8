"""numba plumbing of the lane-vectorised driver: tiles of lanes, lane views, no aliasing.

The numba driver keeps every per-lane array as *tiles* of :data:`TILE` lanes, lane index
innermost (structure of arrays): row ``c`` of lane ``j`` of tile ``t`` of an array with
``R`` rows per lane lives at ``t * R * TILE + c * TILE + j`` of a flat array.  Two things
let LLVM vectorise the loop over the lanes of a tile:

* a :class:`LaneView` ``v = lane_view(flat, t * R * TILE + j)`` reads and writes row ``c``
  as ``v[c]`` - the same ``x[c]`` syntax the shared ``@jitable`` step functions use on a
  numpy row - at address ``flat + (off + c * TILE)``.  The row stride is a compile-time
  constant, so LLVM sees that rows never overlap (a numba 2-D array's strides are run-time
  values, which defeats its dependence analysis);
* :class:`NoAliasCompiler` compiles the driver with numba's ``noalias`` flag: the array
  arguments are marked as not aliasing each other (true: the caller passes distinct,
  freshly packed arrays), so no run-time overlap checks are needed.

Both are numba extension API (``numba.extending``) plus one compiler flag.  Importing this
module registers the type, its lowering, and - in ``numba.core.ir_utils.
alias_func_extensions`` - that a lane view aliases its array: without that, numba's IR
dead-code elimination (run when it inlines ``inline="always"`` functions) drops a store
through a view that is not read again in the same function (measured: the ring-buffer
writes vanished).
"""

from __future__ import annotations

import operator
from typing import Any

from numba import types
from numba.core import cgutils, ir_utils
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.extending import intrinsic, make_attribute_wrapper, models, overload, register_model

# numba's helpers are untyped: called through Any (mypy --strict)
_types: Any = types
_cgutils: Any = cgutils
_ir_utils: Any = ir_utils
_passes: Any = DefaultPassBuilder

__all__ = ["TILE", "LaneViewType", "NoAliasCompiler", "lane_view"]

#: Lanes per tile: a multiple of the widest vector (8 float32 / 4 float64 with AVX2).
TILE = 16


class LaneViewType(types.Type):
    """numba type of a lane's view into a tiled flat array (see the module docstring)."""

    def __init__(self, dtype: Any) -> None:
        self.dtype = dtype
        super().__init__(name=f"LaneView({dtype})")


@register_model(LaneViewType)
class _LaneViewModel(models.StructModel):
    def __init__(self, dmm: Any, fe_type: Any) -> None:
        members = [("data", _types.CPointer(fe_type.dtype)), ("off", types.intp)]
        base: Any = super()
        base.__init__(dmm, fe_type, members)


make_attribute_wrapper(LaneViewType, "off", "off")


@intrinsic
def _lane_view(typingctx: Any, arr: Any, off: Any) -> Any:
    """``lane_view(flat, off)``: row ``c`` is ``flat[off + c * TILE]`` (numba only)."""
    if not (isinstance(arr, types.Array) and isinstance(off, types.Integer)):
        return None
    sig = LaneViewType(arr.dtype)(arr, off)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        view = _cgutils.create_struct_proxy(signature.return_type)(context, builder)
        view.data = ary.data
        view.off = context.cast(builder, args[1], signature.args[1], types.intp)
        return view._getvalue()

    return sig, codegen


#: ``lane_view(flat, off)`` (numba only), typed ``Any`` for mypy (an intrinsic's Python
#: signature carries numba's typing context).
lane_view: Any = _lane_view


def _alias_of_array(lhs: str, args: Any, alias_map: Any, arg_aliases: Any) -> None:
    """``v = lane_view(arr, off)``: ``v`` aliases ``arr`` (numba's alias analysis hook)."""
    _ir_utils._add_alias(lhs, args[0].name, alias_map, arg_aliases)


_ir_utils.alias_func_extensions[("_lane_view", __name__)] = _alias_of_array


def _row_pointer(context: Any, builder: Any, view_type: Any, view: Any, row: Any) -> Any:
    proxy = _cgutils.create_struct_proxy(view_type)(context, builder, value=view)
    stride = context.get_constant(types.intp, TILE)
    idx = builder.add(proxy.off, builder.mul(row, stride, flags=["nsw"]), flags=["nsw"])
    return builder.gep(proxy.data, [idx], inbounds=True)


@intrinsic
def _get(typingctx: Any, view: Any, row: Any) -> Any:
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        row_ = context.cast(builder, args[1], signature.args[1], types.intp)
        return builder.load(_row_pointer(context, builder, signature.args[0], args[0], row_))

    return view.dtype(view, row), codegen


@intrinsic
def _set(typingctx: Any, view: Any, row: Any, value: Any) -> Any:
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        row_ = context.cast(builder, args[1], signature.args[1], types.intp)
        val = context.cast(builder, args[2], signature.args[2], signature.args[0].dtype)
        builder.store(val, _row_pointer(context, builder, signature.args[0], args[0], row_))
        return context.get_dummy_value()

    return types.void(view, row, value), codegen


_get_any: Any = _get
_set_any: Any = _set


@overload(operator.getitem)
def _ov_getitem(view, row):  # type: ignore[no-untyped-def]
    if isinstance(view, LaneViewType) and isinstance(row, types.Integer):
        return lambda view, row: _get_any(view, row)
    return None


@overload(operator.setitem)
def _ov_setitem(view, row, value):  # type: ignore[no-untyped-def]
    if isinstance(view, LaneViewType) and isinstance(row, types.Integer):
        return lambda view, row, value: _set_any(view, row, value)
    return None


class NoAliasCompiler(CompilerBase):
    """numba's nopython pipeline with the ``noalias`` flag on the compiled function's arrays."""

    def define_pipelines(self) -> list[Any]:
        self.state.flags.noalias = True
        return [_passes.define_nopython_pipeline(self.state)]
