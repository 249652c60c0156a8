"""hierfedcea-run's Hydra surface: its --help groups and its output directory names."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig

from hierfedcea.config import register_hydra_configs
from hierfedcea.config.hydra import run_config_groups, run_dir_name

CONF = Path(__file__).resolve().parents[1] / "conf"


def _hydra(overrides: list[str]):
    register_hydra_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    return cfg.hydra


def test_help_lists_the_groups_hierfedcea_run_can_use_and_not_the_experiments():
    groups = dict(line.split(": ", 1) for line in run_config_groups(CONF).splitlines())
    assert set(groups) == {"fleet", "privacy", "protocol", "strategy", "training"}
    assert groups["fleet"] == ", ".join(sorted(p.stem for p in (CONF / "fleet").glob("*.yaml")))
    template = _hydra([]).help.template
    assert "strategy: " in template
    assert "experiment:" not in template
    assert "fleet.num_facilities=10" in _hydra([]).help.header


def test_a_multiplexed_run_is_named_after_what_it_crosses_not_one_job():
    assert run_dir_name("hierfedcea", 0) == "hierfedcea-seed0"
    assert run_dir_name("hierfedcea", 0, ["fedavg", "hierfedcea"], [0, 1, 2, 3, 4]) == (
        "fedavg+hierfedcea-seeds0-4"
    )
    assert run_dir_name("fedavg", 7, [], [5, 1]) == "fedavg-seeds1_5"
    run_dir = _hydra(
        ["launch.multiplex_strategies=[fedavg,hierfedcea]", "launch.multiplex_seeds=[0,1]"]
    ).run.dir
    assert run_dir.endswith("-fedavg+hierfedcea-seeds0-1")
    assert _hydra(["strategy=fedprox", "seed=3"]).run.dir.endswith("-fedprox-seed3")
