"""Hydra: the structured schema of ``conf/config.yaml`` and building a run from it."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from hierfedcea.config.run import RunConfig, coerce, construct, field_types
from hierfedcea.config.sections import FEDERATED_STRATEGIES, require
from hierfedcea.errors import ConfigError

__all__ = [
    "HydraConfig",
    "LaunchConfig",
    "from_hydra",
    "register_hydra_configs",
    "run_config_groups",
    "run_dir_name",
]

T = TypeVar("T")

#: ``conf/`` of the repository (``hierfedcea-run``'s config directory).
CONF_DIR = Path(__file__).resolve().parents[2] / "conf"

#: Groups of ``conf/`` that belong to ``hierfedcea-experiments``, not ``hierfedcea-run``.
EXPERIMENTS_GROUPS = ("experiment",)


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
        require(
            self.num_cpus_per_client >= 1,
            f"num_cpus_per_client must be >= 1. Found {self.num_cpus_per_client!r}",
        )
        bad = [s for s in self.multiplex_strategies if s not in FEDERATED_STRATEGIES]
        require(not bad, f"multiplex_strategies must be federated methods. Found {bad!r}")
        negative = [s for s in self.multiplex_seeds if int(s) < 0]
        require(not negative, f"multiplex_seeds must be >= 0. Found {negative!r}")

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


def run_dir_name(
    strategy: str, seed: int, strategies: Sequence[str] = (), seeds: Sequence[int] = ()
) -> str:
    """A run's directory name: ``<strategy>-seed<seed>``, or what a multiplexed run crosses.

    ``hierfedcea-run launch.multiplex_strategies=[fedavg,hierfedcea] launch.multiplex_seeds=
    [0,1,2]`` is ``fedavg+hierfedcea-seeds0-2`` (6 jobs), not the name of one of its jobs.
    """
    names = list(strategies) or [strategy]
    values = sorted(int(s) for s in seeds) or [int(seed)]
    if len(values) == 1:
        seed_part = f"seed{values[0]}"
    elif values == list(range(values[0], values[-1] + 1)):
        seed_part = f"seeds{values[0]}-{values[-1]}"
    else:
        seed_part = "seeds" + "_".join(str(v) for v in values)
    return f"{'+'.join(names)}-{seed_part}"


def run_config_groups(conf_dir: Path = CONF_DIR) -> str:
    """``group: option, ...`` lines of ``hierfedcea-run``'s config groups (for its --help)."""
    lines = []
    for group in sorted(p for p in Path(conf_dir).iterdir() if p.is_dir()):
        if group.name in EXPERIMENTS_GROUPS:
            continue
        options = sorted(p.stem for p in group.glob("*.yaml"))
        if options:
            lines.append(f"{group.name}: {', '.join(options)}")
    return "\n".join(lines)


def _register_resolvers() -> None:
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver(
        "hfc_run_name",
        lambda strategy, seed, strategies, seeds: run_dir_name(
            str(strategy), int(seed), list(strategies or ()), list(seeds or ())
        ),
        replace=True,
    )
    OmegaConf.register_new_resolver("hfc_run_groups", run_config_groups, replace=True)


def register_hydra_configs() -> None:
    """Register the structured schema ``hydra_schema`` (and conf/config.yaml's resolvers).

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
    _register_resolvers()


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
    hints = field_types(cls)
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
            kwargs[name] = coerce(value, annotation, ".".join(path))
    return construct(cls, kwargs, prefix, ".".join)
