import numpy as np
import pytest
from numpy.testing import assert_array_equal

from hierfedcea.core import REJECTION_CODES, InvalidReplyError, Reply, validate_reply
from hierfedcea.core.validation import require_bool, require_choice, require_int, require_real
from hierfedcea.errors import ConfigError, ReplyRejectedError
from hierfedcea.tiers import Tier, TierLayout

from ._fakes import GENERIC_MAP, GENERIC_SHAPES

LAYOUT = TierLayout(GENERIC_MAP, GENERIC_SHAPES)


def _arrays():
    return {
        "global/encoder/w": np.arange(8, dtype=np.float32).reshape(4, 2),
        "cluster/head.w": np.ones((2, 3)),
    }


def _reply(arrays=None, **metrics):
    base = {
        "facility_id": "fac-7",
        "crop_family": "fruiting",
        "num_examples": 100,
        "local_steps": 5,
    }
    base.update(metrics)
    return Reply.make(arrays=_arrays() if arrays is None else arrays, **base)


def test_a_good_reply_is_flattened_in_layout_order():
    v = validate_reply(_reply(epsilon=1.2), LAYOUT)  # extra metrics are allowed
    assert (v.facility_id, v.crop_family, v.num_examples, v.local_steps) == (
        "fac-7",
        "fruiting",
        100.0,
        5,
    )
    assert_array_equal(v.vectors[Tier.GLOBAL], np.arange(8.0))
    assert v.vectors[Tier.GLOBAL].dtype == np.float64
    assert_array_equal(v.vectors[Tier.CLUSTER], np.ones(6))


def _with(key, value):
    a = _arrays()
    a[key] = value
    return a


def _without(key):
    a = _arrays()
    del a[key]
    return a


BAD_ARRAYS = {
    "nan": (_with("cluster/head.w", np.full((2, 3), np.nan)), "non-finite"),
    "inf": (_with("global/encoder/w", np.full((4, 2), np.inf)), "non-finite"),
    "shape": (_with("cluster/head.w", np.ones((3, 2))), "wrong-shape"),
    "scalar": (_with("cluster/head.w", np.float64(1.0)), "not-floating"),
    "missing": (_without("cluster/head.w"), "missing-key"),
    "extra": (_with("global/other", np.ones(2)), "unexpected-key"),
    "no-prefix": (_with("head.w", np.ones((2, 3))), "unexpected-key"),
    "bad-tier": (_with("shared/head.w", np.ones((2, 3))), "unexpected-key"),
    "local": (_with("local/head.b", np.zeros(3)), "local-tier-key"),
    "int-dtype": (_with("cluster/head.w", np.ones((2, 3), dtype=np.int64)), "not-floating"),
    "list": (_with("cluster/head.w", [[1.0] * 3] * 2), "not-floating"),
}


@pytest.mark.parametrize("case", sorted(BAD_ARRAYS))
def test_bad_arrays_are_rejected_with_their_reason(case):
    arrays, code = BAD_ARRAYS[case]
    with pytest.raises(InvalidReplyError) as info:
        validate_reply(_reply(arrays), LAYOUT)
    assert info.value.code == code
    assert info.value.facility == "fac-7"
    assert "'fac-7'" in str(info.value)
    assert code in str(info.value)
    assert isinstance(info.value, ReplyRejectedError)
    assert isinstance(info.value, ValueError)


def test_local_tier_leak_is_reported_even_with_other_faults():
    arrays = _with("local/head.b", np.zeros(3))
    del arrays["cluster/head.w"]
    with pytest.raises(InvalidReplyError, match=r"local/head\.b") as info:
        validate_reply(_reply(arrays), LAYOUT)
    assert info.value.code == "local-tier-key"


@pytest.mark.parametrize(
    ("metrics", "code"),
    [
        ({"num_examples": 0}, "num-examples"),
        ({"num_examples": -3}, "num-examples"),
        ({"num_examples": float("nan")}, "num-examples"),
        ({"num_examples": float("inf")}, "num-examples"),
        ({"num_examples": "100"}, "num-examples"),
        ({"num_examples": True}, "num-examples"),
        ({"local_steps": -1}, "local-steps"),
        ({"local_steps": 2.5}, "local-steps"),
        ({"crop_family": ""}, "crop-family"),
        ({"crop_family": 3}, "crop-family"),
    ],
)
def test_bad_metrics_are_rejected(metrics, code):
    with pytest.raises(InvalidReplyError) as info:
        validate_reply(_reply(**metrics), LAYOUT)
    assert info.value.code == code
    bad = next(iter(metrics.values()))
    assert repr(bad) in str(info.value)


def test_numpy_scalars_and_integral_floats_are_accepted():
    v = validate_reply(_reply(num_examples=np.int64(64), local_steps=10.0), LAYOUT)
    assert (v.num_examples, v.local_steps) == (64.0, 10)
    assert type(v.local_steps) is int


def test_missing_facility_id_names_the_source():
    r = Reply(arrays=_arrays(), metrics={"crop-family": "fruiting"}, source="node 42")
    with pytest.raises(InvalidReplyError, match="node 42") as info:
        validate_reply(r, LAYOUT)
    assert info.value.code == "facility-id"


def test_codes_are_documented():
    codes = {c for _, c in BAD_ARRAYS.values()} | {"num-examples", "local-steps", "facility-id"}
    assert codes <= set(REJECTION_CODES)


def test_require_helpers_name_the_value():
    assert require_int("k", 3, 1) == 3
    assert require_real("x", 0.5, 0.0, 1.0) == 0.5
    assert require_bool("b", False) is False
    assert require_choice("c", "a", ("a", "b")) == "a"
    for call, text in [
        (lambda: require_int("k", 0, 1), "k must be an integer >= 1. Found 0"),
        (lambda: require_int("k", True, 0), "Found True"),
        (lambda: require_int("k", 2.0, 0), "Found 2.0"),
        (lambda: require_real("x", 1.5, 0.0, 1.0), "Found 1.5"),
        (lambda: require_real("x", float("nan")), "Found nan"),
        (lambda: require_real("x", "1"), "Found '1'"),
        (lambda: require_bool("b", 1), "Found 1"),
        (lambda: require_choice("c", "z", ("a", "b")), "Found 'z'"),
    ]:
        with pytest.raises(ConfigError, match=text.replace("(", r"\(")):
            call()
