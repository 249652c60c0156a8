"""An in-process Flower Grid: runs a ClientApp for each node in this process.

For fast tests and debugging of strategies and ClientApps without Ray or a SuperLink.
Each node has its own :class:`flwr.app.Context` (node config with ``partition-id`` and
``num-partitions`` as in simulation, and a persistent ``state``), so client state carries
over between rounds exactly as in Flower's simulation engine. Messages are answered in
push order; a ClientApp that raises yields an error reply (as in Flower); the ``tamper`` hook
lets tests lose or corrupt replies.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from flwr.app import Context, Error, Message, RecordDict
from flwr.clientapp import ClientApp
from flwr.serverapp import Grid
from flwr.supercore.run import Run
from flwr.supercore.task_identity import TaskIdentity

__all__ = ["CLIENT_APP_RAISED_EXCEPTION", "InProcessGrid"]

#: Error code of a reply whose ClientApp raised (Flower uses its own codes; any int works).
CLIENT_APP_RAISED_EXCEPTION = 1

ClientFn = Callable[[Message, Context], Message]


def _ensure_task_identity() -> None:
    """Flower's Message() needs the process's task identity; a ServerApp process has one."""
    for attr, value in (("_run_id", 1), ("_node_id", 0), ("_task_id", 1)):
        if getattr(TaskIdentity, attr) is None:
            setattr(TaskIdentity, attr, value)


class InProcessGrid(Grid):
    """A Grid whose nodes are ClientApp calls in this process.

    Parameters
    ----------
    client : ClientApp or callable
        ``client(message, context) -> reply`` for every node.
    num_nodes : int
        Nodes ``1..num_nodes`` (partition ids ``0..num_nodes-1``).
    run_config : mapping
        The run's ``run_config`` (what ``context.run_config`` holds on every node).
    node_configs : mapping of int to mapping, optional
        Extra node config per node id.
    tamper : callable, optional
        ``tamper(node_id, reply) -> reply or None`` applied to each reply (None drops it).
    """

    def __init__(
        self,
        client: ClientApp | ClientFn,
        num_nodes: int,
        run_config: Mapping[str, Any] | None = None,
        node_configs: Mapping[int, Mapping[str, Any]] | None = None,
        tamper: Callable[[int, Message], Message | None] | None = None,
    ) -> None:
        _ensure_task_identity()
        self.client = client
        self.tamper = tamper
        self.contexts: dict[int, Context] = {}
        for partition in range(num_nodes):
            node_id = partition + 1
            node_config: dict[str, Any] = {"partition-id": partition, "num-partitions": num_nodes}
            node_config.update((node_configs or {}).get(node_id, {}))
            self.contexts[node_id] = Context(
                run_id=1,
                node_id=node_id,
                node_config=node_config,
                state=RecordDict(),
                run_config=dict(run_config or {}),
            )
        self._replies: dict[str, Message] = {}
        self._run = Run.create_empty(run_id=1)
        self.pushed: list[Message] = []

    # Grid API ---------------------------------------------------------------------------
    def set_run(self, run: Run) -> None:
        """Set the run (kept for API compatibility)."""
        self._run = run

    @property
    def run(self) -> Run:
        """The run."""
        return self._run

    def create_message(
        self,
        content: RecordDict,
        message_type: str,
        dst_node_id: int,
        group_id: str,
        ttl: float | None = None,
    ) -> Message:
        """Create a message (deprecated in Flower; kept for the abstract API)."""
        return Message(content, dst_node_id, message_type, ttl=ttl, group_id=group_id)

    def get_node_ids(self) -> Iterable[int]:
        """Node ids ``1..num_nodes``."""
        return list(self.contexts)

    def push_messages(self, messages: Iterable[Message]) -> Iterable[str]:
        """Deliver each message to its node's ClientApp now; keep the reply for pulling."""
        ids: list[str] = []
        for msg in messages:
            if msg.metadata.dst_node_id not in self.contexts:
                continue
            msg.metadata.__dict__["_message_id"] = str(uuid.uuid4())
            self.pushed.append(msg)
            context = self.contexts[msg.metadata.dst_node_id]
            try:
                reply = self.client(msg, context)
            except Exception as err:  # as Flower does: a failing ClientApp sends an error reply
                reply = Message(
                    Error(code=CLIENT_APP_RAISED_EXCEPTION, reason=repr(err)), reply_to=msg
                )
            if self.tamper is not None:
                tampered = self.tamper(msg.metadata.dst_node_id, reply)
                if tampered is None:
                    ids.append(msg.metadata.message_id)
                    continue
                reply = tampered
            self._replies[msg.metadata.message_id] = reply
            ids.append(msg.metadata.message_id)
        return ids

    def pull_messages(self, message_ids: Iterable[str]) -> Iterable[Message]:
        """Replies to the given message ids that exist."""
        return [self._replies.pop(i) for i in list(message_ids) if i in self._replies]

    def send_and_receive(
        self, messages: Iterable[Message], *, timeout: float | None = None
    ) -> Iterable[Message]:
        """Push and pull at once (everything is answered synchronously)."""
        return self.pull_messages(list(self.push_messages(messages)))
