"""A run's configuration and the one converter to and from Flower's flat ``run_config``.

Flat keys are the dataclass path in kebab case (``training.local-steps``), except the
top-level keys the Flower app exposes: ``num-server-rounds``, ``num-facilities``, ``seed``,
``strategy``, ``protocol`` and ``output-dir``; the strategy's own parameters live under
``aggregation.``.  The keys a protocol governs (:mod:`hierfedcea.config.protocol`) are
``""`` in a flat config when they take the protocol's value.
The ``[tool.flwr.app.config]`` table of ``pyproject.toml`` is ``to_run_config(RunConfig())``
(:func:`sync_pyproject` writes it; a test keeps them equal).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar, Union

from hierfedcea.config.protocol import PROTOCOLS, TestbedConfig, resolve, sparse
from hierfedcea.config.sections import (
    AttackConfig,
    ColdStartConfig,
    EngineConfig,
    EvalConfig,
    FleetConfig,
    StrategyConfig,
    TrainingConfig,
    require,
)
from hierfedcea.core.bounds import InfluenceBounds
from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import PrivacyConfig

__all__ = [
    "RunConfig",
    "coerce",
    "construct",
    "field_types",
    "flower_config_table",
    "from_run_config",
    "job_overrides",
    "sync_pyproject",
    "to_run_config",
    "toml_scalar",
    "with_overrides",
]


@dataclass(frozen=True)
class RunConfig:
    """One run: a strategy on a fleet for a number of rounds.

    Parameters
    ----------
    num_server_rounds : int
        Federated rounds T.
    seed : int
        Root seed: fleet, data, model initialisation and noise all derive from it.
    output_dir : str
        Directory for per-round and final JSON; empty: ``outputs/<strategy>-seed<seed>``.
    jobs : str
        JSON list of override mappings; each runs as its own job, multiplexed in one Flower
        run (empty: the run is one job).
    protocol : str
        ``paper`` or ``credible`` (:mod:`hierfedcea.config.protocol`, ``docs/protocol.md``):
        the preset of the governed keys.  In Python the sections hold the resolved values;
        build a protocol's configuration with ``with_overrides(RunConfig(), {"protocol":
        "credible"})`` (or the flat ``run_config``), which applies its preset.
    resume : bool
        Continue the run already in ``output_dir`` from its last checkpoint (a run that was
        killed): no round lost or repeated in ``rounds.jsonl``; the facilities restore their
        own state from their stores.  False refuses an ``output_dir`` that holds a run.
    """

    num_server_rounds: int = 100
    seed: int = 0
    output_dir: str = ""
    jobs: str = ""
    protocol: str = "paper"
    testbed: TestbedConfig = field(default_factory=TestbedConfig)
    resume: bool = False
    fleet: FleetConfig = field(default_factory=FleetConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    strategy: StrategyConfig = field(default_factory=StrategyConfig)
    privacy: PrivacyConfig = field(default_factory=PrivacyConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    attack: AttackConfig = field(default_factory=AttackConfig)
    coldstart: ColdStartConfig = field(default_factory=ColdStartConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)
    #: bounded influence of one reply on HierFedCEA's tiers (:mod:`hierfedcea.core.bounds`)
    bounds: InfluenceBounds = field(default_factory=InfluenceBounds)

    def __post_init__(self) -> None:
        for path, value in _walk(self).items():
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"{_flat_key(path)} must be finite. Found {value!r}")
        require(
            not self.resume or bool(self.output_dir),
            "resume needs the output-dir of the run to continue. Found output-dir ''",
        )
        require(
            self.num_server_rounds >= 1,
            f"num_server_rounds must be >= 1. Found {self.num_server_rounds!r}",
        )
        require(
            isinstance(self.seed, int) and self.seed >= 0,
            f"seed must be an int >= 0. Found {self.seed!r}",
        )
        require(
            self.protocol in PROTOCOLS,
            f"protocol must be one of {PROTOCOLS}. Found {self.protocol!r}",
        )
        if self.jobs:
            job_overrides(self.jobs)  # validates the JSON
        require(
            not (self.privacy.accounted and self.engine.window > 1),
            "engine.window > 1 lets two messages of one facility run at once on copies of its "
            "state, and one job's privacy ledger update can be lost; DP runs need "
            f"engine.window = 1. Found engine.window={self.engine.window!r}, "
            f"privacy.mode={self.privacy.mode!r}",
        )
        require(
            self.coldstart.facility < self.fleet.num_facilities,
            f"coldstart.facility must be < num-facilities ({self.fleet.num_facilities}). "
            f"Found {self.coldstart.facility!r}",
        )

    def job_list(self) -> list[RunConfig]:
        """The jobs of this run: one per entry of :attr:`jobs`, or ``[self]``."""
        return [cfg for _, cfg in self.job_entries()]

    def job_entries(self) -> list[tuple[str | None, RunConfig]]:
        """``(name, config)`` of each job; ``name`` is an entry's optional ``"name"`` key."""
        if not self.jobs:
            return [(None, self)]
        base = dataclasses.replace(self, jobs="")
        out = []
        for entry in job_overrides(self.jobs):
            overrides = dict(entry)
            name = overrides.pop("name", None)
            if name is not None and (not isinstance(name, str) or not name or "/" in name):
                raise ConfigError(
                    f"a job name must be a non-empty string without '/'. Found {name!r}"
                )
            out.append((name, with_overrides(base, overrides)))
        return out


# ---------------------------------------------------------------------------- flat keys
_TOP_ALIASES: dict[tuple[str, ...], str] = {
    ("num_server_rounds",): "num-server-rounds",
    ("seed",): "seed",
    ("output_dir",): "output-dir",
    ("jobs",): "jobs",
    ("protocol",): "protocol",
    ("fleet", "num_facilities"): "num-facilities",
    ("strategy", "name"): "strategy",
}
_SECTION_NAMES = {"strategy": "aggregation"}

T = TypeVar("T")


def _kebab(name: str) -> str:
    return name.replace("_", "-")


def _flat_key(path: tuple[str, ...]) -> str:
    if path in _TOP_ALIASES:
        return _TOP_ALIASES[path]
    head = (_SECTION_NAMES.get(path[0], path[0]),) if len(path) > 1 else ()
    return ".".join(_kebab(p) for p in (*head, *path[1:])) if head else _kebab(path[0])


def _walk(obj: Any, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    out: dict[tuple[str, ...], Any] = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        path = (*prefix, f.name)
        if dataclasses.is_dataclass(value):
            out.update(_walk(value, path))
        else:
            out[path] = value
    return out


def _encode(value: Any) -> bool | int | float | str:
    if value is None:
        return ""
    if isinstance(value, tuple | list):
        return json.dumps(list(value))
    if isinstance(value, bool | int | float | str):
        return value
    raise ConfigError(f"cannot put {value!r} ({type(value).__name__}) in a Flower run_config")


def to_run_config(cfg: RunConfig) -> dict[str, bool | int | float | str]:
    """Flatten ``cfg`` into Flower's ``run_config`` (scalar values, kebab-case keys).

    A governed key whose value is its protocol's is written ``""`` (inherit).
    """
    return sparse({_flat_key(path): _encode(v) for path, v in _walk(cfg).items()})


def field_types(cls: type) -> dict[str, Any]:
    """Resolved annotations of a dataclass."""
    return typing.get_type_hints(cls)


def coerce(value: Any, annotation: Any, key: str) -> Any:
    """``value`` as the field type ``annotation`` (Flower and Hydra hand back loose types)."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (Union, types.UnionType) and type(None) in args:
        if value == "" or value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return coerce(value, inner, key)
    if origin in (tuple, list):
        items = json.loads(value) if isinstance(value, str) else list(value)
        coerced = [coerce(v, args[0], key) for v in items]
        return tuple(coerced) if origin is tuple else coerced
    try:
        if annotation is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false"):
                    raise ValueError
                return value.lower() == "true"
            return bool(value)
        if annotation is int:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        if annotation is float:
            f = float(value)
            if not math.isfinite(f):
                raise ValueError
            return f
        if annotation is str:
            return str(value)
    except (TypeError, ValueError):
        kind = "a finite float" if annotation is float else annotation.__name__
        raise ConfigError(f"{key} must be {kind}. Found {value!r}") from None
    return value


def _build(cls: type[T], flat: Mapping[str, Any], prefix: tuple[str, ...], used: set[str]) -> T:
    kwargs: dict[str, Any] = {}
    hints = field_types(cls)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        path = (*prefix, f.name)
        annotation = hints[f.name]
        if dataclasses.is_dataclass(annotation):
            kwargs[f.name] = _build(annotation, flat, path, used)  # type: ignore[arg-type]
            continue
        key = _flat_key(path)
        if key in flat:
            used.add(key)
            kwargs[f.name] = coerce(flat[key], annotation, key)
    return construct(cls, kwargs, prefix, _flat_key)


def construct(
    cls: type[T],
    kwargs: Mapping[str, Any],
    prefix: tuple[str, ...],
    key_of: Callable[[tuple[str, ...]], str],
) -> T:
    """``cls(**kwargs)``; a ConfigError's field names become the keys the user typed.

    The sections validate themselves and name their fields (``lr must be > 0``); a user
    typed ``training.lr`` (run config) or ``training.lr`` / ``training.local_steps``
    (Hydra), so each field name of ``cls`` in the message is replaced by ``key_of`` of its
    path (:func:`_flat_key` for the run config).
    """
    try:
        return cls(**kwargs)
    except ConfigError as err:
        message = str(err)
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            key = key_of((*prefix, f.name))
            message = re.sub(rf"(?<![\w.\-]){re.escape(f.name)}(?![\w\-])", key, message)
        raise ConfigError(message) from None


def from_run_config(run_config: Mapping[str, Any], *, strict: bool = True) -> RunConfig:
    """Inverse of :func:`to_run_config`; missing keys take their defaults.

    Raises
    ------
    ConfigError
        On a value of the wrong type, an invalid value, or (``strict``) an unknown key.
    """
    used: set[str] = set()
    cfg = _build(RunConfig, resolve(run_config), (), used)
    unknown = sorted(set(run_config) - used)
    if strict and unknown:
        raise ConfigError(f"unknown run_config keys: {unknown}")
    return cfg


def job_overrides(jobs: str) -> list[dict[str, Any]]:
    """Parse the ``jobs`` JSON: a list of flat-key override mappings (plus an optional ``name``)."""
    try:
        parsed = json.loads(jobs)
    except json.JSONDecodeError as err:
        raise ConfigError(f"jobs must be a JSON list of objects. Found {jobs!r}: {err}") from None
    if not isinstance(parsed, list) or not all(isinstance(j, dict) for j in parsed):
        raise ConfigError(f"jobs must be a JSON list of objects. Found {jobs!r}")
    return parsed


def with_overrides(cfg: RunConfig, overrides: Mapping[str, Any]) -> RunConfig:
    """Return ``cfg`` with flat-key ``overrides`` applied (validated)."""
    flat: dict[str, Any] = dict(to_run_config(cfg))
    unknown = sorted(set(overrides) - set(flat))
    if unknown:
        raise ConfigError(f"unknown override keys: {unknown}")
    flat.update(overrides)
    return from_run_config(flat)


# ---------------------------------------------------------------------------- pyproject
def toml_scalar(value: bool | int | float | str) -> str:
    """A run-config value as a TOML literal (strings as JSON strings, which TOML accepts)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    return json.dumps(value)  # a JSON string literal is a valid TOML basic string


def flower_config_table(cfg: RunConfig | None = None) -> str:
    """The ``[tool.flwr.app.config]`` table of ``to_run_config(cfg)`` (default config)."""
    lines = [
        "[tool.flwr.app.config]",
        "# Generated by `python -m hierfedcea.config`; a test keeps it equal to RunConfig().",
        '# "" = the value of the selected protocol (paper or credible; docs/protocol.md).',
    ]
    lines += [f"{k} = {toml_scalar(v)}" for k, v in to_run_config(cfg or RunConfig()).items()]
    return "\n".join(lines) + "\n"


def sync_pyproject(path: str = "pyproject.toml") -> bool:
    """Rewrite the ``[tool.flwr.app.config]`` table of ``path``; return whether it changed."""
    file = Path(path)
    text = file.read_text(encoding="utf-8")
    start = text.index("[tool.flwr.app.config]")
    nxt = text.find("\n[", start + 1)
    end = len(text) if nxt < 0 else nxt + 1
    new = text[:start] + flower_config_table() + "\n" + text[end:].lstrip("\n")
    if new != text:
        file.write_text(new, encoding="utf-8")
    return new != text
