"""The facility ClientApp behind an in-process Grid: what it sends, what it keeps."""

from __future__ import annotations

import json

import numpy as np
import pytest
from flwr.app import Message

from hierfedcea.client_app import app as client_app
from hierfedcea.clients.durable import durable_state
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.errors import ConfigError
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.model import PAPER_TIER_MAP
from hierfedcea.results import read_final, read_rounds
from hierfedcea.server_app import run_jobs
from hierfedcea.strategies.records import record_to_arrays
from hierfedcea.tiers import Tier
from tests.runconfig import small_config

SMALL = {
    "num-facilities": 4,
    "num-server-rounds": 3,
    "fleet.data-days": 1.0,
    "eval.round-hours": 1.0,
    "eval.final-days": 0.25,
    "engine.checkpoint-every": 0,
}


def small(**extra: object) -> RunConfig:
    return small_config(SMALL, **extra)


def run_in_process(cfg: RunConfig, tmp_path, tamper=None) -> InProcessGrid:
    cfg = with_overrides(cfg, {"output-dir": str(tmp_path)})
    grid = InProcessGrid(
        client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg), tamper=tamper
    )
    run_jobs(grid, cfg, echo=False)
    return grid


def test_replies_carry_only_the_shared_tiers_and_scalar_metrics(tmp_path):
    replies: list[Message] = []

    def spy(node: int, reply: Message) -> Message:
        replies.append(reply)
        return reply

    grid = run_in_process(small(), tmp_path, tamper=spy)
    train = [r for r in replies if r.metadata.message_type == "train"]
    assert len(train) == 4 * 3
    shared = {f"global/{n}" for n in PAPER_TIER_MAP.names(Tier.GLOBAL)} | {
        f"cluster/{n}" for n in PAPER_TIER_MAP.names(Tier.CLUSTER)
    }
    for reply in train:
        content = reply.content
        assert set(content.keys()) == {"arrays", "metrics", "facility"}
        arrays = record_to_arrays(content["arrays"])
        assert set(arrays) == shared  # no local tier, nothing else
        assert sum(a.size for a in arrays.values()) == 35
        assert all(isinstance(v, float) for v in content["metrics"].values())
        assert set(content["facility"].keys()) == {"facility-id", "crop-family"}
    for reply in replies:  # evaluate replies too: metrics only
        assert "out_d.bias" not in json.dumps(
            {k: list(v.keys()) for k, v in reply.content.array_records.items()}
        )
    # the local tier was trained and is kept in the facility's own store (never sent)
    facilities = read_rounds(tmp_path)[-1]["facilities"]
    assert len(facilities) == 4
    local = {
        fid: durable_state({}, str(tmp_path), 1, fid, "hierfedcea-full-seed0").load(3)
        for fid in facilities
    }
    assert all(fs is not None and fs.rounds == 3 for fs in local.values())
    assert any(abs(float(fs.local["out_d.bias"][0])) > 0 for fs in local.values() if fs)
    assert not any(ctx.state.config_records for ctx in grid.contexts.values())


def test_facility_state_counts_steps_and_privacy_is_reported_joint_first(tmp_path):
    run_in_process(small(), tmp_path)
    rounds = read_rounds(tmp_path)
    last = rounds[-1]["facilities"]
    for metrics in last.values():
        assert metrics["local-steps"] == 15.0
        keys = [k for k in metrics if k.startswith("privacy.")]
        assert keys, "DP-SGD runs report their epsilon"
        assert "joint" in keys[0]
        joint = metrics[keys[0]]
        assert all(joint >= metrics[k] - 1e-9 for k in keys if "epsilon" in k and "joint" not in k)


def _comparable(directory) -> tuple[list[dict], dict]:
    """Per-round and final per-facility metrics, without the wall-clock timings."""

    def strip(per_facility: dict) -> dict:
        return {
            fid: {k: v for k, v in m.items() if k != "client-seconds"}
            for fid, m in per_facility.items()
        }

    rounds = [strip(r["facilities"]) for r in read_rounds(directory)]
    return rounds, strip(read_final(directory)["facilities"])


def test_same_config_same_results_and_another_seed_differs(tmp_path):
    run_in_process(small(), tmp_path / "a")
    run_in_process(small(), tmp_path / "b")
    run_in_process(small(seed=1), tmp_path / "c")
    a, b, c = (_comparable(tmp_path / d) for d in "abc")
    assert a == b
    assert len(a[0]) == 3
    assert a[1] != c[1]  # the results depend on the seed: the comparison can fail


def test_a_facility_count_that_does_not_match_the_federation_is_refused(tmp_path):
    cfg = small()
    grid = InProcessGrid(client_app, 3, run_config=to_run_config(cfg))
    with pytest.raises(ConfigError, match="num-supernodes=4"):
        run_jobs(grid, cfg, echo=False, node_wait_s=0.5)


def test_several_methods_multiplexed_in_one_run_each_as_if_run_alone(tmp_path):
    names = ("hierfedcea", "fedavg", "local", "scaffold")
    jobs = json.dumps([{"strategy": s} for s in names])
    replies: list[Message] = []
    # one message per job (engine.bundle off): bundling is tested against this path in
    # tests/clients/test_bundled.py
    run_in_process(
        small(jobs=jobs, **{"privacy.mode": "none", "engine.bundle": False}),
        tmp_path / "all",
        tamper=lambda n, r: replies.append(r) or r,
    )
    finals = {}
    for name in names:
        directory = tmp_path / "all" / f"{name}-full-seed0"
        finals[name] = _comparable(directory)[1]
        assert set(finals[name]) == {"F00", "F01", "F02", "F03"}
        assert len(read_rounds(directory)) == 3
        assert np.isfinite(read_final(directory)["fleet"]["rmse_vpd_kpa.mean"])
    # the methods really differ: Local-Only shares nothing, the federated ones do
    train = [r for r in replies if r.metadata.message_type == "train"]
    assert len(train) == 4 * 3 * len(names)
    assert sum(len(r.content["arrays"]) == 0 for r in train) == 4 * 3  # Local-Only's replies
    assert finals["local"] != finals["fedavg"]
    # multiplexing changes nothing: HierFedCEA alone gives the same rounds and final metrics
    run_in_process(small(**{"privacy.mode": "none"}), tmp_path / "alone")
    alone = _comparable(tmp_path / "alone")
    assert alone == _comparable(tmp_path / "all" / "hierfedcea-full-seed0")


def test_fedper_never_sends_its_personal_layer(tmp_path):
    replies: list[Message] = []
    run_in_process(small(strategy="fedper"), tmp_path, tamper=lambda n, r: replies.append(r) or r)
    for reply in (r for r in replies if r.metadata.message_type == "train"):
        keys = set(reply.content["arrays"].keys())
        assert keys == {"global/phys.weight", "global/phys.bias", "global/err.weight"}


def test_an_attack_on_the_cluster_tier_sends_an_honest_global_tier(tmp_path):
    from hierfedcea.clients.algorithms import _attackers

    def first_replies(attack: dict, where) -> dict[int, dict[str, np.ndarray]]:
        """The round-1 replies' arrays by facility index."""
        replies: dict[int, dict[str, np.ndarray]] = {}

        def spy(node: int, reply: Message) -> Message:
            if reply.metadata.message_type == "train":
                index = int(reply.content["metrics"]["facility-index"])
                replies[index] = record_to_arrays(reply.content["arrays"])
            return reply

        cfg = small(
            **{"num-server-rounds": 1, "privacy.mode": "none", "eval.round-hours": 0.0},
            **attack,
        )
        run_in_process(cfg, where, tamper=spy)
        return replies

    attack = {"attack.kind": "sign-flip", "attack.fraction": 0.5, "attack.tiers": "cluster"}
    honest = first_replies({}, tmp_path / "honest")
    flipped = first_replies(attack, tmp_path / "flipped")
    bad = _attackers(4, 0.5, 0)
    assert len(bad) == 2
    assert sorted(flipped) == sorted(honest) == [0, 1, 2, 3]
    for index, arrays in flipped.items():
        for key, value in arrays.items():
            same = np.array_equal(value, honest[index][key])
            if index in bad and key.startswith("cluster/"):
                assert not same, key
            else:
                assert same, key
