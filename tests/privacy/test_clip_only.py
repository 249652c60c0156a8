"""Clip-only: DP-SGD's per-example clipping without noise, for every method; never an epsilon."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.results import read_final
from hierfedcea.training import LocalTrainer
from tests.privacy._runs import Spy, run, small

ZERO_NOISE = {"noise_global": 0.0, "noise_cluster": 0.0, "noise_local": 0.0}


def _data(n: int = 500) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, 7)).astype(np.float32) * 3.0
    return X, rng.normal(size=(n, 3)).astype(np.float32) * 5.0  # large errors: clipping bites


@pytest.mark.parametrize("local_tier", ["noised", "frozen"])
def test_clip_only_equals_dp_with_zero_noise_in_the_trainer(local_tier: str) -> None:
    X, Y = _data()
    clip = PrivacyConfig(mode="clip-only", local_tier=local_tier, clip_global=0.3)
    dp0 = PrivacyConfig(
        local_tier=local_tier, clip_global=0.3, reproducible_noise=True, **ZERO_NOISE
    )
    models = [PIDMLP(torch.Generator().manual_seed(0)) for _ in range(3)]
    start = state_arrays(models[0])
    results = []
    for model, cfg in zip(models, (clip, dp0, None), strict=True):
        plan = plan_privacy(cfg, PAPER_TIER_MAP, rounds=3, num_examples=len(X)) if cfg else None
        trainer = LocalTrainer(model, PAPER_TIER_MAP, privacy=plan, lr=0.05)
        for r in range(3):
            gen = torch.Generator().manual_seed(10 + r)
            results.append(trainer.train(X, Y, generator=gen, server_round=r + 1))
    clip_res, dp_res = results[:3], results[3:6]
    for a, b in zip(models[0].parameters(), models[1].parameters(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)  # bit-identical
    assert any(  # and clipping did something: plain SGD on the same batches differs
        not torch.equal(a, c)
        for a, c in zip(models[0].parameters(), models[2].parameters(), strict=True)
    )
    assert any(not np.array_equal(v, start[n]) for n, v in state_arrays(models[0]).items())
    assert all(r.ledger is None and r.spend is None for r in clip_res)  # not private: no epsilon
    assert all(r.spend is not None and r.spend.joint.rdp == float("inf") for r in dp_res)


@pytest.mark.slow
def test_every_method_runs_clip_only_and_it_equals_dp_with_zero_noise(tmp_path) -> None:
    methods = ("hierfedcea", "fedavg", "scaffold", "perfedavg", "fedper")
    jobs = []
    for m in methods:
        jobs.append({"name": f"{m}-clip", "strategy": m, "privacy.mode": "clip-only"})
        zero = {f"privacy.noise-{t}": 0.0 for t in ("global", "cluster", "local")}
        jobs.append({"name": f"{m}-z0", "strategy": m, "privacy.reproducible-noise": True, **zero})
    spy = Spy()
    run(small(jobs=json.dumps(jobs), **{"eval.round-hours": 0.0}), tmp_path, spy)
    for m in methods:
        clip = {(r.node, r.server_round): r for r in spy.of("train", f"{m}-clip")}
        zero = {(r.node, r.server_round): r for r in spy.of("train", f"{m}-z0")}
        assert clip.keys() == zero.keys()
        assert len(clip) == 3 * 2
        for key, reply in clip.items():
            a, b = reply.arrays, zero[key].arrays
            assert a.keys() == b.keys()
            for name in a:
                if key[1] == 1:  # the same round-0 model in: bit-identical out
                    np.testing.assert_array_equal(a[name], b[name], err_msg=f"{m} {key} {name}")
                else:  # Flower samples the nodes in random order: the aggregates differ in ulps
                    np.testing.assert_allclose(a[name], b[name], rtol=1e-5, atol=1e-7)
            assert not any(k.startswith("privacy.") for k in reply.metrics), m
            assert zero[key].metrics["privacy.epsilon-joint-rdp"] == float("inf")
        notes = json.loads((tmp_path / f"{m}-clip" / "config.json").read_text())["privacy_notes"]
        assert any("not private" in n for n in notes)
        final = read_final(tmp_path / f"{m}-clip")
        assert not any(
            k.startswith("privacy.epsilon") for f in final["facilities"].values() for k in f
        )
