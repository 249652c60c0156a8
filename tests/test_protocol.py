"""The two protocols: one key selects every part, each part is its own key, Hydra agrees."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierfedcea.config import RunConfig, from_run_config, to_run_config, with_overrides
from hierfedcea.config.hydra import from_hydra, register_hydra_configs
from hierfedcea.config.protocol import GOVERNED_KEYS, PRESETS
from hierfedcea.errors import ConfigError
from hierfedcea.experiments.spec import plan_jobs, spec_from_mapping

ROOT = Path(__file__).resolve().parents[1]


def _governed(cfg: RunConfig) -> dict[str, object]:
    flat = to_run_config(cfg)
    resolved = from_run_config(flat)
    assert resolved == cfg
    return {
        "num-server-rounds": cfg.num_server_rounds,
        "testbed.labels": cfg.testbed.labels,
        "testbed.data": cfg.testbed.data,
        "testbed.features": cfg.testbed.features,
        "training.lr": cfg.training.lr,
        "training.local-steps": cfg.training.local_steps,
        "aggregation.refinement": cfg.strategy.refinement,
    }


@pytest.mark.parametrize("name", ["paper", "credible"])
def test_the_protocol_key_selects_every_part(name: str) -> None:
    cfg = with_overrides(RunConfig(), {"protocol": name})
    assert cfg.protocol == name
    assert _governed(cfg) == dict(PRESETS[name])
    assert set(GOVERNED_KEYS) == set(PRESETS[name])


def test_the_default_is_the_paper_protocol_with_the_papers_values() -> None:
    cfg = RunConfig()
    assert cfg.protocol == "paper"
    assert (cfg.training.lr, cfg.training.local_steps, cfg.num_server_rounds) == (0.01, 5, 100)
    assert (cfg.testbed.labels, cfg.testbed.data, cfg.testbed.features) == (
        "simc",
        "logged",
        "paper",
    )
    assert cfg.strategy.refinement == "paper"
    assert with_overrides(RunConfig(), {"protocol": "paper"}) == cfg


def test_explicit_parts_survive_a_protocol_switch_and_parts_work_alone() -> None:
    cfg = with_overrides(RunConfig(), {"training.lr": 0.3, "testbed.labels": "tuned"})
    assert cfg.protocol == "paper"
    assert cfg.testbed.data == "logged"
    credible = with_overrides(cfg, {"protocol": "credible"})
    assert credible.training.lr == 0.3
    assert credible.testbed.labels == "tuned"
    assert credible.testbed.data == "on-policy"  # not set explicitly: the protocol's
    back = with_overrides(credible, {"protocol": "paper"})
    assert back.training.lr == 0.3
    assert back.testbed.data == "logged"
    assert back.training.local_steps == 5


def test_bad_protocols_and_parts_are_refused_naming_the_value() -> None:
    with pytest.raises(ConfigError, match="'credibel'"):
        with_overrides(RunConfig(), {"protocol": "credibel"})
    with pytest.raises(ConfigError, match=r"testbed\.data"):
        with_overrides(RunConfig(), {"testbed.data": "offline"})
    with pytest.raises(ConfigError, match="window-days"):
        with_overrides(RunConfig(), {"testbed.window-days": 0})
    with pytest.raises(ConfigError, match="refinement"):
        with_overrides(RunConfig(), {"aggregation.refinement": "sticky"})


def test_hydra_protocol_group_composes_to_the_same_config_as_the_flat_key() -> None:
    from hydra import compose, initialize_config_dir

    register_hydra_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        credible = compose(config_name="config", overrides=["protocol=credible"])
        tuned = compose(config_name="config", overrides=["protocol=credible", "training.lr=0.2"])
        paper = compose(config_name="config", overrides=["protocol=paper"])
    run, _ = from_hydra(credible)
    assert run == with_overrides(RunConfig(), {"protocol": "credible"})
    assert from_hydra(tuned)[0].training.lr == 0.2
    assert from_hydra(paper)[0] == RunConfig()


def test_experiment_specs_select_the_protocol_as_a_flat_override() -> None:
    spec = spec_from_mapping(
        "x",
        {"methods": ["fedavg"], "variants": {"paper": {}, "credible": {"protocol": "credible"}}},
        "quick",
        {"seeds": [0]},
    )
    jobs = {j.name: j.config for j in plan_jobs([spec]).jobs}
    assert {c.protocol for c in jobs.values()} == {"paper", "credible"}
    cred = next(c for c in jobs.values() if c.protocol == "credible")
    assert cred.testbed.data == "on-policy"
    assert cred.training.lr == PRESETS["credible"]["training.lr"]
