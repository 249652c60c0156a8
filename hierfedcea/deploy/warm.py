"""A warm ClientApp executor: one long-lived process runs every message of its SuperNode.

Flower 1.42's SuperNode runs each message's ClientApp in a fresh process (``flwr-clientapp
--token ...``, started by its SuperExec).  For a facility that process pays, every time,
for importing torch, numba and Flower and for rebuilding what the facility memoises (its
dataset, its privacy plan, the loaded kernel): ~13 s a message here, against ~0.03 s of
work.  A SuperNode started with ``--isolation process`` leaves running the ClientApps to
an executor of one's own that talks to its Runtime API.  This is one: it claims the node's
ClientApp tasks one at a time (``AcquireTask``) and runs each *in this process* with the same
steps as Flower's ``flwr-clientapp`` (pull the task's message, context, run and FAB; call
the ClientApp; push the reply and the context back; a heartbeat while it works; an error
reply when the ClientApp raises), keeping the imported app and its memos warm from one
message to the next.

Only ClientApp tasks are claimed; messages of one node run one after the other (as one
message per node in flight, ``engine.window = 1``, wants anyway).  Run it as
``python -m hierfedcea.deploy.warm --runtime-api-address 127.0.0.1:<supernode --port>``.
It uses Flower's own runtime helpers (``flwr.supernode.runtime.run_clientapp``), hence the
pinned ``flwr < 1.43``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from logging import ERROR, INFO
from typing import Any

from flwr.app import Context, Message
from flwr.app.error import Error
from flwr.cli.install import install_from_fab
from flwr.clientapp.utils import get_load_client_app_fn
from flwr.common.constant import ErrorCode, SubStatus
from flwr.proto.runtime_pb2 import AcquireTaskRequest
from flwr.supercore import log
from flwr.supercore.constant import TaskType
from flwr.supercore.heartbeat import HeartbeatSender, make_task_heartbeat_fn_http
from flwr.supercore.interceptors import (
    RuntimeTokenHttpInterceptor,
    RuntimeVersionHttpInterceptor,
)
from flwr.supercore.retry import make_simple_http_retry_invoker
from flwr.supercore.runtime import RuntimeHttpClient
from flwr.supernode.runtime.run_clientapp import (
    pull_task_input,
    push_message,
    push_task_output,
)

__all__ = ["main", "run_task", "serve"]

ClientFn = Callable[..., Message]


def _client(address: str, interceptors: list[Any]) -> RuntimeHttpClient:
    return RuntimeHttpClient.from_server_address(
        server_address=address,
        insecure=True,  # the node's own Runtime API, on its loopback
        root_certificates=None,
        interceptors=interceptors,
        retry_invoker=make_simple_http_retry_invoker(),
    )


def run_task(address: str, token: str, apps: dict[str, ClientFn]) -> str:
    """Run one ClientApp task in this process; return its sub-status."""
    client = _client(
        address,
        [
            RuntimeVersionHttpInterceptor(component_name="flwr-clientapp"),
            RuntimeTokenHttpInterceptor(token),
        ],
    )
    heartbeat = HeartbeatSender(make_task_heartbeat_fn_http(client))
    heartbeat.start()
    message: Message | None = None
    context: Context | None = None
    reply: Message | None = None
    status, details = SubStatus.FAILED, "ClientApp task failed"
    try:
        message, context, run, fab = pull_task_input(client)
        app = apps.get(fab.hash_str)
        if app is None:
            install_from_fab(fab.content, skip_prompt=True)
            load = get_load_client_app_fn(default_app_ref="", app_path=None, multi_app=True)
            app = load(run.fab_id, run.fab_version, fab.hash_str)
            apps[fab.hash_str] = app
        reply = app(message=message, context=context)
        status, details = SubStatus.COMPLETED, ""
    except Exception as ex:  # as flwr-clientapp does: an error reply, the executor lives on
        details = f"{type(ex)}:<'{ex}'>"
        log(ERROR, "ClientApp raised an exception", exc_info=ex)
        if message is not None:
            code = ErrorCode.CLIENT_APP_RAISED_EXCEPTION
            reply = Message(Error(code=code, reason=details), reply_to=message)
    finally:
        try:
            if reply is not None and context is not None:
                push_message(client, reply, context)
            push_task_output(client, context, status, details)
        finally:
            heartbeat.stop()
            client.close()
    return str(status)


def serve(address: str, poll: float = 0.1, max_tasks: int | None = None) -> None:
    """Claim and run the node's ClientApp tasks until stopped (or ``max_tasks``)."""
    control = _client(address, [RuntimeVersionHttpInterceptor(component_name="flower-superexec")])
    apps: dict[str, ClientFn] = {}
    done = 0
    log(INFO, "warm ClientApp executor serving %s", address)
    try:
        while max_tasks is None or done < max_tasks:
            res = control.AcquireTask(
                AcquireTaskRequest(supported_task_types=[TaskType.CLIENT_APP.value])
            )
            if res.HasField("task") and res.token:
                run_task(address, res.token, apps)
                done += 1
            else:
                time.sleep(poll)
    finally:
        control.close()


def main(argv: Sequence[str] | None = None) -> None:
    """``python -m hierfedcea.deploy.warm --runtime-api-address HOST:PORT``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runtime-api-address", required=True)
    parser.add_argument("--poll", type=float, default=0.1, help="seconds between claims")
    args = parser.parse_args(argv)
    serve(args.runtime_api_address, args.poll)


if __name__ == "__main__":
    main()
