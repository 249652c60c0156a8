"""The pooled baselines: budgets, which data each model sees, the shared output format."""

from __future__ import annotations

import json

import pytest
import torch

from hierfedcea.clients.facility import FacilityData, facility_data
from hierfedcea.config import RunConfig, with_overrides
from hierfedcea.errors import ConfigError
from hierfedcea.experiments import pooled
from hierfedcea.experiments.pooled import (
    pooled_budget,
    run_pooled,
    train_centralized,
    train_current_tl,
)
from hierfedcea.results import read_final


def small(**extra) -> RunConfig:
    return with_overrides(
        RunConfig(),
        {
            "num-facilities": 3,
            "num-server-rounds": 2,
            "fleet.data-days": 0.5,
            "eval.final-days": 0.02,
            **extra,
        },
    )


def test_budgets_match_the_federated_fleet():
    cfg = with_overrides(RunConfig(), {"strategy": "centralized"})
    assert pooled_budget(cfg).pretrain_steps == 30 * 100 * 5  # K T E minibatches
    assert pooled_budget(cfg).finetune_steps == 0
    tl = with_overrides(cfg, {"strategy": "current-tl"})
    assert pooled_budget(tl).pretrain_steps == 29 * 100 * 5
    assert pooled_budget(tl).finetune_steps == 100 * 5  # what Local-Only trains in total
    with pytest.raises(ConfigError, match="not a pooled method"):
        pooled_budget(with_overrides(cfg, {"strategy": "fedavg"}))


def test_pooled_training_set_concatenates_the_training_splits():
    cfg = small()
    X, Y = pooled.pooled_training_set(cfg, [0, 2])
    parts = [facility_data(cfg, i) for i in (0, 2)]
    assert torch.equal(X, torch.cat([p.X_train for p in parts]))
    assert torch.equal(Y, torch.cat([p.Y_train for p in parts]))


POISON = 1e4  # a label no facility has (scaled gains are O(1)): its squared error is ~1e8


def _poison(monkeypatch, target: int) -> None:
    """Give the target facility absurd labels: any batch drawn from them explodes the loss."""
    real = pooled.facility_data

    def fake(cfg, index, days=None):
        data = real(cfg, index, days)
        if index != target:
            return data
        return FacilityData(
            data.X_train, torch.full_like(data.Y_train, POISON), data.X_val, data.Y_val
        )

    monkeypatch.setattr(pooled, "facility_data", fake)


def test_current_tl_never_pretrains_on_the_target_facility(monkeypatch, one_torch_thread):
    cfg = small(strategy="current-tl")
    seen: list[list[int]] = []
    real = pooled.pooled_training_set
    monkeypatch.setattr(
        pooled, "pooled_training_set", lambda c, idx: seen.append(list(idx)) or real(c, idx)
    )
    _poison(monkeypatch, target=1)
    _, info = train_current_tl(cfg, 1)
    assert seen == [[0, 2]]
    assert info["pretrain-loss"] < 100.0  # the poisoned labels never entered pre-training
    assert info["finetune-loss"] > 1e6  # ... and fine-tuning used exactly those data


def test_centralized_pools_every_facility(monkeypatch, one_torch_thread):
    cfg = small(strategy="centralized")
    _poison(monkeypatch, target=2)
    _, loss = train_centralized(cfg)
    assert loss > 1e6  # a third of the pooled batches come from the poisoned facility


def test_run_pooled_writes_the_federated_output_format(tmp_path, one_torch_thread):
    jobs = json.dumps(
        [{"name": "c", "strategy": "centralized"}, {"name": "t", "strategy": "current-tl"}]
    )
    cfg = small(strategy="centralized", jobs=jobs)
    out = run_pooled(cfg, output_dir=tmp_path, workers=1, echo=False)
    for name in ("c", "t"):
        final = read_final(out / name)
        assert set(final["facilities"]) == {"F00", "F01", "F02"}
        assert final["fleet"]["rmse_vpd_kpa.mean"] > 0
        assert final["rounds"] == 2
        meta = json.loads((out / name / "config.json").read_text())
        assert meta["run_config"]["num-facilities"] == 3
        assert meta["pooled"]["privacy"].startswith("none")
    assert json.loads((out / "run.json").read_text())["jobs"]["t"]["failed"] is None
    # one model for everyone: every facility of Centralized deploys the same gains' network
    with pytest.raises(ConfigError, match="run_pooled runs"):
        run_pooled(small(strategy="fedavg"), output_dir=tmp_path / "x")


def test_pooled_evaluation_is_the_federated_final_evaluation(tmp_path, one_torch_thread):
    from hierfedcea.clients.facility import evaluate_model

    cfg = small(strategy="centralized")
    arrays, _ = train_centralized(cfg)
    out = run_pooled(cfg, output_dir=tmp_path, echo=False)
    final = read_final(out)
    ref = evaluate_model(
        cfg, 1, arrays, days=cfg.eval.final_days, start_day=cfg.eval.final_start_day, final=True
    )
    assert final["facilities"]["F01"]["rmse_vpd_kpa"] == pytest.approx(
        ref["rmse_vpd_kpa"], rel=1e-12
    )


CLIP_ONLY = {"privacy.noise-global": 0.0, "privacy.noise-cluster": 0.0, "privacy.noise-local": 0.0}


def test_clip_only_is_zero_noise_dp_sgd():
    assert not pooled.is_clip_only(RunConfig().privacy)  # calibrated noise: DP
    assert pooled.is_clip_only(small(**CLIP_ONLY).privacy)
    assert not pooled.is_clip_only(small(**CLIP_ONLY, **{"privacy.mode": "none"}).privacy)
    assert not pooled.is_clip_only(small(**{"privacy.noise-global": 0.0}).privacy)


def test_the_clip_only_control_clips_the_pooled_baselines(one_torch_thread):
    base = small(strategy="centralized")
    plain, _ = train_centralized(base)
    # the default DP setting is ignored by the pooled baselines: plain SGD, bit for bit
    dp, _ = train_centralized(with_overrides(base, {"privacy.target-epsilon-joint": 2.0}))
    assert all(torch.equal(torch.as_tensor(plain[k]), torch.as_tensor(dp[k])) for k in plain)
    # clipping that never binds, no noise: plain SGD through the per-example path
    loose = {**CLIP_ONLY, "privacy.clip-global": 1e9}
    same, _ = train_centralized(with_overrides(base, loose))
    for k in plain:
        torch.testing.assert_close(
            torch.as_tensor(same[k]), torch.as_tensor(plain[k]), rtol=2e-5, atol=1e-6
        )
    # clipping that binds changes the model (and Current-TL's too)
    tight = {**CLIP_ONLY, "privacy.clip-global": 1e-3}
    clipped, _ = train_centralized(with_overrides(base, tight))
    assert max(float(abs(clipped[k] - plain[k]).max()) for k in plain) > 1e-3
    tl_plain, _ = train_current_tl(small(strategy="current-tl"), 0)
    tl_clip, _ = train_current_tl(small(strategy="current-tl", **tight), 0)
    assert max(float(abs(tl_clip[k] - tl_plain[k]).max()) for k in tl_plain) > 1e-3


def test_local_only_clips_in_its_clip_only_control():
    from hierfedcea.clients.algorithms import _plan
    from hierfedcea.methods import tier_map_for

    for strategy in ("local", "fedavg", "hierfedcea"):
        cfg = small(strategy=strategy, **CLIP_ONLY)
        plan = _plan(cfg, tier_map_for(cfg), 1000)
        assert plan is not None, strategy
        assert plan.noise is not None, strategy
        assert set(plan.noise.noise_multipliers) == {0.0}, strategy
        assert set(plan.noise.clip_norms) == {1.0}, strategy
    assert _plan(small(strategy="local"), tier_map_for(small(strategy="local")), 1000) is None
