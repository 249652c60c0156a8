"""Run configuration: frozen, validated dataclasses and the one Hydra <-> Flower converter.

The same configuration travels three ways:

* **Hydra** composes it from ``conf/`` (structured configs registered by
  :func:`register_hydra_configs`), then :func:`from_hydra` builds a :class:`RunConfig`;
* **Flower** carries it as a flat ``run_config`` (``{"key": bool | int | float | str}``):
  :func:`to_run_config` and :func:`from_run_config` are the only converters, and the
  ``[tool.flwr.app.config]`` table of ``pyproject.toml`` is exactly
  ``to_run_config(RunConfig())`` (a test checks it);
* **the code** reads the typed dataclasses.

Flat keys are the dataclass path in kebab case (``training.local-steps``), except the five
top-level keys the Flower app exposes: ``num-server-rounds``, ``num-facilities``, ``seed``,
``strategy`` and ``output-dir``; the strategy's own parameters live under ``aggregation.``.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar, Union

from hierfedcea.core.attacks import AttackConfig as CoreAttack
from hierfedcea.core.params import HierFedCEAParams
from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import PrivacyConfig

__all__ = [
    "FEDERATED_STRATEGIES",
    "NON_FEDERATED_METHODS",
    "AttackConfig",
    "ColdStartConfig",
    "EngineConfig",
    "EvalConfig",
    "FleetConfig",
    "HydraConfig",
    "LaunchConfig",
    "RunConfig",
    "StrategyConfig",
    "TrainingConfig",
    "flower_config_table",
    "from_hydra",
    "from_run_config",
    "register_hydra_configs",
    "sync_pyproject",
    "to_run_config",
    "toml_scalar",
    "with_overrides",
]

#: Strategies that run through Flower's simulation engine.
FEDERATED_STRATEGIES: tuple[str, ...] = (
    "hierfedcea",
    "fedavg",
    "fedprox",
    "scaffold",
    "perfedavg",
    "fedper",
    "local",
    "krum",
    "fedmedian",
    "fedtrimmedavg",
)
#: Baselines that are not federated (pooled data); run in-process.
NON_FEDERATED_METHODS: tuple[str, ...] = ("centralized", "current-tl")

_HETEROGENEITY = ("iid", "low", "med", "high", "full")
_TIER_MAPS = ("paper", "flat", "fedper")


def _require(ok: bool, message: str) -> None:
    if not ok:
        raise ConfigError(message)


@dataclass(frozen=True)
class FleetConfig:
    """The simulated fleet and each facility's local dataset.

    Parameters
    ----------
    num_facilities : int
        Facilities in the fleet (one Flower SuperNode each).
    heterogeneity : str
        ``iid``, ``low``, ``med``, ``high`` or ``full`` (paper Fig. 2).
    data_days : float
        Length of each facility's local data window, days (paper: 10).
    val_fraction : float
        Time-ordered share of the window held out for validation.
    """

    num_facilities: int = 30
    heterogeneity: str = "full"
    data_days: float = 10.0
    val_fraction: float = 0.2

    def __post_init__(self) -> None:
        _require(
            isinstance(self.num_facilities, int) and self.num_facilities >= 1,
            f"num_facilities must be a positive int. Found {self.num_facilities!r}",
        )
        _require(
            self.heterogeneity in _HETEROGENEITY,
            f"heterogeneity must be one of {_HETEROGENEITY}. Found {self.heterogeneity!r}",
        )
        _require(self.data_days > 0, f"data_days must be > 0. Found {self.data_days!r}")
        _require(
            0.0 <= self.val_fraction < 1.0,
            f"val_fraction must be in [0, 1). Found {self.val_fraction!r}",
        )


@dataclass(frozen=True)
class TrainingConfig:
    """Local training at each facility (paper section VII-B).

    Parameters
    ----------
    local_steps : int
        E, minibatch steps per round (Algorithm 1 loops E minibatch steps).
    batch_size : int
        B, expected minibatch size (Poisson sampling under DP-SGD).
    lr : float
        eta, SGD learning rate.
    prox_mu : float
        mu, weight of the proximal term mu/2 ||theta - theta^(t)||^2 (FedProx; HierFedCEA).
    """

    local_steps: int = 5
    batch_size: int = 64
    lr: float = 0.01
    prox_mu: float = 0.01

    def __post_init__(self) -> None:
        _require(self.local_steps >= 1, f"local_steps must be >= 1. Found {self.local_steps!r}")
        _require(self.batch_size >= 1, f"batch_size must be >= 1. Found {self.batch_size!r}")
        _require(self.lr > 0, f"lr must be > 0. Found {self.lr!r}")
        _require(self.prox_mu >= 0, f"prox_mu must be >= 0. Found {self.prox_mu!r}")


@dataclass(frozen=True)
class StrategyConfig:
    """Which strategy aggregates, and its parameters.

    Parameters
    ----------
    name : str
        One of :data:`FEDERATED_STRATEGIES` or :data:`NON_FEDERATED_METHODS`.
    tau : float
        Cluster-refinement gain threshold, in [0, 1] (paper: 0.15).
    min_cluster_size : int
        A facility moves only into a cluster with at least this many members (paper: 3).
    refine_every : int
        Refinement cadence in rounds (paper: 10).
    t_warm : int
        No refinement before this round (paper: 20).
    t_warm_steps : int
        A facility first seen mid-run contributes after this many local steps.
    trust : bool
        Trust-weight tier 1 by max(0, cos(update, g_ref)) (False: plain n_k weights).
    refine : bool
        Refine clusters by gradient similarity (False: crop-family clusters only).
    tier_map : str
        ``paper`` (18/17/1), ``flat`` (everything global) or ``fedper`` (output layer local).
    trim_beta : float
        Fraction trimmed at each end by ``fedtrimmedavg``.
    krum_byzantine : int
        Number of Byzantine facilities Krum tolerates.
    """

    name: str = "hierfedcea"
    tau: float = 0.15
    min_cluster_size: int = 3
    refine_every: int = 10
    t_warm: int = 20
    t_warm_steps: int = 20
    trust: bool = True
    refine: bool = True
    tier_map: str = "paper"
    trim_beta: float = 0.2
    krum_byzantine: int = 3

    def hierfedcea_params(self, proximal_mu: float) -> HierFedCEAParams:
        """The core's parameters of a HierFedCEA round (validated there)."""
        return HierFedCEAParams(
            tau=self.tau,
            min_cluster_size=self.min_cluster_size,
            refine_every=self.refine_every,
            t_warm=self.t_warm,
            t_warm_steps=self.t_warm_steps,
            trust=self.trust,
            refine=self.refine,
            proximal_mu=proximal_mu,
        )

    def __post_init__(self) -> None:
        known = FEDERATED_STRATEGIES + NON_FEDERATED_METHODS
        _require(self.name in known, f"strategy must be one of {known}. Found {self.name!r}")
        self.hierfedcea_params(0.0)  # the core validates tau, sizes, cadence and warm-up
        _require(
            self.tier_map in _TIER_MAPS,
            f"tier_map must be one of {_TIER_MAPS}. Found {self.tier_map!r}",
        )
        _require(
            0.0 <= self.trim_beta < 0.5, f"trim_beta must be in [0, 0.5). Found {self.trim_beta!r}"
        )
        _require(
            self.krum_byzantine >= 0, f"krum_byzantine must be >= 0. Found {self.krum_byzantine!r}"
        )


@dataclass(frozen=True)
class EvalConfig:
    """Closed-loop evaluation of the deployed controllers.

    Parameters
    ----------
    round_hours : float
        Simulated hours of the short closed-loop evaluation each facility runs every round.
    round_start_day : float
        Day (from the facility's season start) at which the per-round evaluation begins.
    final_days : float
        Simulated days of the final evaluation (paper: 180).
    final_start_day : float
        Day at which the final evaluation begins.
    """

    round_hours: float = 6.0
    round_start_day: float = 10.0
    final_days: float = 180.0
    final_start_day: float = 10.0

    def __post_init__(self) -> None:
        _require(self.round_hours >= 0, f"round_hours must be >= 0. Found {self.round_hours!r}")
        _require(self.final_days >= 0, f"final_days must be >= 0. Found {self.final_days!r}")
        _require(
            self.round_start_day >= 0 and self.final_start_day >= 0,
            f"start days must be >= 0. Found {self.round_start_day!r}, {self.final_start_day!r}",
        )


@dataclass(frozen=True)
class ColdStartConfig:
    """A facility that joins mid-run (paper section IV-E, cold-start experiment).

    Parameters
    ----------
    facility : int
        Index of the late facility in the fleet; -1: nobody joins late.
    join_round : int
        First round the facility takes part in (it receives no message before).
    days_per_round : float
        Days between rounds; the newcomer's local data grows by this much each round
        (it has ``days_per_round`` days of data in its first round, at most ``data-days``).
    """

    facility: int = -1
    join_round: int = 1
    days_per_round: float = 1.0

    def __post_init__(self) -> None:
        _require(self.facility >= -1, f"coldstart facility must be >= -1. Found {self.facility!r}")
        _require(self.join_round >= 1, f"join_round must be >= 1. Found {self.join_round!r}")
        _require(
            self.days_per_round > 0, f"days_per_round must be > 0. Found {self.days_per_round!r}"
        )

    def data_days(self, server_round: int, window: float) -> float:
        """Days of data the newcomer has in ``server_round`` (capped at the ``window``)."""
        return min(window, (server_round - self.join_round + 1) * self.days_per_round)


@dataclass(frozen=True)
class AttackConfig:
    """Byzantine facilities (robustness experiments).

    Parameters
    ----------
    kind : str
        ``none``, ``sign-flip``, ``scale`` or ``gaussian`` (:data:`hierfedcea.core.ATTACKS`).
    fraction : float
        Share of facilities that attack, in [0, 1); which ones is drawn from the seed.
    factor : float
        Multiplier of the ``scale`` attack.
    std : float
        Standard deviation of the ``gaussian`` attack, in parameter units.
    """

    kind: str = "none"
    fraction: float = 0.0
    factor: float = 10.0
    std: float = 1.0

    def __post_init__(self) -> None:
        self.core()  # the core validates kind, factor and std
        _require(
            0.0 <= self.fraction < 1.0,
            f"attack fraction must be in [0, 1). Found {self.fraction!r}",
        )

    def core(self) -> CoreAttack:
        """The core's description of the corruption."""
        return CoreAttack(kind=self.kind, factor=self.factor, std=self.std)


@dataclass(frozen=True)
class EngineConfig:
    """Flower engine knobs (DESIGN section 9).

    Parameters
    ----------
    pull_interval : float
        Seconds between the ServerApp's polls for replies (Flower default 0.1).
    round_timeout : float
        Seconds to wait for a round's replies before going on without the missing ones.
    checkpoint_every : int
        Save the strategies' state every this many rounds (0: only at the end).
    """

    pull_interval: float = 0.01
    round_timeout: float = 600.0
    checkpoint_every: int = 10

    def __post_init__(self) -> None:
        _require(self.pull_interval > 0, f"pull_interval must be > 0. Found {self.pull_interval!r}")
        _require(self.round_timeout > 0, f"round_timeout must be > 0. Found {self.round_timeout!r}")
        _require(
            self.checkpoint_every >= 0,
            f"checkpoint_every must be >= 0. Found {self.checkpoint_every!r}",
        )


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
    """

    num_server_rounds: int = 100
    seed: int = 0
    output_dir: str = ""
    jobs: str = ""
    fleet: FleetConfig = field(default_factory=FleetConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    strategy: StrategyConfig = field(default_factory=StrategyConfig)
    privacy: PrivacyConfig = field(default_factory=PrivacyConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    attack: AttackConfig = field(default_factory=AttackConfig)
    coldstart: ColdStartConfig = field(default_factory=ColdStartConfig)
    engine: EngineConfig = field(default_factory=EngineConfig)

    def __post_init__(self) -> None:
        _require(
            self.num_server_rounds >= 1,
            f"num_server_rounds must be >= 1. Found {self.num_server_rounds!r}",
        )
        _require(
            isinstance(self.seed, int) and self.seed >= 0,
            f"seed must be an int >= 0. Found {self.seed!r}",
        )
        if self.jobs:
            job_overrides(self.jobs)  # validates the JSON
        _require(
            self.coldstart.facility < self.fleet.num_facilities,
            f"coldstart facility must be < num_facilities ({self.fleet.num_facilities}). "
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
    ("fleet", "num_facilities"): "num-facilities",
    ("strategy", "name"): "strategy",
}
_SECTION_NAMES = {"strategy": "aggregation"}
_ALIAS_TO_PATH = {v: k for k, v in _TOP_ALIASES.items()}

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
    """Flatten ``cfg`` into Flower's ``run_config`` (scalar values, kebab-case keys)."""
    return {_flat_key(path): _encode(v) for path, v in _walk(cfg).items()}


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, annotation: Any, key: str) -> Any:
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (Union, types.UnionType) and type(None) in args:
        if value == "" or value is None:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(value, inner, key)
    if origin in (tuple, list):
        items = json.loads(value) if isinstance(value, str) else list(value)
        coerced = [_coerce(v, args[0], key) for v in items]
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
            return float(value)
        if annotation is str:
            return str(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{key} must be {annotation.__name__}. Found {value!r}") from None
    return value


def _build(cls: type[T], flat: Mapping[str, Any], prefix: tuple[str, ...], used: set[str]) -> T:
    kwargs: dict[str, Any] = {}
    hints = _field_types(cls)
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        path = (*prefix, f.name)
        annotation = hints[f.name]
        if dataclasses.is_dataclass(annotation):
            kwargs[f.name] = _build(annotation, flat, path, used)  # type: ignore[arg-type]
            continue
        key = _flat_key(path)
        if key in flat:
            used.add(key)
            kwargs[f.name] = _coerce(flat[key], annotation, key)
    return cls(**kwargs)


def from_run_config(run_config: Mapping[str, Any], *, strict: bool = True) -> RunConfig:
    """Inverse of :func:`to_run_config`; missing keys take their defaults.

    Raises
    ------
    ConfigError
        On a value of the wrong type, an invalid value, or (``strict``) an unknown key.
    """
    used: set[str] = set()
    cfg = _build(RunConfig, run_config, (), used)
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


# ---------------------------------------------------------------------------- Hydra
@dataclass(frozen=True)
class LaunchConfig:
    """How the Hydra entry point launches a run (not sent to Flower).

    Parameters
    ----------
    num_cpus_per_client : int
        CPUs Ray reserves per ClientApp actor (1 gives two actors on a 2-core machine).
    echo : bool
        Stream Flower's log to the console.
    multiplex_seeds : list of int
        Run the configured method for each of these seeds as jobs of *one* Flower run.
    multiplex_strategies : list of str
        Run each of these methods as jobs of one Flower run (crossed with the seeds).
    """

    num_cpus_per_client: int = 1
    echo: bool = True
    multiplex_seeds: list[int] = field(default_factory=list)
    multiplex_strategies: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        _require(
            self.num_cpus_per_client >= 1,
            f"num_cpus_per_client must be >= 1. Found {self.num_cpus_per_client!r}",
        )
        bad = [s for s in self.multiplex_strategies if s not in FEDERATED_STRATEGIES]
        _require(not bad, f"multiplex_strategies must be federated methods. Found {bad!r}")
        negative = [s for s in self.multiplex_seeds if int(s) < 0]
        _require(not negative, f"multiplex_seeds must be >= 0. Found {negative!r}")

    def jobs(self) -> str:
        """The ``jobs`` JSON crossing the multiplexed strategies and seeds ('' if none)."""
        if not self.multiplex_seeds and not self.multiplex_strategies:
            return ""
        seeds: list[int | None] = [int(s) for s in self.multiplex_seeds] or [None]
        names: list[str | None] = list(self.multiplex_strategies) or [None]
        jobs = []
        for name in names:
            for seed in seeds:
                job: dict[str, Any] = {}
                if name is not None:
                    job["strategy"] = name
                if seed is not None:
                    job["seed"] = seed
                jobs.append(job)
        return json.dumps(jobs)


@dataclass(frozen=True)
class HydraConfig(RunConfig):
    """The schema of ``conf/config.yaml``: a :class:`RunConfig` plus how to launch it."""

    launch: LaunchConfig = field(default_factory=LaunchConfig)


def register_hydra_configs() -> None:
    """Register the structured schema ``hydra_schema`` with Hydra's ConfigStore.

    The dataclasses are frozen, which OmegaConf turns into read-only nodes that Hydra could
    not merge config groups into; the registered node keeps the schema's types (every
    override is type-checked) but is writable. :func:`from_hydra` then builds the frozen,
    validated dataclasses.
    """
    from hydra.core.config_store import ConfigStore
    from omegaconf import DictConfig, OmegaConf

    def writable(node: DictConfig) -> None:
        OmegaConf.set_readonly(node, False)
        for key in node:
            child = node._get_node(key)
            if isinstance(child, DictConfig):
                writable(child)
            elif child is not None:
                child._set_flag("readonly", False)

    node = OmegaConf.structured(HydraConfig)
    writable(node)
    ConfigStore.instance().store(name="hydra_schema", node=node)


def from_hydra(cfg: Any) -> tuple[RunConfig, LaunchConfig]:
    """Build the validated :class:`RunConfig` and :class:`LaunchConfig` of a composed config."""
    from omegaconf import OmegaConf

    raw = OmegaConf.to_container(cfg, resolve=True)
    if not isinstance(raw, dict):
        raise ConfigError(f"expected a mapping config. Found {type(raw).__name__}")
    data: dict[str, Any] = {str(k): v for k, v in raw.items() if k != "hydra"}
    launch_data = data.pop("launch", None) or {}
    launch = _from_nested(LaunchConfig, {str(k): v for k, v in launch_data.items()}, ("launch",))
    run = _from_nested(RunConfig, data, ())
    if launch.jobs():
        if run.jobs:
            raise ConfigError("set either jobs or launch.multiplex_*, not both")
        run = dataclasses.replace(run, jobs=launch.jobs())
    return run, launch


def _from_nested(cls: type[T], data: Mapping[str, Any], prefix: tuple[str, ...]) -> T:
    hints = _field_types(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        where = ".".join(prefix) or "top level"
        raise ConfigError(f"unknown config keys at {where}: {unknown}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        annotation = hints[name]
        path = (*prefix, name)
        if dataclasses.is_dataclass(annotation):
            kwargs[name] = _from_nested(annotation, value or {}, path)  # type: ignore[arg-type]
        else:
            kwargs[name] = _coerce(value, annotation, ".".join(path))
    return cls(**kwargs)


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
    ]
    lines += [f"{k} = {toml_scalar(v)}" for k, v in to_run_config(cfg or RunConfig()).items()]
    return "\n".join(lines) + "\n"


def sync_pyproject(path: str = "pyproject.toml") -> bool:
    """Rewrite the ``[tool.flwr.app.config]`` table of ``path``; return whether it changed."""
    from pathlib import Path

    file = Path(path)
    text = file.read_text(encoding="utf-8")
    start = text.index("[tool.flwr.app.config]")
    nxt = text.find("\n[", start + 1)
    end = len(text) if nxt < 0 else nxt + 1
    new = text[:start] + flower_config_table() + "\n" + text[end:].lstrip("\n")
    if new != text:
        file.write_text(new, encoding="utf-8")
    return new != text


if __name__ == "__main__":
    print("updated" if sync_pyproject() else "up to date")
