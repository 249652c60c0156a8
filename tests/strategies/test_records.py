"""Array packing: the fast path writes and reads exactly what Flower's own Array does."""

from __future__ import annotations

import io

import numpy as np
import pytest
from flwr.app import Array, ArrayRecord, MetricRecord, RecordDict

from hierfedcea.errors import ReplyRejectedError
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays, weighted_metrics

CASES = [
    np.arange(12, dtype=np.float32).reshape(3, 4),
    np.linspace(-1.0, 1.0, 7),  # float64
    np.array(3.5, dtype=np.float32),  # 0-d
    np.zeros((0, 3), dtype=np.float32),
    np.arange(6, dtype=np.int64).reshape(2, 3, 1),
    np.arange(5, dtype=">f4"),  # big-endian
    np.asfortranarray(np.arange(6, dtype=np.float32).reshape(2, 3)),
]


@pytest.mark.parametrize("value", CASES, ids=lambda a: f"{a.dtype.str}{a.shape}")
def test_bytes_identical_to_flowers_array(value: np.ndarray) -> None:
    ours = arrays_to_record({"a": value})["a"]
    flowers = Array(np.ascontiguousarray(value))
    assert (ours.dtype, ours.shape, ours.stype) == (flowers.dtype, flowers.shape, flowers.stype)
    assert ours.data == flowers.data
    back = record_to_arrays(ArrayRecord({"a": flowers}))["a"]
    np.testing.assert_array_equal(back, value)
    assert back.dtype == value.dtype
    assert back.flags.writeable


def test_foreign_layout_is_read_by_numpy() -> None:
    """A Fortran-ordered .npy body (a header we do not write) still decodes as np.load does."""
    value = np.arange(6, dtype=np.float32).reshape(2, 3)
    buffer = io.BytesIO()
    np.save(buffer, np.asfortranarray(value), allow_pickle=False)
    array = Array("float32", (2, 3), "numpy.ndarray", buffer.getvalue())
    np.testing.assert_array_equal(record_to_arrays(ArrayRecord({"a": array}))["a"], value)


def test_truncated_data_is_rejected() -> None:
    good = arrays_to_record({"a": np.ones(4, dtype=np.float32)})["a"]
    bad = Array(good.dtype, good.shape, good.stype, good.data[:-3])
    record = ArrayRecord({"a": bad})
    with pytest.raises(ReplyRejectedError, match="'a'"):
        record_to_arrays(record)
    assert record_to_arrays(record, strict=False) == {"a": None}


def test_lying_shape_is_not_trusted() -> None:
    """Declared shape (4,) over a (2, 2) body: np.load's reading of the body wins."""
    body = arrays_to_record({"a": np.ones((2, 2), dtype=np.float32)})["a"]
    array = Array("float32", (4,), "numpy.ndarray", body.data)
    assert record_to_arrays(ArrayRecord({"a": array}))["a"].shape == (2, 2)


def _content(**metrics: float) -> RecordDict:
    return RecordDict({"metrics": MetricRecord(dict(metrics))})


def test_weighted_metrics_is_np_average_over_keys_every_good_content_has() -> None:
    contents = [
        _content(**{"num-examples": 100.0, "loss": 1.0, "rmse": 0.2, "extra": 5.0}),
        _content(**{"num-examples": 300.0, "loss": 2.0, "rmse": 0.4}),
        _content(**{"num-examples": 50.0, "loss": 4.0, "rmse": float("nan")}),
        _content(**{"num-examples": 0.0, "loss": 1e6, "rmse": 1e6}),  # no weight: skipped
        _content(**{"num-examples": float("nan"), "loss": 1e6, "rmse": 1e6}),  # skipped
        _content(loss=1e6, rmse=1e6),  # no weight at all: skipped
    ]
    out = weighted_metrics(contents)
    w = [100.0, 300.0, 50.0]
    assert out["loss"] == pytest.approx(np.average([1.0, 2.0, 4.0], weights=w), rel=1e-12)
    assert out["num-examples"] == pytest.approx(450.0)
    assert "extra" not in out  # not every content has it
    assert "rmse" not in out  # a NaN in one good content: no mean is reported
    assert set(out) == {"loss", "num-examples"}
    assert weighted_metrics([]) == {}
    assert weighted_metrics([_content(loss=1.0)]) == {}
    assert weighted_metrics([_content(w=2.0, x=1.0), _content(w=6.0, x=3.0)], "w") == {
        "x": pytest.approx(2.5),
        "w": 8.0,
    }
