r"""Hydra entry point: compose a configuration and run it through Flower's simulation engine.

Examples::

    hierfedcea-run                                   # HierFedCEA, 30 facilities, 100 rounds
    hierfedcea-run strategy=fedavg seed=3 num_server_rounds=50
    hierfedcea-run -m strategy=fedavg,hierfedcea seed=0,1,2     # one Flower run per job
    hierfedcea-run launch.multiplex_seeds=[0,1,2,3,4] \\
        launch.multiplex_strategies=[fedavg,hierfedcea]       # 10 jobs in one Flower run

Each Hydra job converts its config with :func:`hierfedcea.config.to_run_config` (the one
converter), starts a private loopback SuperLink, runs ``flwr run <repo> --stream`` with
``num-supernodes = fleet.num_facilities``, stops the SuperLink by pid, and leaves the
outputs in the job's directory.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

from hierfedcea.config import (
    NON_FEDERATED_METHODS,
    LaunchConfig,
    RunConfig,
    from_hydra,
    register_hydra_configs,
    to_run_config,
)
from hierfedcea.errors import ConfigError, HierFedCEAError
from hierfedcea.launch import LocalSuperLink, flwr_run
from hierfedcea.resume import check_output_dir

__all__ = ["APP_DIR", "CONF_DIR", "main", "run_federated"]

#: The Flower app (the repository root holding pyproject.toml with [tool.flwr.app]).
APP_DIR = Path(__file__).resolve().parents[2]
#: Hydra's configuration directory.
CONF_DIR = APP_DIR / "conf"


def run_federated(cfg: RunConfig, launch: LaunchConfig, *, output_dir: Path) -> Path:
    """Run ``cfg`` with ``flwr run`` on a private SuperLink; return the output directory.

    Raises
    ------
    ConfigError
        Before anything starts: ``output_dir`` holds a run and ``cfg.resume`` is false.
    HierFedCEAError
        If ``flwr run`` fails or the run did not complete (the ServerApp raised, a job
        failed, the run died; its log is in ``output_dir / "flwr-run.log"``).
    """
    if cfg.strategy.name in NON_FEDERATED_METHODS:
        raise ConfigError(
            f"{cfg.strategy.name!r} is not federated; run it with hierfedcea.experiments.pooled"
        )
    output_dir = output_dir.resolve()
    check_output_dir(output_dir, cfg.resume)  # before anything starts
    output_dir.mkdir(parents=True, exist_ok=True)
    cfg = dataclasses.replace(cfg, output_dir=str(output_dir))
    with (
        tempfile.TemporaryDirectory(prefix="flwr-home-") as home,
        LocalSuperLink(Path(home)) as link,
    ):
        code = flwr_run(
            APP_DIR,
            superlink=link,
            run_config=to_run_config(cfg),
            num_supernodes=cfg.fleet.num_facilities,
            num_cpus_per_client=launch.num_cpus_per_client,
            log_path=output_dir / "flwr-run.log",
            echo=launch.echo,
        )
    if code != 0:
        raise HierFedCEAError(
            f"flwr run exited with code {code}; see {output_dir / 'flwr-run.log'}"
        )
    if not (output_dir / "run.json").exists():
        raise HierFedCEAError(
            f"flwr run ended without writing {output_dir / 'run.json'}; "
            f"see {output_dir / 'flwr-run.log'}"
        )
    return output_dir


def main() -> None:
    """``hierfedcea-run``: the Hydra application."""
    import hydra
    from hydra.core.hydra_config import HydraConfig as HydraRuntime
    from omegaconf import DictConfig

    register_hydra_configs()

    @hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
    def _app(dcfg: DictConfig) -> None:
        cfg, launch = from_hydra(dcfg)
        out = (
            Path(cfg.output_dir) if cfg.output_dir else Path(HydraRuntime.get().runtime.output_dir)
        )
        if cfg.strategy.name in NON_FEDERATED_METHODS:
            from hierfedcea.experiments.pooled import run_pooled

            run_pooled(cfg, output_dir=out)
        else:
            run_federated(cfg, launch, output_dir=out)

    os.environ.setdefault("HYDRA_FULL_ERROR", "1")
    _app()


if __name__ == "__main__":
    main()
