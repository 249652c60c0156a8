"""What the launcher needs to know about a ``flwr run`` command and the runs it made.

* :func:`check_flwr_run` validates a ``flwr run <app> --run-config ... --federation-config
  ...`` command line *before* anything starts: it merges the app's
  ``[tool.flwr.app.config]`` defaults with the overrides exactly as Flower parses them
  (:func:`flwr.common.config.parse_config_args`) and builds the
  :class:`~hierfedcea.config.RunConfig`, so that a bad value is refused with the key the
  user typed, before a SuperLink or Ray is started.
* :func:`list_runs` and :func:`run_failures` read the runs' status from the SuperLink
  (``flwr ls --format json``): ``flwr run --stream`` exits 0 when the ServerApp is killed,
  and without ``--stream`` whatever happens, so its exit code alone cannot be trusted.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomllib

from hierfedcea.config import RunConfig, from_run_config
from hierfedcea.errors import ConfigError, HierFedCEAError

__all__ = [
    "FlwrRunArgs",
    "check_flwr_run",
    "list_runs",
    "parse_flwr_run",
    "run_failures",
    "wait_finished",
]

#: The status of a run that ended well.
COMPLETED = "finished:completed"


@dataclass(frozen=True)
class FlwrRunArgs:
    """The parts of a ``flwr run`` command line that matter here."""

    app: Path
    run_config: tuple[str, ...]
    federation_config: tuple[str, ...]
    stream: bool


def parse_flwr_run(args: Sequence[str]) -> FlwrRunArgs | None:
    """Parse ``flwr run ...`` (``args[0]`` the flwr executable); None if it is not one."""
    if len(args) < 2 or Path(args[0]).name != "flwr" or args[1] != "run":
        return None
    app: str | None = None
    run_config: list[str] = []
    federation: list[str] = []
    stream = False
    rest = list(args[2:])
    i = 0
    while i < len(rest):
        a = rest[i]
        key, eq, value = a.partition("=")
        if key in ("--run-config", "-c", "--federation-config") and not eq:
            value = rest[i + 1] if i + 1 < len(rest) else ""
            i += 1
        if key in ("--run-config", "-c"):
            run_config.append(value)
        elif key == "--federation-config":
            federation.append(value)
        elif a == "--stream":
            stream = True
        elif not a.startswith("-") and app is None:
            app = a
        i += 1
    return FlwrRunArgs(Path(app or "."), tuple(run_config), tuple(federation), stream)


def _app_config(app: Path) -> dict[str, Any] | None:
    """The flattened ``[tool.flwr.app.config]`` of ``app``; None if it is not this app."""
    from flwr.common.config import flatten_dict

    pyproject = app / "pyproject.toml"
    if not pyproject.exists():
        return None
    data = tomllib.loads(pyproject.read_text(encoding="utf-8"))
    flwr = data.get("tool", {}).get("flwr", {}).get("app", {})
    if flwr.get("components", {}).get("serverapp") != "hierfedcea.server_app:app":
        return None
    return dict(flatten_dict(flwr.get("config", {})))


def _overrides(values: Sequence[str], what: str, cwd: Path) -> dict[str, Any]:
    from flwr.common.config import parse_config_args

    resolved = [str((cwd / v).resolve()) if v.endswith(".toml") else v for v in values]
    try:
        return dict(parse_config_args(resolved or None))
    except Exception as err:  # Flower's own message (click.ClickException, TOML errors)
        raise ConfigError(f"{what}: {getattr(err, 'message', err)}") from None


def check_flwr_run(args: Sequence[str], cwd: Path | None = None) -> RunConfig | None:
    """Validate the run configuration of a ``flwr run`` of this app before it starts.

    Returns
    -------
    RunConfig or None
        The configuration the run will have; None when ``args`` is not a ``flwr run`` of
        this app (nothing to check).

    Raises
    ------
    ConfigError
        A bad or unknown key or value (named as typed), a federation size other than
        ``num-facilities``, or an ``output-dir`` that holds a run without ``resume``.
    """
    parsed = parse_flwr_run(args)
    if parsed is None:
        return None
    cwd = Path.cwd() if cwd is None else cwd
    app = (cwd / parsed.app).resolve()
    defaults = _app_config(app)
    if defaults is None:
        return None
    overrides = _overrides(parsed.run_config, "--run-config", cwd)
    unknown = sorted(set(overrides) - set(defaults))
    if unknown:
        raise ConfigError(f"--run-config: unknown keys {unknown} (not in {app / 'pyproject.toml'})")
    cfg = from_run_config({**defaults, **overrides})
    federation = _overrides(parsed.federation_config, "--federation-config", cwd)
    nodes = federation.get("num-supernodes")
    if nodes is not None and nodes != cfg.fleet.num_facilities:
        raise ConfigError(
            f"num-facilities is {cfg.fleet.num_facilities} but --federation-config asks for "
            f"num-supernodes={nodes}; make them equal"
        )
    if cfg.output_dir:
        from hierfedcea.resume import check_output_dir

        check_output_dir((cwd / Path(cfg.output_dir).expanduser()).resolve(), cfg.resume)
    return cfg


def list_runs(env: Mapping[str, str], flwr: str, cwd: Path | None = None) -> list[dict[str, Any]]:
    """The runs the SuperLink of ``env`` knows (``flwr ls --format json``)."""
    proc = subprocess.run(
        [flwr, "ls", "--format", "json"],
        env=dict(env),
        capture_output=True,
        text=True,
        check=False,
        cwd=str(cwd) if cwd else None,
        timeout=60,
    )
    try:
        data = json.loads(proc.stdout)
    except json.JSONDecodeError:
        raise HierFedCEAError(
            f"flwr ls failed (exit {proc.returncode}): {proc.stderr.strip()[-500:]}"
        ) from None
    runs = data.get("runs", []) if isinstance(data, dict) else []
    return [r for r in runs if isinstance(r, dict)]


def run_failures(runs: Sequence[Mapping[str, Any]]) -> list[str]:
    """A line per run that did not complete: its id, status and Flower's details."""
    return [
        f"run {r.get('run-id')}: {r.get('status')} {r.get('status-details') or ''}".strip()
        for r in runs
        if str(r.get("status", "")).lower() != COMPLETED
    ]


def wait_finished(
    env: Mapping[str, str], flwr: str, run_ids: Sequence[str] | None = None, poll: float = 2.0
) -> list[dict[str, Any]]:
    """Wait until the runs (all, or ``run_ids``) have finished; return them."""
    while True:
        runs = [r for r in list_runs(env, flwr) if run_ids is None or r.get("run-id") in run_ids]
        if all(str(r.get("status", "")).startswith("finished") for r in runs):
            return runs
        time.sleep(poll)
