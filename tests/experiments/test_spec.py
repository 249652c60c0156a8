"""Experiment specs: profiles, job matrices, shared jobs, the repository's configs."""

from __future__ import annotations

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from hierfedcea.errors import ConfigError
from hierfedcea.experiments.cli import CONF_DIR, load_plan
from hierfedcea.experiments.spec import deep_merge, plan_jobs, spec_from_mapping

COMMON = {"seeds": [0, 1], "overrides": {"num-facilities": 4, "num-server-rounds": 2}}


def test_profile_blocks_merge_over_the_definition():
    data = {
        "methods": ["fedavg", "hierfedcea"],
        "grid": {"fleet.heterogeneity": ["iid", "full"]},
        "overrides": {"eval.final-days": 1.0},
        "profiles": {"quick": {"seeds": [3], "overrides": {"num-server-rounds": 5}}},
    }
    spec = spec_from_mapping("het", data, "quick", COMMON)
    assert spec.seeds == (3,)
    overrides = dict(spec.overrides)
    assert overrides == {"num-facilities": 4, "num-server-rounds": 5, "eval.final-days": 1.0}
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 1
    cell = cells[0]
    assert (cell.protocol, cell.method, cell.variant, cell.seed) == ("", "fedavg", "", 3)
    assert dict(cell.overrides)["fleet.heterogeneity"] == "iid"
    assert dict(cell.overrides)["strategy"] == "fedavg"
    # without its own block the experiment takes the common profile as it is
    assert spec_from_mapping("het", data, "full", COMMON).seeds == (0, 1)


def test_methods_as_a_mapping_and_selected_variants():
    data = {
        "methods": {
            "plain": {"strategy": "hierfedcea"},
            "nt": {"strategy": "hierfedcea", "aggregation.trust": False},
        },
        "variants": {"clean": {}, "flip": {"attack.kind": "sign-flip", "attack.fraction": 0.25}},
        "profiles": {"quick": {"select_variants": ["flip"]}},
    }
    spec = spec_from_mapping("byz", data, "quick", COMMON)
    assert [v for v, _ in spec.variants] == ["flip"]
    jobs = [dict(c.overrides) for c in spec.cells()]
    assert {j["aggregation.trust"] for j in jobs if "aggregation.trust" in j} == {False}
    assert all(j["attack.kind"] == "sign-flip" for j in jobs)
    with pytest.raises(ConfigError, match="select_variants"):
        spec_from_mapping(
            "byz", {**data, "profiles": {"quick": {"select_variants": ["nope"]}}}, "quick", COMMON
        )


def test_identical_jobs_of_two_experiments_run_once():
    a = spec_from_mapping("a", {"methods": ["fedavg", "local"]}, "quick", COMMON)
    b = spec_from_mapping(
        "b",
        {"methods": ["fedavg"], "grid": {"fleet.heterogeneity": ["full", "iid"]}},
        "quick",
        COMMON,
    )
    plan = plan_jobs([a, b])
    # fedavg at heterogeneity "full" (the default) is the same job in both experiments
    assert len(plan.rows) == 4 + 4
    assert len(plan.jobs) == 4 + 2
    rows_b = plan.rows_of("b")
    shared = {r.job for r in rows_b if dict(r.axes)["fleet.heterogeneity"] == "full"}
    assert shared == {"fedavg-seed0", "fedavg-seed1"}
    assert {j.kind for j in plan.jobs} == {"federated"}


PROTOCOLS = {"paper": {}, "credible": {"training.local-steps": 20, "training.lr": 0.05}}


def test_protocols_cross_every_job_and_sit_between_experiment_and_method():
    data = {
        "methods": {
            "fedavg": {"strategy": "fedavg"},
            "big": {"strategy": "fedavg", "training.lr": 0.2},
        },
        "variants": {"main": {}, "short": {"training.local-steps": 2}},
        "overrides": {"training.local-steps": 7, "training.batch-size": 32},
        "protocols": PROTOCOLS,
    }
    spec = spec_from_mapping("t2", data, "quick", COMMON)
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 2 * 2  # protocols x methods x variants x seeds
    assert [c.protocol for c in cells[:8]] == ["paper"] * 8  # protocol outermost
    by = {(c.protocol, c.method, c.variant, c.seed): dict(c.overrides) for c in cells}
    # the experiment's overrides hold under the paper protocol (it sets nothing)
    assert by[("paper", "fedavg", "main", 0)]["training.local-steps"] == 7
    # the protocol wins over the experiment's overrides ...
    assert by[("credible", "fedavg", "main", 0)]["training.local-steps"] == 20
    assert by[("credible", "fedavg", "main", 0)]["training.batch-size"] == 32
    # ... and methods and variants win over the protocol
    assert by[("credible", "big", "main", 1)]["training.lr"] == 0.2
    assert by[("credible", "fedavg", "short", 1)]["training.local-steps"] == 2
    plan = plan_jobs([spec])
    names = {j.name for j in plan.jobs}
    assert "paper-fedavg-seed0" in names  # a variant without overrides is not named
    # big + short sets every key the protocols differ in: one job for both protocols
    assert "credible-big-short-seed1" not in names
    shared = {r.job for r in plan.rows if (r.method, r.variant, r.seed) == ("big", "short", 1)}
    assert shared == {"paper-big-short-seed1"}
    assert len(plan.jobs) == 16 - 2
    assert {r.protocol for r in plan.rows_of("t2")} == {"paper", "credible"}
    assert plan.rows[0].to_dict()["protocol"] == "paper"


def test_jobs_identical_across_protocols_and_experiments_are_shared():
    protocols = {"paper": {}, "same": {"training.lr": 0.01}}  # 0.01 is the default lr
    a = spec_from_mapping("a", {"methods": ["fedavg"], "protocols": protocols}, "quick", COMMON)
    b = spec_from_mapping(
        "b", {"methods": ["fedavg", "local"], "protocols": PROTOCOLS}, "quick", COMMON
    )
    plan = plan_jobs([a, b])
    # a: one job per seed for both protocols; b adds local x 2 protocols and credible fedavg
    assert len(plan.rows) == 2 * 2 + 2 * 2 * 2
    assert len(plan.jobs) == 2 + 2 * 2 + 2
    same = {r.job for r in plan.rows if r.method == "fedavg" and r.protocol in ("paper", "same")}
    assert same == {"paper-fedavg-seed0", "paper-fedavg-seed1"}


def test_profiles_select_and_change_protocols():
    data = {"methods": ["fedavg"], "protocols": PROTOCOLS}
    profile = {"select_protocols": ["credible"], "protocols": {"credible": {"training.lr": 0.1}}}
    spec = spec_from_mapping("p", {**data, "profiles": {"quick": profile}}, "quick", COMMON)
    assert [p for p, _ in spec.protocols] == ["credible"]
    assert dict(dict(spec.protocols)["credible"]) == {
        "training.local-steps": 20,
        "training.lr": 0.1,
    }
    with pytest.raises(ConfigError, match="select_protocols"):
        spec_from_mapping("p", {**data, "select_protocols": ["nope"]}, "quick", COMMON)
    # no protocols at all: one unnamed protocol, job names as before
    plain = plan_jobs([spec_from_mapping("p", {"methods": ["fedavg"]}, "quick", COMMON)])
    assert {j.name for j in plain.jobs} == {"fedavg-seed0", "fedavg-seed1"}
    assert {r.protocol for r in plain.rows} == {""}


def test_variant_methods_restricts_a_variant():
    data = {
        "methods": ["fedavg", "hierfedcea"],
        "variants": {
            "clean": {},
            "cluster": {"attack.kind": "sign-flip", "attack.tiers": "cluster"},
        },
        "variant_methods": {"cluster": ["hierfedcea"]},
    }
    cells = spec_from_mapping("byz", data, "quick", COMMON).cells()
    assert {(c.method, c.variant) for c in cells} == {
        ("fedavg", "clean"),
        ("hierfedcea", "clean"),
        ("hierfedcea", "cluster"),
    }
    # a restriction of a variant the profile does not select is dropped
    quick = {**data, "select_variants": ["clean"]}
    assert len(spec_from_mapping("byz", quick, "quick", COMMON).cells()) == 2 * 2
    for bad in ({"nope": ["fedavg"]}, {"cluster": ["krum"]}, {"cluster": []}):
        with pytest.raises(ConfigError, match="variant_methods"):
            spec_from_mapping("byz", {**data, "variant_methods": bad}, "quick", COMMON)


def test_load_plan_takes_the_top_level_protocols():
    raw = {
        "profile": "quick",
        "output_dir": "x",
        "protocols": PROTOCOLS,
        "controls": {"clip_only": {"privacy.noise-global": 0.0}},
        "profiles": {"quick": {"seeds": [0], "protocols": {"credible": {"training.lr": 0.1}}}},
        "experiments": {"t": {"methods": ["fedavg"]}},
    }
    _, specs, plan = load_plan(raw)
    assert [p for p, _ in specs[0].protocols] == ["paper", "credible"]
    assert dict(dict(specs[0].protocols)["credible"])["training.lr"] == 0.1
    assert sorted(j.name for j in plan.jobs) == ["credible-fedavg-seed0", "paper-fedavg-seed0"]
    with pytest.raises(ConfigError, match="protocols"):
        load_plan({**raw, "protocols": ["paper"]})


def test_a_different_job_with_a_taken_name_gets_the_experiment_suffix():
    a = spec_from_mapping("a", {"methods": ["fedavg"]}, "quick", COMMON)
    b = spec_from_mapping(
        "b", {"methods": ["fedavg"], "overrides": {"training.lr": 0.05}}, "quick", COMMON
    )
    names = {j.name for j in plan_jobs([a, b]).jobs}
    assert names == {"fedavg-seed0", "fedavg-seed1", "fedavg-seed0-b", "fedavg-seed1-b"}


@pytest.mark.parametrize(
    ("data", "match"),
    [
        ({"methods": ["nope"]}, "strategy"),
        ({"methods": []}, "strategy"),
        ({"methods": ["fedavg"], "colour": 1}, "unknown keys"),
        ({"methods": ["fedavg"], "seeds": [-1]}, "seeds"),
        ({"methods": ["fedavg"], "grid": {"seed": []}}, "no values"),
        ({"methods": ["fedavg"], "overrides": {"x": [1]}}, "bool, int, float or str"),
    ],
)
def test_bad_specs_are_refused(data, match):
    with pytest.raises(ConfigError, match=match):
        spec_from_mapping("bad", data, "quick", COMMON)


def test_a_bad_override_key_is_refused_when_planned():
    spec = spec_from_mapping(
        "bad", {"methods": ["fedavg"], "overrides": {"no.such-key": 1}}, "quick", COMMON
    )
    with pytest.raises(ConfigError, match="unknown override"):
        plan_jobs([spec])


def test_deep_merge():
    assert deep_merge({"a": {"b": 1, "c": 2}, "l": [1]}, {"a": {"c": 3}, "l": [2]}) == {
        "a": {"b": 1, "c": 3},
        "l": [2],
    }


def _compose(*overrides):
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose(config_name="experiments", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.slow
def test_the_repository_configs_plan_every_experiment():
    settings, specs, plan = load_plan(_compose("experiment=all", "profile=full"))
    assert settings.profile == "full"
    names = [s.name for s in specs]
    assert names == [
        "table2",
        "heterogeneity",
        "privacy",
        "coldstart",
        "communication",
        "byzantine",
        "ablations",
    ]
    # every experiment under both protocols
    assert all([p for p, _ in s.protocols] == ["paper", "credible"] for s in specs)
    table2 = plan.rows_of("table2")
    methods = {
        "local",
        "centralized",
        "current-tl",
        "fedavg",
        "fedprox",
        "scaffold",
        "perfedavg",
        "fedper",
        "hierfedcea",
    }
    # 2 protocols x 9 methods x (main, clip-only) x 5 seeds
    assert len(table2) == 2 * 9 * 2 * 5
    assert {r.method for r in table2} == methods
    assert {r.variant for r in table2} == {"main", "clip-only"}
    assert sum(j.kind == "pooled" for j in plan.jobs) == 2 * 2 * 2 * 5
    cfg = next(j for j in plan.jobs if j.name == "paper-hierfedcea-seed0").config
    assert (cfg.fleet.num_facilities, cfg.num_server_rounds, cfg.eval.final_days) == (
        30,
        100,
        180.0,
    )
    # the clip-only control is the one block of conf/experiments.yaml, interpolated
    clip = next(j for j in plan.jobs if j.name == "paper-fedavg-clip-only-seed0").config
    assert clip.privacy.clip_only
    assert next(
        j for j in plan.jobs if j.name == "paper-local-clip-only-seed0"
    ).config.privacy.clip_only
    # the privacy sweep varies the joint target, inf is privacy off, and clip-only is its control
    eps = {r.variant for r in plan.rows_of("privacy")}
    assert eps == {"eps1", "eps2", "eps4", "eps8", "eps16", "epsinf", "clip-only"}
    # communication adds no job: it reads Table II's
    assert {r.job for r in plan.rows_of("communication")} <= {r.job for r in table2}
    # attacks on one tier only for HierFedCEA's methods; trust with and without rescaling
    byz = plan.rows_of("byzantine")
    one_tier = {r.method for r in byz if r.variant.endswith(("-global", "-cluster"))}
    assert one_tier == {"hierfedcea", "hierfedcea-normalized", "hierfedcea-no-trust"}
    tiers = {
        j.config.attack.tiers
        for j in plan.jobs
        if j.name.startswith("paper-hierfedcea-sign-flip30")
    }
    assert tiers == {"shared", "global", "cluster"}
    normalized = next(j for j in plan.jobs if j.name == "paper-hierfedcea-normalized-clean-seed0")
    assert normalized.config.strategy.trust_normalize
    # the refinement variant beside the paper's rule
    assert "refine-variant" in {r.method for r in plan.rows_of("ablations")}
    # every experiment's full settings are explicit: seeds, rounds and horizons per experiment
    for spec in specs:
        overrides = dict(spec.overrides)
        assert {
            "num-facilities",
            "num-server-rounds",
            "eval.final-days",
            "eval.round-hours",
        } <= set(overrides), spec.name


@pytest.mark.slow
def test_the_quick_profile_is_small():
    _, specs, quick = load_plan(_compose("experiment=all", "profile=quick"))
    _, _, full = load_plan(_compose("experiment=all", "profile=full"))
    assert len(quick.jobs) < len(full.jobs) / 4
    assert {j.config.fleet.num_facilities for j in quick.jobs} == {8}
    assert all(len(s.protocols) == 2 for s in specs)  # CI runs both protocols


def test_unknown_profile_is_refused():
    with pytest.raises(ConfigError, match="profile"):
        load_plan(_compose("experiment=table2", "profile=huge"))
