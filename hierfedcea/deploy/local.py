"""A real Flower deployment on loopback: a SuperLink, N SuperNodes, TLS and node authentication.

:class:`LocalDeployment` does what an operator does on separate machines, on one:

1. makes a throwaway CA and the SuperLink's certificate (:mod:`hierfedcea.deploy.certs`);
2. starts ``flower-superlink`` with TLS (``--ssl-ca-certfile``, ``--ssl-certfile``,
   ``--ssl-keyfile``), ``--enable-supernode-auth`` and a database, on a free port;
3. writes the CLI's connection (``[superlink.local]`` in ``$FLWR_HOME/config.toml``: address
   and ``root-certificates``) and registers every SuperNode's public key with
   ``flwr supernode register`` (with authentication on, the SuperLink accepts only
   registered nodes);
4. starts N ``flower-supernode`` s, each with its own ``FLWR_HOME`` and store directory (its
   "disk"), ``--root-certificates`` (it verifies the SuperLink), its private key
   (``--auth-supernode-private-key``) and its facility in ``--node-config``
   (``facility-index``, ``num-partitions``, ``store-dir``); with ``warm`` (default) each
   runs ``--isolation process`` next to a warm ClientApp executor
   (:mod:`hierfedcea.deploy.warm`), else Flower's one process per message;
5. runs the app with ``flwr run <app> local --stream`` and reads the run's status
   (``flwr ls``) for the exit code;
6. stops everything it started (process groups, then whatever carries its launch tag).

Every process gets the node's cache directories (:mod:`hierfedcea.caches`): the compiled
kernel is not compiled again per process.  ``tls=False`` runs everything ``--insecure``
(then without node authentication, which Flower allows only over TLS).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import ssl
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from hierfedcea.caches import CACHE_DIR_VARIABLE, NUMBA_CACHE_VARIABLE, node_cache_dir
from hierfedcea.deploy.certs import NodeKey, TLSFiles, make_node_key, make_tls
from hierfedcea.errors import HierFedCEAError
from hierfedcea.flwr_cli import list_runs, run_failures, wait_finished
from hierfedcea.launch import console_script, free_port, toml_overrides
from hierfedcea.processes import TAG_VARIABLE, end_tagged, new_tag

__all__ = ["CONNECTION", "LocalDeployment", "Node"]

#: Name of the SuperLink connection in the CLI's config.toml.
CONNECTION = "local"
_STARTUP_TIMEOUT_S = 60.0


@dataclass
class Node:
    """One SuperNode (and its warm executor) of the deployment."""

    index: int
    directory: Path
    port: int
    key: NodeKey | None = None
    processes: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def alive(self) -> bool:
        """Whether its SuperNode process runs."""
        return bool(self.processes) and self.processes[0].poll() is None


@dataclass
class LocalDeployment:
    """A SuperLink and ``num_nodes`` SuperNodes on loopback (see the module docstring).

    Parameters
    ----------
    root : Path
        Working directory: certificates, the SuperLink's database and log, each node's
        ``FLWR_HOME``, store and log.
    num_nodes : int
        SuperNodes (facilities ``0 .. num_nodes - 1``).
    tls : bool
        TLS between nodes and SuperLink, and SuperNode authentication.
    warm : bool
        A warm ClientApp executor per node (else a fresh process per message).
    cache_dir : Path, optional
        The nodes' cache directory (default the machine's, :func:`node_cache_dir`).
    """

    root: Path
    num_nodes: int
    tls: bool = True
    warm: bool = True
    cache_dir: Path | None = None
    port: int = field(default=0, init=False)
    tag: str = field(default_factory=new_tag, init=False)
    certs: TLSFiles | None = field(default=None, init=False)
    nodes: list[Node] = field(default_factory=list, init=False)
    _link: subprocess.Popen[bytes] | None = field(default=None, init=False, repr=False)
    _logs: list[IO[bytes]] = field(default_factory=list, init=False, repr=False)

    # ------------------------------------------------------------------ environment
    @property
    def control_home(self) -> Path:
        """``FLWR_HOME`` of the operator's ``flwr`` CLI."""
        return self.root / "control"

    def env(self, flwr_home: Path | None = None) -> dict[str, str]:
        """Environment of a process of this deployment (tagged, caches, no installs)."""
        cache = self.cache_dir or node_cache_dir()
        env = os.environ.copy()
        env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
        env.update(
            {
                "FLWR_HOME": str(flwr_home or self.control_home),
                "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION": "1",
                "FLWR_DISABLE_UPDATE_CHECK": "1",
                "PYTHONUNBUFFERED": "1",
                TAG_VARIABLE: self.tag,
                NUMBA_CACHE_VARIABLE: str(cache / "numba"),
                CACHE_DIR_VARIABLE: str(cache),
            }
        )
        return env

    def _spawn(
        self, command: Sequence[str], log: Path, env: Mapping[str, str]
    ) -> subprocess.Popen[bytes]:
        log.parent.mkdir(parents=True, exist_ok=True)
        fh = log.open("ab")
        self._logs.append(fh)
        return subprocess.Popen(
            list(command),
            env=dict(env),
            stdout=fh,
            stderr=subprocess.STDOUT,
            start_new_session=True,  # its own group: stopped as a whole
        )

    def _flwr(self, *args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
        proc = subprocess.run(
            [console_script("flwr"), *args],
            env=self.env(),
            capture_output=True,
            text=True,
            check=False,
            timeout=120,
        )
        if check and proc.returncode != 0:
            raise HierFedCEAError(
                f"flwr {' '.join(args)} failed ({proc.returncode}): "
                f"{(proc.stdout + proc.stderr).strip()[-800:]}"
            )
        return proc

    # ------------------------------------------------------------------ start
    def start(self) -> LocalDeployment:
        """Start the SuperLink, register and start the nodes, wait until all are online."""
        self.root = Path(self.root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        link = self.root / "superlink"
        command = [
            console_script("flower-superlink"),
            "--isolation",
            "subprocess",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--database",
            str(link / "state.db"),
            "--disable-runtime-dependency-installation",
        ]
        if self.tls:
            self.certs = make_tls(self.root / "certs")
            command += [
                "--ssl-ca-certfile",
                str(self.certs.ca_cert),
                "--ssl-certfile",
                str(self.certs.server_cert),
                "--ssl-keyfile",
                str(self.certs.server_key),
                "--enable-supernode-auth",
            ]
        else:
            command.append("--insecure")
        self._link = self._spawn(command, link / "superlink.log", self.env(link / "flwr-home"))
        self._wait_healthy()
        self._write_connection()
        for i in range(self.num_nodes):
            self.nodes.append(self._start_node(i))
        self.wait_nodes(self.num_nodes)
        return self

    def _wait_healthy(self) -> None:
        scheme = "https" if self.tls else "http"
        context = None
        if self.certs is not None:
            context = ssl.create_default_context(cafile=str(self.certs.ca_cert))
        deadline = time.monotonic() + _STARTUP_TIMEOUT_S
        assert self._link is not None
        while time.monotonic() < deadline:
            if self._link.poll() is not None:
                raise HierFedCEAError(
                    f"flower-superlink exited ({self._link.returncode}); see "
                    f"{self.root / 'superlink' / 'superlink.log'}"
                )
            with contextlib.suppress(urllib.error.URLError, OSError):
                url = f"{scheme}://127.0.0.1:{self.port}/health"
                with urllib.request.urlopen(url, timeout=1.0, context=context) as r:
                    if r.status == 200:
                        return
            time.sleep(0.2)
        raise HierFedCEAError(f"flower-superlink did not become healthy in {_STARTUP_TIMEOUT_S} s")

    def _write_connection(self) -> None:
        self.control_home.mkdir(parents=True, exist_ok=True)
        lines = [
            "[superlink]",
            f'default = "{CONNECTION}"',
            "",
            f"[superlink.{CONNECTION}]",
            f'address = "127.0.0.1:{self.port}"',
        ]
        if self.certs is not None:
            lines.append(f"root-certificates = {json.dumps(str(self.certs.ca_cert))}")
        else:
            lines.append("insecure = true")
        (self.control_home / "config.toml").write_text("\n".join(lines) + "\n", encoding="utf-8")

    def _start_node(self, index: int, register: bool = True) -> Node:
        directory = self.root / f"node-{index}"
        node = Node(index, directory, free_port())
        store = directory / "store"
        store.mkdir(parents=True, exist_ok=True)
        node_config = (
            f"facility-index={index} num-partitions={self.num_nodes} "
            f"store-dir={json.dumps(str(store))}"
        )
        command = [
            console_script("flower-supernode"),
            "--superlink",
            f"127.0.0.1:{self.port}",
            "--node-config",
            node_config,
            "--port",
            str(node.port),
            "--isolation",
            "process" if self.warm else "subprocess",
        ]
        if self.certs is not None:
            node.key = make_node_key(directory / "keys", "supernode")
            if register:
                self._flwr("supernode", "register", str(node.key.public), CONNECTION)
            command += [
                "--root-certificates",
                str(self.certs.ca_cert),
                "--auth-supernode-private-key",
                str(node.key.private),
            ]
        else:
            command.append("--insecure")
        env = self.env(directory / "flwr-home")
        node.processes.append(self._spawn(command, directory / "supernode.log", env))
        if self.warm:
            warm = [
                sys.executable,
                "-m",
                "hierfedcea.deploy.warm",
                "--runtime-api-address",
                f"127.0.0.1:{node.port}",
            ]
            node.processes.append(self._spawn(warm, directory / "clientapp.log", env))
        return node

    def add_node(self, *, register: bool = True) -> Node:
        """Start one more SuperNode.

        With ``register=False`` its key is one the SuperLink does not know, which node
        authentication must refuse.
        """
        node = self._start_node(len(self.nodes), register=register)
        self.nodes.append(node)
        return node

    def online(self) -> int:
        """SuperNodes the SuperLink reports online."""
        proc = self._flwr("supernode", "list", CONNECTION, "--format", "json", check=False)
        try:
            data: Any = json.loads(proc.stdout)
        except json.JSONDecodeError:
            return 0
        nodes = data.get("nodes", []) if isinstance(data, dict) else []
        return sum(1 for n in nodes if "online" in str(n.get("status", "")).lower())

    def wait_nodes(self, count: int, timeout: float = _STARTUP_TIMEOUT_S) -> None:
        """Wait until ``count`` SuperNodes are online."""
        deadline = time.monotonic() + timeout
        while self.online() < count:
            dead = [n.index for n in self.nodes if not n.alive()]
            if dead:
                raise HierFedCEAError(f"SuperNodes {dead} exited; see their logs in {self.root}")
            if time.monotonic() > deadline:
                raise HierFedCEAError(f"{count} SuperNodes not online after {timeout:.0f} s")
            time.sleep(0.5)

    # ------------------------------------------------------------------ run
    def run(
        self,
        app_dir: Path,
        run_config: Mapping[str, bool | int | float | str],
        *,
        log_path: Path | None = None,
        echo: bool = True,
    ) -> int:
        """``flwr run <app_dir> local --stream``; 1 if it exits 0 but the run did not complete."""
        overrides = toml_overrides(run_config, self.root / "run-overrides.toml")
        command = [
            console_script("flwr"),
            "run",
            str(Path(app_dir).resolve()),
            CONNECTION,
            "--stream",
            "--run-config",
            str(overrides),
        ]
        before = {r.get("run-id") for r in list_runs(self.env(), console_script("flwr"))}
        with contextlib.ExitStack() as stack:
            log = stack.enter_context(log_path.open("w")) if log_path else None
            proc = subprocess.Popen(
                command,
                env=self.env(),
                cwd=str(app_dir),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            assert proc.stdout is not None
            for line in proc.stdout:
                if echo:
                    sys.stdout.write(line)
                if log is not None:
                    log.write(line)
            code = proc.wait()
        if code != 0:
            return code
        flwr = console_script("flwr")
        new = [
            r.get("run-id") for r in list_runs(self.env(), flwr) if r.get("run-id") not in before
        ]
        failures = run_failures(wait_finished(self.env(), flwr, [str(r) for r in new]))
        for line in failures or ([] if new else ["no run was started"]):
            print(f"hierfedcea.deploy: {line}", file=sys.stderr)
        return 1 if failures or not new else 0

    # ------------------------------------------------------------------ stop
    def kill_node(self, index: int) -> None:
        """Kill SuperNode ``index`` (and its executor) for good, as a crash would."""
        for proc in self.nodes[index].processes:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)

    def stop(self) -> None:
        """Stop every process of the deployment (see the module docstring)."""
        groups = [p for n in self.nodes for p in n.processes]
        if self._link is not None:
            groups.append(self._link)
        for proc in groups:
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 15
        for proc in groups:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5)
        end_tagged(self.tag)
        for fh in self._logs:
            fh.close()
        self._logs.clear()

    def __enter__(self) -> LocalDeployment:
        try:
            return self.start()
        except BaseException:
            self.stop()
            raise

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
