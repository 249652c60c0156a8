"""Local training: plain vs DP-SGD, local-tier handling, proximal term, facility-level DP."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch
from torch import nn

from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.tiers import TierMap
from hierfedcea.training import LocalTrainer, local_train, mse, predict
from tests.privacy._stats import assert_std

N = 2_000
SHARED = [*PAPER_TIER_MAP.names("global"), *PAPER_TIER_MAP.names("cluster")]
LOCAL = PAPER_TIER_MAP.names("local")


def _data(n: int = N, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 7)).astype(np.float32), rng.normal(size=(n, 3)).astype(np.float32)


def _model(seed: int = 0, dtype: torch.dtype = torch.float32) -> PIDMLP:
    return PIDMLP(torch.Generator().manual_seed(seed)).to(dtype)


def _exact_outputs(model: nn.Module, X: np.ndarray) -> np.ndarray:
    """The float64 model's own outputs: as targets they make the data gradient exactly 0."""
    with torch.no_grad():
        return model(torch.from_numpy(X.astype(np.float64))).numpy()


def _gen(seed: int = 1) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


@pytest.mark.parametrize(("dtype", "rtol"), [(torch.float64, 1e-12), (torch.float32, 2e-6)])
def test_dp_with_zero_noise_and_unreachable_clip_equals_plain_sgd(
    dtype: torch.dtype, rtol: float
) -> None:
    X, Y = _data()
    cfg = PrivacyConfig(
        clip_global=1e9,
        clip_cluster=1e9,
        clip_local=1e9,
        noise_global=0.0,
        noise_cluster=0.0,
        noise_local=0.0,
        reproducible_noise=True,  # the same seeded batches as the plain run
    )
    dp_model, plain_model = _model(dtype=dtype), _model(dtype=dtype)
    dp = LocalTrainer(dp_model, PAPER_TIER_MAP, privacy=cfg)
    plain = LocalTrainer(plain_model, PAPER_TIER_MAP)  # same Poisson sampling by default
    ref = {n: v + 0.3 for n, v in state_arrays(dp_model).items()}  # prox term active
    r_dp = dp.train(X, Y, steps=5, prox_ref=ref, generator=_gen())
    r_plain = plain.train(X, Y, steps=5, prox_ref=ref, generator=_gen())
    assert r_dp.batch_sizes == r_plain.batch_sizes
    assert r_dp.mean_loss == pytest.approx(r_plain.mean_loss, rel=rtol)
    moved = False
    for (name, a), (_, b) in zip(
        dp_model.named_parameters(), plain_model.named_parameters(), strict=True
    ):
        torch.testing.assert_close(a, b, rtol=rtol, atol=rtol * 1e-2, msg=name)
        moved |= not torch.equal(a, _model(dtype=dtype).get_parameter(name))
    assert moved
    assert r_dp.spend is not None
    assert r_dp.spend.joint.rdp == float("inf")  # z = 0 is no privacy, and says so


def test_frozen_local_tier_does_not_change() -> None:
    X, Y = _data()
    model = _model()
    cfg = PrivacyConfig(local_tier="frozen", noise_global=1.0, noise_cluster=1.0)
    before = state_arrays(model)
    result = LocalTrainer(model, PAPER_TIER_MAP, privacy=cfg).train(X, Y)
    after = state_arrays(model)
    for name in LOCAL:
        np.testing.assert_array_equal(after[name], before[name])
    assert any(not np.array_equal(after[n], before[n]) for n in SHARED)
    assert result.ledger is not None
    assert result.ledger.noise.tiers == ("global", "cluster")


def test_noised_local_tier_is_trained_and_counted() -> None:
    X, Y = _data()
    model = _model()
    cfg = PrivacyConfig(noise_global=1.0, noise_cluster=1.0, noise_local=2.0)
    before = state_arrays(model)
    result = LocalTrainer(model, PAPER_TIER_MAP, privacy=cfg).train(X, Y)
    assert not np.array_equal(state_arrays(model)["out_d.bias"], before["out_d.bias"])
    assert result.spend is not None
    assert [name for name, _ in result.spend.rows()] == ["joint", "global", "cluster", "local"]
    assert result.spend.joint.noise_multiplier == pytest.approx((2.0 + 2.0**-2) ** -0.5)
    frozen = PrivacyConfig(noise_global=1.0, noise_cluster=1.0, local_tier="frozen")
    r_frozen = LocalTrainer(_model(), PAPER_TIER_MAP, privacy=frozen).train(X, Y)
    assert r_frozen.spend is not None
    assert result.spend.joint.rdp > r_frozen.spend.joint.rdp  # type: ignore[operator]


def test_after_release_trains_local_only_at_the_end_and_closes_the_ledger() -> None:
    X, Y = _data()
    model = _model()
    cfg = PrivacyConfig(local_tier="after_release", noise_global=1.0, noise_cluster=1.0)
    trainer = LocalTrainer(model, PAPER_TIER_MAP, privacy=cfg)
    before = state_arrays(model)
    ledger = None
    for _ in range(3):
        ledger = trainer.train(X, Y, ledger=ledger).ledger
    mid = state_arrays(model)
    np.testing.assert_array_equal(mid["out_d.bias"], before["out_d.bias"])
    final = trainer.personalize(X, Y, steps=20, generator=_gen(), ledger=ledger)
    after = state_arrays(model)
    assert not np.array_equal(after["out_d.bias"], mid["out_d.bias"])
    for name in SHARED:
        np.testing.assert_array_equal(after[name], mid[name])
    assert final.ledger is not None
    assert final.ledger.closed
    assert final.ledger.steps == ledger.steps  # type: ignore[union-attr]
    with pytest.raises(ConfigError, match="closed"):
        trainer.train(X, Y, ledger=final.ledger)
    noised = LocalTrainer(
        _model(),
        PAPER_TIER_MAP,
        privacy=PrivacyConfig(noise_global=1.0, noise_cluster=1.0, noise_local=1.0),
    )
    with pytest.raises(ConfigError, match="after_release"):
        noised.personalize(X, Y, steps=1)


def test_proximal_gradient_is_mu_times_theta_minus_ref() -> None:
    """Closed form: with targets equal to the model's own outputs the data gradient is 0, so
    one step moves every shared parameter by -lr mu (theta - ref) and the local tier not at all."""
    X, _ = _data(256)
    for privacy in (None, PrivacyConfig(noise_global=0.0, noise_cluster=0.0, noise_local=0.0)):
        model = _model(dtype=torch.float64)
        Y = _exact_outputs(model, X)
        theta = {n: v.astype(np.float64) for n, v in state_arrays(model).items()}
        offset = np.random.default_rng(3)
        ref = {n: v + offset.normal(size=v.shape) for n, v in theta.items()}
        lr, mu = 0.1, 0.5
        trainer = LocalTrainer(model, PAPER_TIER_MAP, privacy=privacy, lr=lr, prox_mu=mu)
        trainer.train(X.astype(np.float64), Y, steps=1, prox_ref=ref)  # sampling is irrelevant
        after = {n: p.detach().numpy() for n, p in model.named_parameters()}
        for name in SHARED:
            expected = theta[name] - lr * mu * (theta[name] - ref[name])
            np.testing.assert_allclose(after[name], expected, rtol=1e-12, atol=1e-14)
        for name in LOCAL:
            np.testing.assert_allclose(after[name], theta[name], rtol=0, atol=1e-14)


def test_measured_noise_std_of_a_training_step() -> None:
    """Zero data gradient and mu = 0: a step moves tier t by lr * N(0, (z_t C_t)^2) / B."""
    X, _ = _data(1000)
    model = _model(dtype=torch.float64)
    Y = _exact_outputs(model, X)
    cfg = PrivacyConfig(
        clip_global=0.5,
        clip_cluster=2.0,
        noise_global=1.5,
        noise_cluster=0.7,
        local_tier="frozen",
        reproducible_noise=True,  # a deterministic statistical test (false-alarm rate ALPHA)
    )
    lr, b = 0.5, 64
    trainer = LocalTrainer(model, PAPER_TIER_MAP, privacy=cfg, lr=lr, prox_mu=0.0, batch_size=b)
    start = state_arrays(model)
    gen = _gen(7)
    moves: dict[str, list[np.ndarray]] = {"global": [], "cluster": []}
    for _ in range(1500):
        trainer.load(start)
        trainer.train(X.astype(np.float64), Y, steps=1, generator=gen, account_spend=False)
        now = {n: p.detach().numpy() for n, p in model.named_parameters()}
        for tier in moves:
            moves[tier].append(
                np.concatenate([(now[n] - start[n]).ravel() for n in PAPER_TIER_MAP.names(tier)])
            )
    for tier, (z, c) in {"global": (1.5, 0.5), "cluster": (0.7, 2.0)}.items():
        assert_std(np.stack(moves[tier]), lr * z * c / b)


def test_facility_mode_clips_and_noises_the_round_update() -> None:
    X, Y = _data()
    model = _model()
    cfg = PrivacyConfig(
        mode="facility", clip_global=1e-3, clip_cluster=1e-3, noise_global=0.0, noise_cluster=0.0
    )
    trainer = LocalTrainer(model, PAPER_TIER_MAP, privacy=cfg, lr=0.5)
    start = state_arrays(model)
    result = trainer.train(X, Y, steps=5)
    after = state_arrays(model)
    for tier in ("global", "cluster"):
        names = PAPER_TIER_MAP.names(tier)
        now = np.concatenate([after[n].ravel() for n in names])
        delta = now.astype(np.float64) - np.concatenate([start[n].ravel() for n in names])
        # the clipped update is exact; storing start + update in float32 rounds each
        # parameter by at most one ulp of its new value (the batches are secret, so the
        # slack must hold for any draw, not for one seed)
        rounding = np.linalg.norm(np.spacing(np.abs(now)).astype(np.float64))
        assert np.linalg.norm(delta) <= 1e-3 * (1 + 1e-6) + rounding
        assert result.update_norms[tier] > 1e-3
    assert not np.array_equal(after["out_d.bias"], start["out_d.bias"])  # local trained, kept
    assert result.ledger is not None
    assert result.ledger.segments == ((1.0, 1),)


def test_secure_rng_trains_and_a_seed_needs_the_reproducible_opt_in() -> None:
    X, Y = _data()
    cfg = PrivacyConfig(secure_rng=True, noise_global=1.0, noise_cluster=1.0, noise_local=1.0)
    trainer = LocalTrainer(_model(), PAPER_TIER_MAP, privacy=cfg)
    result = trainer.train(X, Y)
    assert result.steps == 5
    with pytest.raises(ConfigError, match="reproducible_noise=True"):
        trainer.train(X, Y, generator=_gen())
    # the one switch: reproducible noise replaces the secret source, whatever secure_rng says
    seeded = PrivacyConfig(
        secure_rng=True,
        reproducible_noise=True,
        noise_global=1.0,
        noise_cluster=1.0,
        noise_local=1.0,
    )
    a, b = _model(), _model()
    for model in (a, b):
        LocalTrainer(model, PAPER_TIER_MAP, privacy=seeded).train(X, Y, generator=_gen())
    for (name, pa), (_, pb) in zip(a.named_parameters(), b.named_parameters(), strict=True):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=name)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda X, Y: (X.astype(np.float32) * np.nan, Y), "NaN"),
        (lambda X, Y: (X[:, 0], Y), "2-D"),
        (lambda X, Y: (X, Y[:10]), "rows"),
        (lambda X, Y: (X[:0], Y[:0]), "n = 0"),
    ],
)
def test_bad_data_is_refused(mutate, match: str) -> None:  # type: ignore[no-untyped-def]
    X, Y = mutate(*_data(100))
    with pytest.raises(ConfigError, match=match):
        LocalTrainer(_model(), PAPER_TIER_MAP).train(X, Y, generator=_gen())


def test_bad_settings_are_refused() -> None:
    model = _model()
    with pytest.raises(ConfigError, match=re.escape("-0.1")):
        LocalTrainer(model, PAPER_TIER_MAP, prox_mu=-0.1)
    with pytest.raises(ConfigError, match=re.escape("0.0")):
        LocalTrainer(model, PAPER_TIER_MAP, lr=0.0)
    with pytest.raises(ConfigError, match="Poisson"):
        LocalTrainer(
            model,
            PAPER_TIER_MAP,
            privacy=PrivacyConfig(noise_global=1.0, noise_cluster=1.0, noise_local=1.0),
            sampling="uniform",
        )
    with pytest.raises(ConfigError, match="plan_privacy"):
        LocalTrainer(model, PAPER_TIER_MAP, privacy=PrivacyConfig())
    X, Y = _data(100)
    with pytest.raises(ConfigError, match="delta"):  # delta 0.02 is not < 1/n = 0.01
        LocalTrainer(
            model,
            PAPER_TIER_MAP,
            privacy=PrivacyConfig(delta=0.02, noise_global=1.0, noise_cluster=1.0, noise_local=1.0),
        ).train(X, Y)
    with pytest.raises(ConfigError, match="prox_ref"):
        LocalTrainer(model, PAPER_TIER_MAP).train(X, Y, prox_ref={"phys.weight": np.zeros((3, 5))})


def test_ledger_must_match_the_plan() -> None:
    X, Y = _data()
    plan = plan_privacy(
        PrivacyConfig(local_tier="frozen"), PAPER_TIER_MAP, rounds=10, num_examples=N
    )
    trainer = LocalTrainer(_model(), PAPER_TIER_MAP, privacy=plan)
    ledger = trainer.train(X, Y).ledger
    other = LocalTrainer(
        _model(),
        PAPER_TIER_MAP,
        privacy=PrivacyConfig(local_tier="frozen", noise_global=1.0, noise_cluster=1.0),
    )
    with pytest.raises(ConfigError, match="does not match"):
        other.train(X, Y, ledger=ledger)
    ledger2 = trainer.train(X, Y, ledger=ledger).ledger
    assert ledger2 is not None
    assert ledger2.rounds == 2
    assert ledger2.segments == ((64 / N, 10),)


def test_uniform_sampling_draws_fixed_size_batches() -> None:
    X, Y = _data()
    result = LocalTrainer(_model(), PAPER_TIER_MAP, sampling="uniform").train(
        X, Y, generator=_gen()
    )
    assert result.batch_sizes == (64,) * 5
    assert result.examples_seen == 320
    # with the CSPRNG (facility-level DP) the subsets come from its uniforms, not torch's RNG
    secure = PrivacyConfig(mode="facility", secure_rng=True, noise_global=1.0, noise_cluster=1.0)
    trainer = LocalTrainer(_model(), PAPER_TIER_MAP, privacy=secure, sampling="uniform")
    state = torch.random.get_rng_state()
    r2 = trainer.train(X, Y)
    assert r2.batch_sizes == (64,) * 5
    assert torch.equal(torch.random.get_rng_state(), state)  # the global generator is untouched


def test_local_train_reuses_one_trainer_per_model() -> None:
    X, Y = _data()
    model = _model()
    cfg = PrivacyConfig(noise_global=1.0, noise_cluster=1.0, noise_local=1.0)
    local_train(model, X, Y, tier_map=PAPER_TIER_MAP, privacy=cfg)
    hooks = sum(len(m._forward_hooks) for m in model.modules())
    result = local_train(model, X, Y, tier_map=PAPER_TIER_MAP, privacy=cfg)
    assert sum(len(m._forward_hooks) for m in model.modules()) == hooks
    assert result.steps == 5
    assert 0 < result.examples_seen < 5 * N


def test_predict_and_mse() -> None:
    X, Y = _data(50)
    model = _model()
    with torch.no_grad():
        expected = model(torch.from_numpy(X)).numpy()
    np.testing.assert_allclose(predict(model, X), expected)
    assert mse(model, X, Y) == pytest.approx(float(np.mean((expected - Y) ** 2)), rel=1e-6)


def test_drop_in_model_with_its_own_tier_map() -> None:
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(7, 8), nn.Tanh(), nn.Linear(8, 3))
    tmap = TierMap.from_groups(
        {"global": ["0.weight", "0.bias"], "cluster": ["2.weight"], "local": ["2.bias"]}
    )
    X, Y = _data()
    plan = plan_privacy(PrivacyConfig(), tmap, rounds=20, num_examples=N)
    trainer = LocalTrainer(model, tmap, privacy=plan)
    assert trainer.dp is not None
    assert trainer.dp.per_sample.lean
    before = mse(model, X, Y)
    ledger = None
    for _ in range(20):
        ledger = trainer.train(X, Y, ledger=ledger, account_spend=False).ledger
    assert np.isfinite(mse(model, X, Y))
    assert mse(model, X, Y) != before
