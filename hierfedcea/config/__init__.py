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

from hierfedcea.config.hydra import (
    HydraConfig,
    LaunchConfig,
    from_hydra,
    register_hydra_configs,
)
from hierfedcea.config.run import (
    RunConfig,
    flower_config_table,
    from_run_config,
    job_overrides,
    sync_pyproject,
    to_run_config,
    toml_scalar,
    with_overrides,
)
from hierfedcea.config.sections import (
    FEDERATED_STRATEGIES,
    NON_FEDERATED_METHODS,
    AttackConfig,
    ColdStartConfig,
    EngineConfig,
    EvalConfig,
    FleetConfig,
    StrategyConfig,
    TrainingConfig,
)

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
    "job_overrides",
    "register_hydra_configs",
    "sync_pyproject",
    "to_run_config",
    "toml_scalar",
    "with_overrides",
]
