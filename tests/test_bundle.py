"""Bundles: one message per node carrying several jobs' messages, and back."""

from __future__ import annotations

import numpy as np
import pytest
from flwr.app import ArrayRecord, ConfigRecord, Error, Message, MetricRecord, RecordDict

from hierfedcea.bundle import (
    BUNDLE_RECORD,
    bundle_messages,
    is_bundle,
    job_message,
    pack,
    split_reply,
    unpack,
)
from hierfedcea.errors import ConfigError
from hierfedcea.inprocess import _ensure_task_identity
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays

_ensure_task_identity()


def _content(value: float, job: int) -> RecordDict:
    return RecordDict(
        {
            "arrays": arrays_to_record({"global/w": np.full(3, value, dtype=np.float32)}),
            "config": ConfigRecord({"job-index": job, "server-round": 2}),
            "metrics": MetricRecord({"x": value}),
        }
    )


def test_pack_then_unpack_gives_every_jobs_records_back() -> None:
    contents = {0: _content(1.0, 0), 3: _content(2.0, 3), 7: Error(code=2, reason="boom")}
    bundle = pack(contents)
    assert is_bundle(bundle)
    assert not is_bundle(contents[0])  # type: ignore[arg-type]
    assert bundle.config_records[BUNDLE_RECORD]["jobs"] == [0, 3, 7]
    back = unpack(bundle)
    assert list(back) == [0, 3, 7]
    for job in (0, 3):
        got, sent = back[job], contents[job]
        assert isinstance(got, RecordDict)
        assert isinstance(sent, RecordDict)
        assert set(got.keys()) == set(sent.keys())
        np.testing.assert_array_equal(
            record_to_arrays(got["arrays"])["global/w"],
            record_to_arrays(sent["arrays"])["global/w"],
        )
        assert dict(got["config"]) == dict(sent["config"])
    error = back[7]
    assert isinstance(error, Error)
    assert (error.code, error.reason) == (2, "boom")


def test_an_empty_job_content_survives() -> None:
    assert unpack(pack({4: RecordDict()})) == {4: RecordDict()}


def test_malformed_bundles_are_refused() -> None:
    with pytest.raises(ConfigError, match="not a bundle"):
        unpack(_content(1.0, 0))
    stray = pack({0: _content(1.0, 0)})
    stray["j5::arrays"] = ArrayRecord()
    with pytest.raises(ConfigError, match="belongs to no job"):
        unpack(stray)
    stray = pack({0: _content(1.0, 0)})
    stray["arrays"] = ArrayRecord()
    with pytest.raises(ConfigError, match="belongs to no job"):
        unpack(stray)
    with pytest.raises(ConfigError, match="itself a bundle"):
        pack({0: pack({1: _content(1.0, 1)})})
    with pytest.raises(ConfigError, match="ints >= 0"):
        pack({-1: _content(1.0, 0)})


def _msg(node: int, job: int, kind: str = "train") -> Message:
    return Message(_content(float(job), job), dst_node_id=node, message_type=kind, group_id="2")


def test_messages_are_bundled_per_node_and_type_and_replies_split_back() -> None:
    pairs = [(j, _msg(n, j)) for j in (0, 1, 2) for n in (10, 11)] + [(0, _msg(10, 0, "evaluate"))]
    bundles = bundle_messages(pairs)
    assert len(bundles) == 3
    keyed = {(b.message.metadata.dst_node_id, b.message.metadata.message_type): b for b in bundles}
    train10 = keyed[(10, "train")]
    assert sorted(train10.parts) == [0, 1, 2]
    assert train10.message.metadata.group_id == "2"
    assert unpack(train10.message.content).keys() == {0, 1, 2}
    assert list(keyed[(10, "evaluate")].parts) == [0]
    # the facility answers jobs 0 and 2, job 1 failed there
    train10.message.metadata.__dict__["_message_id"] = "m-10"
    facility_view = {
        j: job_message(train10.message, c)
        for j, c in unpack(train10.message.content).items()
        if isinstance(c, RecordDict)
    }
    assert dict(facility_view[1].content["config"])["job-index"] == 1
    reply_content = pack({0: _content(5.0, 0), 1: Error(2, "bad"), 2: _content(7.0, 2)})
    reply = Message(reply_content, reply_to=train10.message)
    split = split_reply(train10, reply)
    assert sorted(split) == [0, 1, 2]
    for part in split.values():
        assert part.metadata.src_node_id == 10  # as if the node had answered that job alone
        assert part.metadata.message_type == "train"
    assert split[1].has_error()
    assert split[1].error.reason == "bad"
    np.testing.assert_array_equal(record_to_arrays(split[2].content["arrays"])["global/w"], 7.0)


def test_a_failed_or_unreadable_bundle_reply_fails_each_of_its_jobs() -> None:
    (bundle,) = bundle_messages([(0, _msg(3, 0)), (1, _msg(3, 1))])
    failed = split_reply(bundle, Message(Error(2, "worker died"), reply_to=bundle.message))
    assert sorted(failed) == [0, 1]
    assert all(m.has_error() and m.error.reason == "worker died" for m in failed.values())
    garbled = split_reply(bundle, Message(_content(1.0, 0), reply_to=bundle.message))
    assert all(m.has_error() and "unreadable" in str(m.error.reason) for m in garbled.values())
    partial = split_reply(bundle, Message(pack({1: _content(1.0, 1)}), reply_to=bundle.message))
    assert list(partial) == [1]  # job 0 got no reply: none is made up


def test_a_job_may_send_a_node_one_message_per_type() -> None:
    with pytest.raises(ConfigError, match="two train messages"):
        bundle_messages([(0, _msg(3, 0)), (0, _msg(3, 0))])
