"""Moving arrays in and out of Flower records, and measuring what is sent.

The only place that converts between ``flwr.app.ArrayRecord`` and plain
``{name: numpy.ndarray}`` mappings, and that counts bytes: the *payload* (raw array data)
and what Flower actually transmits (the deflated object tree of a message's content).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import Any, Literal, overload

import numpy as np
from flwr.app import Array, ArrayRecord, ConfigRecord, MetricRecord, RecordDict
from flwr.supercore.inflatable.inflatable_object import get_all_nested_objects
from numpy.typing import NDArray

from hierfedcea.errors import ReplyRejectedError

#: Name of the ConfigRecord in which a facility states who it is
#: (``facility-id``, ``crop-family``).
FACILITY_RECORD = "facility"

__all__ = [
    "FACILITY_RECORD",
    "arrays_to_record",
    "config_str",
    "content_bytes",
    "metrics_to_dict",
    "payload_bytes",
    "record_to_arrays",
    "weighted_metrics",
]


@lru_cache(maxsize=256)
def _npy_header(dtype: str, shape: tuple[int, ...]) -> bytes:
    """The ``.npy`` header ``np.save`` writes for a C-ordered array of ``dtype`` and ``shape``."""
    buffer = io.BytesIO()
    np.save(buffer, np.zeros(shape, dtype=np.dtype(dtype)), allow_pickle=False)
    data = buffer.getvalue()
    return data[: len(data) - int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize]


def _to_array(value: NDArray[Any]) -> Array:
    """``flwr.app.Array(value)`` with the same bytes, minus ``np.save``'s per-call cost.

    The ``.npy`` header depends only on dtype and shape, so it is built once per
    (dtype, shape) by ``np.save`` itself; object arrays (which ``np.save`` would refuse
    without pickling) go through Flower's own constructor.
    """
    arr = np.ascontiguousarray(value)
    if arr.dtype.hasobject:
        return Array(arr)
    dtype, shape = str(arr.dtype), tuple(int(d) for d in arr.shape)
    return Array(dtype, shape, "numpy.ndarray", _npy_header(dtype, shape) + arr.tobytes())


def _from_array(array: Array) -> NDArray[Any]:
    """``array.numpy()``, without ``np.load``'s header parsing where it can be skipped.

    Skipped when the header is exactly the one ``np.save`` writes for the declared dtype and
    shape; anything else (another layout, a malformed Array) goes to ``np.load``.
    """
    try:
        dtype, shape = np.dtype(array.dtype), tuple(int(d) for d in array.shape)
        header = _npy_header(str(dtype), shape) if not dtype.hasobject else None
    except (TypeError, ValueError):
        header = None
    data = array.data
    if (
        header is not None
        and array.stype == "numpy.ndarray"
        and isinstance(data, bytes)
        and len(data) == len(header) + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        and data.startswith(header)
    ):
        return np.frombuffer(data, dtype=dtype, offset=len(header)).reshape(shape).copy()
    return array.numpy()


def arrays_to_record(arrays: Mapping[str, NDArray[Any]]) -> ArrayRecord:
    """Pack named numpy arrays into an ArrayRecord (keys kept, C-contiguous copies).

    The Arrays hold exactly the bytes ``flwr.app.Array(ndarray)`` would (``.npy`` format).
    """
    return ArrayRecord({k: _to_array(v) for k, v in arrays.items()})


@overload
def record_to_arrays(
    record: ArrayRecord, *, strict: Literal[True] = ...
) -> dict[str, NDArray[Any]]: ...
@overload
def record_to_arrays(
    record: ArrayRecord, *, strict: Literal[False]
) -> dict[str, NDArray[Any] | None]: ...
def record_to_arrays(
    record: ArrayRecord, *, strict: bool = True
) -> dict[str, NDArray[Any]] | dict[str, NDArray[Any] | None]:
    """Unpack an ArrayRecord.

    Parameters
    ----------
    record : ArrayRecord
        Possibly from an untrusted facility.
    strict : bool
        True: an array that cannot be decoded raises ``ReplyRejectedError``. False: it
        comes back as ``None`` (reply validation then rejects it, naming the key).
    """
    out: dict[str, NDArray[Any] | None] = {}
    for key in record:
        try:
            out[key] = _from_array(record[key])
        except Exception as err:  # a malformed Array from a facility
            if strict:
                raise ReplyRejectedError(f"array {key!r} cannot be decoded: {err}") from err
            out[key] = None
    return out


def metrics_to_dict(record: MetricRecord) -> dict[str, float]:
    """Scalar metrics as floats (list-valued metrics are dropped)."""
    return {k: float(v) for k, v in record.items() if isinstance(v, int | float)}


def weighted_metrics(
    contents: Sequence[RecordDict], weight_key: str = "num-examples"
) -> dict[str, float]:
    """``weight_key``-weighted mean of the scalar metrics every content has (np.average).

    Unlike Flower's ``aggregate_metricrecords`` it tolerates facilities whose metric keys
    differ: only keys present in every content are averaged; contents without a positive
    finite weight are skipped.
    """
    rows: list[dict[str, float]] = []
    for content in contents:
        merged: dict[str, float] = {}
        for record in content.metric_records.values():
            merged.update(metrics_to_dict(record))
        w = merged.get(weight_key)
        if w is not None and np.isfinite(w) and w > 0:
            rows.append(merged)
    if not rows:
        return {}
    keys = set.intersection(*(set(r) for r in rows))
    weights = np.array([r[weight_key] for r in rows], dtype=np.float64)
    out = {}
    for key in sorted(keys - {weight_key}):
        values = np.array([r[key] for r in rows], dtype=np.float64)
        if np.isfinite(values).all():
            out[key] = float(np.average(values, weights=weights))
    out[weight_key] = float(weights.sum())
    return out


def config_str(record: ConfigRecord | None, key: str) -> str | None:
    """A string value of a ConfigRecord, or None."""
    if record is None or key not in record:
        return None
    value = record[key]
    return value if isinstance(value, str) else str(value)


def payload_bytes(record: ArrayRecord) -> int:
    """Bytes of raw array data in ``record`` (float32: 4 per parameter)."""
    return sum(int(np.prod(record[k].shape, dtype=np.int64)) * _itemsize(record[k]) for k in record)


def _itemsize(array: Array) -> int:
    return int(np.dtype(array.dtype).itemsize)


def content_bytes(content: RecordDict) -> int:
    """Bytes Flower transmits for ``content``: sum of its deflated object tree.

    Flower 1.42 ships a message as a tree of content-addressed objects (RecordDict,
    each record, each Array); this sums their serialized sizes, headers included.
    Message metadata (ids, routing, TTL) is not counted.
    """
    return sum(len(obj.deflate()) for obj in get_all_nested_objects(content).values())
