"""The run configuration: validation, the one run_config converter, Hydra composition."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import tomli as tomllib
from flwr.common.config import flatten_dict

from hierfedcea.config import (
    FleetConfig,
    HydraConfig,
    LaunchConfig,
    RunConfig,
    StrategyConfig,
    TrainingConfig,
    from_hydra,
    from_run_config,
    register_hydra_configs,
    to_run_config,
    with_overrides,
)
from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import PrivacyConfig

ROOT = Path(__file__).resolve().parents[1]


def test_pyproject_flower_config_is_the_default_run_config():
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    flower = flatten_dict(data["tool"]["flwr"]["app"]["config"])
    assert flower == to_run_config(RunConfig())


def test_issue_keys_are_top_level():
    rc = to_run_config(RunConfig())
    for key in ("num-server-rounds", "num-facilities", "seed", "strategy", "output-dir"):
        assert key in rc


def test_round_trip_of_a_non_default_config():
    cfg = RunConfig(
        num_server_rounds=7,
        seed=3,
        fleet=FleetConfig(num_facilities=5, heterogeneity="low"),
        training=TrainingConfig(lr=0.05),
        strategy=StrategyConfig(name="fedprox", tau=0.3, trust=False),
        privacy=PrivacyConfig(mode="facility", noise_global=1.5, joint_split=(1.0, 2.0, 0.0)),
    )
    assert from_run_config(to_run_config(cfg)) == cfg


def test_values_flower_hands_back_as_strings_or_ints_are_coerced():
    rc = dict(to_run_config(RunConfig()))
    rc.update({"training.lr": 1, "aggregation.trust": "false", "privacy.noise-global": "0.7"})
    cfg = from_run_config(rc)
    assert cfg.training.lr == 1.0
    assert isinstance(cfg.training.lr, float)
    assert cfg.strategy.trust is False
    assert cfg.privacy.noise_global == pytest.approx(0.7)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("num-facilities", 0, "^num-facilities must"),
        ("fleet.heterogeneity", "extreme", "^fleet.heterogeneity must"),
        ("aggregation.tau", 1.5, "^aggregation.tau must"),
        ("training.prox-mu", -0.1, "^training.prox-mu must be >= 0"),
        ("strategy", "fedsomething", "strategy"),
        ("aggregation.min-cluster-size", 0, "^aggregation.min-cluster-size must"),
        ("privacy.delta", 0.0, "^privacy.delta must"),
        ("privacy.target-epsilon-global", -1.0, "^privacy.target-epsilon-global must"),
        ("training.local-steps", 2.5, "training.local-steps"),
        # infinite and NaN values are refused everywhere, naming the key
        ("training.lr", float("inf"), "^training.lr must be a finite float. Found inf"),
        ("fleet.data-days", "inf", "^fleet.data-days must be a finite float"),
        ("engine.round-timeout", float("nan"), "^engine.round-timeout must be a finite"),
        ("bounds.median-factor", float("inf"), "^bounds.median-factor must be a finite"),
        ("bounds.mode", "maybe", "^bounds.mode must be one of"),
        ("resume", True, "resume needs the output-dir"),
    ],
)
def test_bad_values_are_refused_naming_them(key, value, match):
    """Messages name keys in kebab case, as the user types them in a run config."""
    with pytest.raises(ConfigError, match=match):
        with_overrides(RunConfig(), {key: value})


def test_unknown_keys_are_refused():
    with pytest.raises(ConfigError, match="unknown"):
        from_run_config({"num-server-round": 3})
    with pytest.raises(ConfigError, match="unknown"):
        with_overrides(RunConfig(), {"training.learning-rate": 0.1})


def test_jobs_expand_into_validated_job_configs():
    jobs = json.dumps([{"strategy": "fedavg", "seed": 1}, {"seed": 2}])
    cfg = RunConfig(jobs=jobs, num_server_rounds=4)
    job_list = cfg.job_list()
    assert [(j.strategy.name, j.seed, j.num_server_rounds) for j in job_list] == [
        ("fedavg", 1, 4),
        ("hierfedcea", 2, 4),
    ]
    assert all(j.jobs == "" for j in job_list)
    with pytest.raises(ConfigError, match="jobs"):
        RunConfig(jobs="[1, 2]")
    with pytest.raises(ConfigError, match="unknown override"):
        RunConfig(jobs=json.dumps([{"sed": 1}])).job_list()


def test_launch_multiplex_builds_the_jobs_cross_product():
    launch = LaunchConfig(multiplex_seeds=[0, 1], multiplex_strategies=["fedavg", "hierfedcea"])
    assert json.loads(launch.jobs()) == [
        {"strategy": "fedavg", "seed": 0},
        {"strategy": "fedavg", "seed": 1},
        {"strategy": "hierfedcea", "seed": 0},
        {"strategy": "hierfedcea", "seed": 1},
    ]
    with pytest.raises(ConfigError, match="multiplex_strategies"):
        LaunchConfig(multiplex_strategies=["centralized"])


def test_hydra_composes_the_conf_directory_into_the_same_config():
    from hydra import compose, initialize_config_dir

    register_hydra_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        default = compose(config_name="config")
        swept = compose(
            config_name="config",
            overrides=[
                "strategy=fedavg",
                "seed=4",
                "fleet=low",
                "privacy=none",
                "training.lr=0.02",
                "launch.multiplex_seeds=[0,1]",
            ],
        )
        with pytest.raises(Exception, match="tau"):
            compose(config_name="config", overrides=["strategy.tau=not-a-number"])
    run, launch = from_hydra(default)
    assert run == dataclasses.replace(RunConfig(), num_server_rounds=100)
    assert launch == LaunchConfig()
    run, launch = from_hydra(swept)
    assert (run.strategy.name, run.seed, run.fleet.heterogeneity) == ("fedavg", 4, "low")
    assert run.privacy.mode == "none"
    assert run.training.lr == pytest.approx(0.02)
    assert [j.seed for j in run.job_list()] == [0, 1]


def test_hydra_schema_is_a_run_config_plus_launch():
    fields = {f.name for f in dataclasses.fields(HydraConfig)}
    assert fields == {f.name for f in dataclasses.fields(RunConfig)} | {"launch"}
