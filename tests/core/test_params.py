import pytest

from hierfedcea.core import HierFedCEAParams, StrategyState
from hierfedcea.errors import ConfigError, TierMapError

from ._fakes import generic_arrays


def test_defaults_are_the_papers():
    p = HierFedCEAParams()
    assert (p.tau, p.min_cluster_size, p.refine_every, p.t_warm, p.proximal_mu) == (
        0.15,
        3,
        10,
        20,
        0.01,
    )
    assert p.trust
    assert p.refine
    assert HierFedCEAParams(**p.to_dict()) == p


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("tau", -0.01),
        ("tau", 1.5),
        ("tau", float("nan")),
        ("tau", "0.1"),
        ("min_cluster_size", 0),
        ("min_cluster_size", 2.5),
        ("min_cluster_size", True),
        ("refine_every", 0),
        ("t_warm", -1),
        ("t_warm_steps", -5),
        ("proximal_mu", -0.01),
        ("proximal_mu", float("inf")),
        ("trust", 1),
        ("refine", "yes"),
        ("new_cluster_init", "mean"),
    ],
)
def test_bad_params_are_refused_naming_the_value(field, value):
    with pytest.raises(ConfigError) as info:
        HierFedCEAParams(**{field: value})
    assert field in str(info.value)
    assert f"Found {value!r}" in str(info.value)


@pytest.mark.parametrize(
    ("field", "boundary", "beyond"),
    [
        ("tau", 0.0, -1e-12),
        ("tau", 1.0, 1.0 + 1e-12),
        ("min_cluster_size", 1, 0),
        ("refine_every", 1, 0),
        ("t_warm", 0, -1),
        ("t_warm_steps", 0, -1),
        ("proximal_mu", 0.0, -1e-12),
    ],
)
def test_a_boundary_value_is_kept_and_the_next_one_out_is_refused(field, boundary, beyond):
    params = HierFedCEAParams(**{field: boundary})
    assert getattr(params, field) == boundary
    assert params.to_dict() == {**HierFedCEAParams().to_dict(), field: boundary}
    with pytest.raises(ConfigError, match=field):
        HierFedCEAParams(**{field: beyond})


def test_every_new_cluster_init_is_accepted():
    for init in ("fleet-mean", "initial"):
        assert HierFedCEAParams(new_cluster_init=init).new_cluster_init == init


def test_unknown_tier_names_are_refused():
    tier_map = {"encoder/w": "global", "head.w": "clustr", "head.b": "local"}
    with pytest.raises(TierMapError, match="'clustr'") as info:
        StrategyState.initial(tier_map, generic_arrays())
    assert isinstance(info.value, ConfigError)


def test_tier_map_must_cover_the_model():
    with pytest.raises(TierMapError, match=r"head\.b"):
        StrategyState.initial({"encoder/w": "global", "head.w": "cluster"}, generic_arrays())
