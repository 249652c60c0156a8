"""One message per facility per round carrying every job's message (and one reply back).

Flower charges per message: the simulation engine hands a node one message per 0.1-s tick
and scans every stored message for every node, and each message is serialised, stored and
shipped to a Ray worker with the node's context. A multiplexed run of J jobs sends J messages
to every facility per round; bundled, it sends one. The bundle is an ordinary
:class:`~flwr.app.RecordDict` whose keys are the jobs' own record keys prefixed by the job
index, plus a ConfigRecord naming the jobs::

    {"bundle": {"jobs": [0, 3, 4]},
     "j0::arrays": ..., "j0::config": ..., "j3::arrays": ..., "j3::config": ..., ...}

The reply has the same form; a job whose ClientApp call raised is carried as
``"j<k>::error"`` (code, reason) and unpacked into an error reply for that job alone, so
one job's fault stays that job's, as with one message per job.

Server side, :func:`bundle_messages` groups a round's per-job messages by node and
:func:`split_reply` turns a bundle's reply back into per-job replies (each a reply to that
job's own message, so strategies see exactly what they would without bundling).
Facility side, :func:`unpack` and :func:`pack` do the same for the contents. Nothing here
knows what the records mean.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from flwr.app import ConfigRecord, Error, Message, RecordDict

from hierfedcea.errors import ConfigError

__all__ = [
    "BUNDLE_RECORD",
    "Bundle",
    "bundle_messages",
    "is_bundle",
    "job_message",
    "pack",
    "split_reply",
    "unpack",
]

#: The ConfigRecord that marks a bundle and lists its jobs.
BUNDLE_RECORD = "bundle"
_SEP = "::"
_ERROR = "error"


def _prefix(job: int) -> str:
    return f"j{job}{_SEP}"


def is_bundle(content: RecordDict) -> bool:
    """Whether ``content`` is a bundle of several jobs' records."""
    return isinstance(content.get(BUNDLE_RECORD), ConfigRecord)


def pack(contents: Mapping[int, RecordDict | Error]) -> RecordDict:
    """One RecordDict carrying each job's content (or error), keyed by job index.

    Raises
    ------
    ConfigError
        If a job index is negative or a content is already a bundle.
    """
    out = RecordDict({BUNDLE_RECORD: ConfigRecord({"jobs": [int(j) for j in contents]})})
    for job, content in contents.items():
        if isinstance(job, bool) or not isinstance(job, int) or job < 0:
            raise ConfigError(f"job indices must be ints >= 0. Found {job!r}")
        if isinstance(content, Error):
            out[_prefix(job) + _ERROR] = ConfigRecord(
                {"code": int(content.code), "reason": str(content.reason or "")}
            )
            continue
        if is_bundle(content):
            raise ConfigError(f"job {job}'s content is itself a bundle")
        for key, record in content.items():
            out[_prefix(job) + key] = record
    return out


def unpack(content: RecordDict) -> dict[int, RecordDict | Error]:
    """The jobs' contents (or errors) of a bundle, in the bundle's job order.

    Raises
    ------
    ConfigError
        If ``content`` is not a bundle or holds a key of no listed job.
    """
    if not is_bundle(content):
        raise ConfigError("not a bundle: no 'bundle' ConfigRecord")
    marker = content[BUNDLE_RECORD]
    assert isinstance(marker, ConfigRecord)
    jobs = marker.get("jobs", [])
    if not isinstance(jobs, list) or not all(isinstance(j, int) for j in jobs):
        raise ConfigError(f"a bundle's jobs must be a list of ints. Found {jobs!r}")
    out: dict[int, RecordDict | Error] = {int(j): RecordDict() for j in jobs}
    for key, record in content.items():
        if key == BUNDLE_RECORD:
            continue
        head, sep, inner = key.partition(_SEP)
        job = int(head[1:]) if sep and head[:1] == "j" and head[1:].isdigit() else -1
        if job not in out:
            raise ConfigError(f"bundle key {key!r} belongs to no job of {jobs}")
        if inner == _ERROR and isinstance(record, ConfigRecord):
            out[job] = Error(
                code=int(record.get("code", 0)),  # type: ignore[arg-type]
                reason=str(record.get("reason", "")),
            )
            continue
        target = out[job]
        if isinstance(target, RecordDict):
            target[inner] = record
    return out


def job_message(bundle: Message, content: RecordDict) -> Message:
    """A job's message as the facility would have received it alone (same metadata).

    Built with ``Message(content=..., metadata=...)``, the constructor's own path for a
    message with given metadata (it is not in Flower's typed overloads).
    """
    message: Message = Message(content=content, metadata=bundle.metadata)  # type: ignore[call-overload]
    return message


@dataclass(frozen=True)
class Bundle:
    """A bundled message to one node and the per-job messages it carries.

    Attributes
    ----------
    message : Message
        What is pushed.
    parts : dict of int to Message
        Job index -> that job's own message (what its strategy built).
    """

    message: Message
    parts: dict[int, Message]


def bundle_messages(messages: Sequence[tuple[int, Message]]) -> list[Bundle]:
    """Group ``(job index, message)`` pairs into one bundle per node and message type.

    Raises
    ------
    ConfigError
        If a job has two messages for one node and type.
    """
    groups: dict[tuple[int, str], dict[int, Message]] = {}
    for job, msg in messages:
        key = (msg.metadata.dst_node_id, msg.metadata.message_type)
        parts = groups.setdefault(key, {})
        if job in parts:
            raise ConfigError(f"job {job} has two {key[1]} messages for node {key[0]}")
        parts[job] = msg
    bundles = []
    for (node, message_type), parts in groups.items():
        first = next(iter(parts.values()))
        content = pack({job: m.content for job, m in parts.items()})
        message = Message(
            content, dst_node_id=node, message_type=message_type, group_id=first.metadata.group_id
        )
        bundles.append(Bundle(message, parts))
    return bundles


def split_reply(bundle: Bundle, reply: Message) -> dict[int, Message]:
    """Per-job replies of a bundle's reply: each a reply to that job's own message.

    A reply that is itself an error (the whole ClientApp call failed) or that cannot be
    unpacked becomes an error reply for every job; a job missing from the reply gets none.
    """
    if reply.has_error():
        return {job: Message(reply.error, reply_to=m) for job, m in bundle.parts.items()}
    try:
        contents = unpack(reply.content)
    except ConfigError as err:
        bad = Error(code=0, reason=f"unreadable bundle reply: {err}")
        return {job: Message(bad, reply_to=m) for job, m in bundle.parts.items()}
    out: dict[int, Message] = {}
    for job, content in contents.items():
        if job in bundle.parts:
            out[job] = Message(content, reply_to=bundle.parts[job])
    return out
