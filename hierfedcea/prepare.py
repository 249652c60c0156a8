"""The run's preparation phase: every facility builds its data and loads the simulator.

Before round 1 the ServerApp sends each facility one query carrying ``prepare-jobs`` (the
number of jobs); the facility builds its local data for every job (into the machine's
dataset cache, :mod:`hierfedcea.clients.datacache`) and runs a one-step simulation, which
loads the compiled kernel from its cache (:mod:`hierfedcea.sim._jit`) - or compiles it on
a machine that never ran it.  In simulation the queries reach every Ray worker, so the
workers also import the app here.  Without this, round 1 pays for all of it and is
tens of times longer than the rounds after it.  The phase is timed and reported on its
own (``prepare_s`` in ``run.json``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from logging import INFO

from flwr.app import ConfigRecord, Message, MessageType, RecordDict
from flwr.supercore import log

#: ``exchange(messages) -> {sent message id: reply}``, e.g. a bound
#: :meth:`hierfedcea.engine.MultiplexRunner.exchange`, which reports its progress.
Exchange = Callable[[Sequence[Message]], Mapping[str, Message]]

__all__ = ["prepare_facilities"]


def prepare_facilities(
    exchange: Exchange,
    nodes: list[int],
    num_jobs: int,
) -> tuple[float, int]:
    """Prepare every node's facility; return (seconds, facilities that answered).

    ``exchange`` pushes the queries and collects the replies (with the runner's timeout and
    progress display).
    """
    t0 = time.perf_counter()
    config = ConfigRecord({"job-index": 0, "server-round": 0, "prepare-jobs": num_jobs})
    messages = [
        Message(
            content=RecordDict({"config": config}), message_type=MessageType.QUERY, dst_node_id=n
        )
        for n in nodes
    ]
    log(INFO, "hierfedcea: preparing %d facilities (data, simulator)", len(nodes))
    replies = exchange(messages)
    done = sum(1 for r in replies.values() if not r.has_error())
    seconds = time.perf_counter() - t0
    log(INFO, "hierfedcea: preparation %.1f s (%d/%d facilities)", seconds, done, len(nodes))
    return seconds, done
