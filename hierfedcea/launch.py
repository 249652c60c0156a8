"""Launch ``flwr run`` simulations on a private, loopback SuperLink that we stop by pid.

``flwr run`` starts a detached local SuperLink that outlives the run.
:class:`LocalSuperLink` starts that SuperLink itself — the same command ``flwr`` would run,
on ports of our choosing and under a ``FLWR_HOME`` of our choosing — so that ``flwr run``
finds it already up and uses it, and we can stop exactly the process we started.
:func:`flwr_run` then runs the app with runtime dependency installation disabled (so nothing
is downloaded at run time) and a TOML file of run-config overrides.

Exit codes tell the truth: ``flwr run --stream`` exits 0 when the ServerApp is killed (and
without ``--stream`` whatever happens), so after it returns the run's status is read from
the SuperLink (:mod:`hierfedcea.flwr_cli`) and a run that did not complete gives a non-zero
code.  A run configuration is validated before the SuperLink starts.  Stopping ends the
SuperLink's process group and then every process that carries this launch's tag in its
environment (:mod:`hierfedcea.processes`: Ray's agents leave the group).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TextIO

from hierfedcea.config import toml_scalar
from hierfedcea.console import relay
from hierfedcea.errors import ConfigError, HierFedCEAError
from hierfedcea.flwr_cli import check_flwr_run, list_runs, run_failures, wait_finished
from hierfedcea.processes import (
    TAG_VARIABLE,
    Stopped,
    command_of,
    descendants,
    end_processes,
    end_tagged,
    new_tag,
    signals_deferred,
    signals_raise,
    tagged_processes,
)

#: The processes that run a ServerApp (Flower 1.42's simulation runs it in-process).
_SERVER_APP_COMMANDS = frozenset({"flwr-simulation", "flwr-serverapp"})

__all__ = [
    "LocalSuperLink",
    "console_script",
    "flwr_env",
    "flwr_run",
    "free_port",
    "toml_overrides",
]

_STARTUP_TIMEOUT_S = 30.0


def free_port() -> int:
    """Return a TCP port on 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def console_script(name: str) -> str:
    """Path of a console script of the running interpreter's environment."""
    candidate = Path(sys.executable).with_name(name)
    if candidate.exists():
        return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise HierFedCEAError(f"cannot find {name!r} next to {sys.executable} or on PATH")
    return found


def flwr_env(flwr_home: Path, http_port: int, control_port: int) -> dict[str, str]:
    """Environment for ``flwr`` commands that talk to our SuperLink."""
    env = os.environ.copy()
    # the SuperLink starts flower-superexec (and that the simulation) by name: this
    # interpreter's scripts must come first on PATH, whatever the caller's PATH is
    scripts = str(Path(sys.executable).parent)
    env["PATH"] = os.pathsep.join([scripts, env.get("PATH", "")])
    env.update(
        {
            "FLWR_HOME": str(flwr_home),
            "FLWR_LOCAL_SUPERLINK_HTTP_API_PORT": str(http_port),
            "FLWR_LOCAL_CONTROL_API_PORT": str(control_port),
            "FLWR_DISABLE_RUNTIME_DEPENDENCY_INSTALLATION": "1",
            "FLWR_DISABLE_UPDATE_CHECK": "1",
            "RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO": "0",
            "PYTHONUNBUFFERED": "1",
        }
    )
    return env


@dataclass
class LocalSuperLink:
    """A simulation SuperLink on loopback, started and stopped by this object.

    Parameters
    ----------
    flwr_home : Path
        ``FLWR_HOME`` for the SuperLink and for the ``flwr`` CLI talking to it.
    http_port, control_port : int
        Loopback ports (0: pick free ones).
    """

    flwr_home: Path
    http_port: int = 0
    control_port: int = 0
    process: subprocess.Popen[bytes] | None = field(default=None, init=False, repr=False)
    tag: str = field(default_factory=new_tag, init=False)

    def __post_init__(self) -> None:
        self.flwr_home = Path(self.flwr_home).resolve()
        self.http_port = self.http_port or free_port()
        self.control_port = self.control_port or free_port()

    @property
    def env(self) -> dict[str, str]:
        """Environment for ``flwr`` commands that should use this SuperLink (tagged)."""
        env = flwr_env(self.flwr_home, self.http_port, self.control_port)
        env[TAG_VARIABLE] = self.tag
        return env

    @property
    def log_file(self) -> Path:
        """The SuperLink's own log."""
        return self.flwr_home / "local-superlink" / "superlink.log"

    def _healthy(self) -> bool:
        try:
            with urllib.request.urlopen(
                f"http://127.0.0.1:{self.http_port}/health", timeout=1.0
            ) as r:
                return bool(r.status == 200)
        except (urllib.error.URLError, OSError):
            return False

    def start(self) -> LocalSuperLink:
        """Start the SuperLink and wait until it answers its health check."""
        self.log_file.parent.mkdir(parents=True, exist_ok=True)
        command = [
            console_script("flower-superlink"),
            "--insecure",
            "--simulation",
            "--isolation",
            "subprocess",
            "--control-api-address",
            f"127.0.0.1:{self.control_port}",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.http_port),
            "--log-file",
            str(self.log_file),
            "--database",
            str(self.log_file.parent / "state.db"),
        ]
        self.process = subprocess.Popen(
            command,
            env=self.env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: stop() ends it and its children
        )
        try:
            self._wait_healthy()
        except BaseException:  # unhealthy, or a stop signal while waiting: __exit__ won't run
            self.stop()
            raise
        return self

    def _wait_healthy(self) -> None:
        assert self.process is not None
        deadline = time.monotonic() + _STARTUP_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise HierFedCEAError(
                    f"flower-superlink exited with code {self.process.returncode}; "
                    f"see {self.log_file}"
                )
            if self._healthy():
                return
            time.sleep(0.1)
        raise HierFedCEAError(f"flower-superlink did not become healthy in {_STARTUP_TIMEOUT_S} s")

    def stop(self) -> None:
        """Stop the SuperLink's process group, then every process carrying our tag.

        The group (the pid we started: ``start_new_session``) holds the SuperLink, its
        SuperExec and the simulation; Ray's agents may have left it, so whatever carries
        this launch's tag is ended too (:func:`hierfedcea.processes.end_tagged`).  The
        processes that run the app go first, with 1 s of grace: a stop is a stop, not the
        end of the run (resume it with ``resume=true``).  A stop signal arriving meanwhile
        is held back until everything is ended (:func:`hierfedcea.processes.signals_deferred`).
        """
        with signals_deferred():
            self._stop()

    def _stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            pgid = self.process.pid
            # first what runs the app: given SIGTERM, a simulation waits for its ServerApp
            # to finish the run (seconds to hours), and everything the run writes is
            # crash-safe and resumable. The ServerApp's process goes at once (SIGKILL), so
            # that it cannot record a round whose workers died under it as done; then the
            # rest (Ray, the SuperExec) with 1 s of grace
            tagged = tagged_processes(self.tag)
            app = [p for p in dict.fromkeys([*tagged, *descendants([pgid, *tagged])]) if p != pgid]
            for pid in app:
                if any(Path(a).name in _SERVER_APP_COMMANDS for a in command_of(pid)[:2]):
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.kill(pid, signal.SIGKILL)
            end_processes(app, grace=1.0)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pgid, signal.SIGTERM)
            try:
                self.process.wait(timeout=15)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(pgid, signal.SIGKILL)
                self.process.wait(timeout=15)
            # children (superexec, simulation) share the group; make sure none is left
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pgid, signal.SIGKILL)
        end_tagged(self.tag)

    def run_failures(self, run_ids: Sequence[str] | None = None) -> list[str]:
        """Why runs on this SuperLink did not complete (empty: all completed).

        Waits for them to finish first (a ``flwr run`` without ``--stream`` returns at once).
        """
        flwr = console_script("flwr")
        return run_failures(wait_finished(self.env, flwr, run_ids))

    def run_ids(self) -> list[str]:
        """Ids of the runs this SuperLink knows."""
        return [str(r.get("run-id")) for r in list_runs(self.env, console_script("flwr"))]

    def __enter__(self) -> LocalSuperLink:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def toml_overrides(run_config: Mapping[str, bool | int | float | str], path: Path) -> Path:
    """Write flat run-config overrides as a TOML file ``flwr run --run-config`` accepts."""
    lines = [f'"{k}" = {toml_scalar(v)}' for k, v in sorted(run_config.items())]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def flwr_run(
    app_dir: Path,
    *,
    superlink: LocalSuperLink,
    run_config: Mapping[str, bool | int | float | str],
    num_supernodes: int,
    num_cpus_per_client: int | None = 1,
    extra_federation_config: Sequence[str] = (),
    log_path: Path | None = None,
    echo: bool = True,
) -> int:
    """Run ``flwr run <app_dir> --stream`` against ``superlink``; return an exit code.

    The code is ``flwr run``'s, or 1 if it was 0 but the run did not complete (the
    ServerApp raised or was killed; the reason is written to the log).

    Parameters
    ----------
    app_dir : Path
        Directory holding the app's ``pyproject.toml``.
    superlink : LocalSuperLink
        A started SuperLink.
    run_config : mapping
        Flat run-config overrides (see :func:`hierfedcea.config.to_run_config`).
    num_supernodes : int
        Size of the simulated federation.
    num_cpus_per_client : int or None
        CPUs Ray reserves per ClientApp actor (1 gives two actors on a 2-core machine;
        None keeps Flower's default of 2).
    extra_federation_config : sequence of str
        More ``key=value`` federation settings.
    log_path : Path, optional
        Also write the streamed log here.
    echo : bool
        Print the streamed log lines.
    """
    overrides = toml_overrides(run_config, superlink.flwr_home / "run-overrides.toml")
    settings = [f"num-supernodes={int(num_supernodes)}", *extra_federation_config]
    if num_cpus_per_client is not None:
        settings.append(f"client-resources-num-cpus={int(num_cpus_per_client)}")
    federation = " ".join(settings)
    command = [
        console_script("flwr"),
        "run",
        str(Path(app_dir).resolve()),
        "--stream",
        "--federation-config",
        federation,
        "--run-config",
        str(overrides),
    ]
    before = set(superlink.run_ids())
    with _maybe_open(log_path) as log:
        code = _relayed(command, superlink.env, cwd=str(app_dir), log=log, echo=echo)
        if code != 0:
            return code
        new = [r for r in superlink.run_ids() if r not in before]
        failures = superlink.run_failures(new) if new else ["no run was started"]
        for line in failures:
            message = f"hierfedcea.launch: {line}\n"
            sys.stderr.write(message)
            if log is not None:
                log.write(message)
        return 1 if failures else 0


@contextlib.contextmanager
def _maybe_open(path: Path | None) -> Iterator[TextIO | None]:
    if path is None:
        yield None
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", encoding="utf-8") as fh:
        yield fh


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m hierfedcea.launch <command ...>``: run a command against a private SuperLink.

    A ``flwr run`` of this app has its run configuration validated first (exit 2 on a bad
    one, before anything starts).  Then a simulation SuperLink is started on free loopback
    ports under a temporary ``FLWR_HOME`` (or ``$HIERFEDCEA_FLWR_HOME``), ``command`` runs
    with the environment that makes ``flwr`` use it (and never install dependencies at run
    time), and everything is stopped — on SIGINT / SIGTERM / SIGHUP too.  Returns the command's exit
    code, or 1 if it was 0 but a run on the SuperLink did not complete.
    """
    import tempfile

    args = list(sys.argv[1:] if argv is None else argv)
    if not args:
        print("usage: python -m hierfedcea.launch <command ...>", file=sys.stderr)
        return 2
    is_flwr = args[0] == "flwr"
    if is_flwr:
        args[0] = console_script("flwr")
    try:
        check_flwr_run(args)
    except ConfigError as err:
        print(f"hierfedcea.launch: refused before starting: {err}", file=sys.stderr)
        return 2
    home_env = os.environ.get("HIERFEDCEA_FLWR_HOME")
    with contextlib.ExitStack() as stack:
        stack.enter_context(signals_raise())
        home = (
            Path(home_env)
            if home_env
            else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="flwr-home-")))
        )
        link = stack.enter_context(LocalSuperLink(home))
        try:
            if is_flwr:
                code = _relayed(args, link.env)
            else:
                code = subprocess.run(args, env=link.env, check=False).returncode
            if code != 0:
                return code
            failures = link.run_failures()
        except HierFedCEAError as err:  # e.g. the SuperLink died with the run
            print(f"hierfedcea.launch: cannot read the run's status: {err}", file=sys.stderr)
            return 1
        except Stopped as stop:  # leaving the with block stops everything we started
            print(f"hierfedcea.launch: stopped by signal {stop.signum}", file=sys.stderr)
            return stop.exit_code
        for line in failures:
            print(f"hierfedcea.launch: {line}", file=sys.stderr)
        return 1 if failures else 0


def _relayed(
    args: Sequence[str],
    env: Mapping[str, str],
    *,
    cwd: str | None = None,
    log: TextIO | None = None,
    echo: bool = True,
) -> int:
    """Run ``args``; show its output (:func:`hierfedcea.console.relay`), copy it to ``log``."""
    proc = subprocess.Popen(
        list(args),
        env=dict(env),
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
    )
    assert proc.stdout is not None
    if echo:  # a progress bar on a terminal, the lines as they are otherwise
        relay(proc.stdout, log=log)
    else:
        for line in proc.stdout:
            if log is not None:
                log.write(line)
    return proc.wait()


if __name__ == "__main__":
    raise SystemExit(main())
