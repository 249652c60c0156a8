"""The pooled baselines: budgets, which data each model sees, the shared output format."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from flwr.app import ConfigRecord, Message, MessageType, RecordDict

from hierfedcea.client_app import app as client_app
from hierfedcea.clients.facility import FacilityData, evaluate_model, facility_data
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.errors import ConfigError
from hierfedcea.experiments import pooled
from hierfedcea.experiments.pooled import (
    pooled_budget,
    run_pooled,
    train_centralized,
    train_current_tl,
    train_current_tl_all,
)
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.model import state_arrays
from hierfedcea.results import read_final
from hierfedcea.strategies.records import arrays_to_record
from hierfedcea.strategies.registry import initial_model
from hierfedcea.tiers import Tier, record_key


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


def test_current_tl_batched_equals_each_facility_trained_alone(one_torch_thread):
    cfg = small(strategy="current-tl")
    batched = train_current_tl_all(cfg)
    assert len(batched) == 3
    for index, (arrays, info) in enumerate(batched):
        alone, alone_info = train_current_tl(cfg, index)
        for name, value in alone.items():
            np.testing.assert_allclose(arrays[name], value, rtol=1e-4, atol=1e-5, err_msg=name)
        assert info["pretrain-loss"] == pytest.approx(alone_info["pretrain-loss"], rel=1e-5)
        assert info["finetune-loss"] == pytest.approx(alone_info["finetune-loss"], rel=1e-5)


def test_current_tl_batched_leaves_each_target_out_of_its_pretraining(
    monkeypatch, one_torch_thread
):
    cfg = small(strategy="current-tl")
    _poison(monkeypatch, target=1)
    infos = [info for _, info in train_current_tl_all(cfg)]
    assert infos[1]["pretrain-loss"] < 100.0  # facility 1's poisoned rows were left out
    assert infos[1]["finetune-loss"] > 1e6
    assert infos[0]["pretrain-loss"] > 1e6  # ... and the others pre-trained on them
    assert infos[2]["pretrain-loss"] > 1e6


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
    """The Centralized model, sent to a federated facility in a final EVALUATE message (a
    FedAvg job: every parameter global), scores what run_pooled wrote for that facility."""
    cfg = small(strategy="centralized")
    arrays, _ = train_centralized(cfg)
    final = read_final(run_pooled(cfg, output_dir=tmp_path, echo=False))
    # send-metrics: the evaluation in the reply itself (by default it stays at the facility)
    fed = with_overrides(
        cfg, {"strategy": "fedavg", "privacy.mode": "none", "privacy.send-metrics": True}
    )
    grid = InProcessGrid(client_app, 3, run_config=to_run_config(fed))
    content = RecordDict(
        {
            "arrays": arrays_to_record({record_key(Tier.GLOBAL, n): v for n, v in arrays.items()}),
            "config": ConfigRecord({"job-index": 0, "server-round": fed.num_server_rounds}),
        }
    )
    (reply,) = grid.send_and_receive(
        [Message(content, dst_node_id=2, message_type=MessageType.EVALUATE)]
    )
    assert not reply.has_error()
    federated = reply.content["metrics"]
    pooled_f01 = final["facilities"]["F01"]
    for key in ("rmse_vpd_kpa", "energy_kwh_m2_day", "time_in_band_pct", "num-examples"):
        assert pooled_f01[key] == pytest.approx(federated[key], rel=1e-12), key
    # the deployed model is the trained one: the round-0 model scores differently
    untrained = evaluate_model(
        cfg,
        1,
        state_arrays(initial_model(cfg)),
        days=cfg.eval.final_days,
        start_day=cfg.eval.final_start_day,
        final=True,
    )
    assert untrained["rmse_vpd_kpa"] != pytest.approx(pooled_f01["rmse_vpd_kpa"], rel=1e-6)


#: The clip-only control as conf/experiments.yaml defines it (the privacy config's mode).
CLIP_ONLY = {"privacy.mode": "clip-only"}
ZERO_NOISE = {"privacy.noise-global": 0.0, "privacy.noise-cluster": 0.0, "privacy.noise-local": 0.0}


def test_clip_only_is_the_mode_or_zero_noise_dp_sgd():
    assert not pooled.is_clip_only(RunConfig().privacy)  # calibrated noise: DP
    assert pooled.is_clip_only(small(**CLIP_ONLY).privacy)
    assert pooled.is_clip_only(small(**ZERO_NOISE).privacy)  # DP-SGD with every z_t = 0
    assert not pooled.is_clip_only(small(**ZERO_NOISE, **{"privacy.mode": "none"}).privacy)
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
        plan = _plan(cfg, tier_map_for(cfg), 1000, cfg.training.local_steps)
        assert plan is not None, strategy
        assert plan.noise is not None, strategy
        assert set(plan.noise.noise_multipliers) == {0.0}, strategy
        assert set(plan.noise.clip_norms) == {1.0}, strategy
    local = small(strategy="local")
    assert _plan(local, tier_map_for(local), 1000, local.training.local_steps) is None
