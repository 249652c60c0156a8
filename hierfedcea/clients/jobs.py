"""The jobs of a run as a facility sees them: rebuilt from the run's ``run_config``."""

from __future__ import annotations

from functools import lru_cache

from hierfedcea.config import RunConfig, from_run_config
from hierfedcea.errors import ConfigError

__all__ = ["RunConfigItems", "job_config", "job_configs"]

#: A Flower ``run_config`` as a mapping of flat keys to scalars.
RunConfigItems = dict[str, bool | int | float | str]


@lru_cache(maxsize=32)
def _job_configs(items: tuple[tuple[str, bool | int | float | str], ...]) -> tuple[RunConfig, ...]:
    return tuple(from_run_config(dict(items)).job_list())


def job_configs(run_config: RunConfigItems) -> tuple[RunConfig, ...]:
    """Every job's configuration, in job-index order (cached per run config)."""
    return _job_configs(tuple(sorted(run_config.items())))


def job_config(run_config: RunConfigItems, job: int) -> RunConfig:
    """The configuration of job ``job`` of the run."""
    jobs = job_configs(run_config)
    if not 0 <= job < len(jobs):
        raise ConfigError(f"job-index must be in [0, {len(jobs)}). Found {job!r}")
    return jobs[job]
