"""HierFedCEA through Flower: faked facilities behind an in-process Grid.

The core's arithmetic is tested in tests/core; here the checks are that the Flower shell
moves the right records: one message per facility with its own cluster tier, aggregation
equal to an independent np.average / Flower's own FedAvg, bad replies rejected while the
round goes on, newcomers queried and cold-started, state saved and restored.
"""

from __future__ import annotations

import random
from collections.abc import Callable

import numpy as np
import pytest
from flwr.app import (
    ArrayRecord,
    ConfigRecord,
    Context,
    Message,
    MessageType,
    MetricRecord,
    RecordDict,
)
from flwr.serverapp.strategy import FedAvg

from hierfedcea.clients.protocol import facility_record, received_parameters, reply_content
from hierfedcea.core import HierFedCEAParams
from hierfedcea.errors import ConfigError
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.strategies.hierfedcea import HierFedCEA
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays
from hierfedcea.strategies.sampling import PURPOSE_TRAIN, sample_node_ids
from hierfedcea.tiers import Tier, TierMap, record_key

SHAPES = {"a.w": (3, 2), "b.w": (2, 2), "b.b": (2,), "c.b": (1,)}
TMAP = TierMap.from_dict({"a.w": "global", "b.w": "cluster", "b.b": "cluster", "c.b": "local"})
FAMILIES = ["cannabis", "cannabis", "cannabis", "leafy greens", "leafy greens", "fruiting"]
N_EXAMPLES = [100.0, 300.0, 200.0, 400.0, 50.0, 250.0]


def initial(seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {k: rng.normal(size=s).astype(np.float32) for k, s in SHAPES.items()}


def target(node_id: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(100 + node_id)
    return {k: rng.normal(size=s).astype(np.float32) for k, s in SHAPES.items()}


def fake_facility(
    corrupt: Callable[[int, dict[str, np.ndarray]], dict[str, np.ndarray]] | None = None,
) -> Callable[[Message, Context], Message]:
    """A facility that moves half-way to its own target and reports itself."""

    def client(msg: Message, context: Context) -> Message:
        node = context.node_id
        fid, family = f"F{node:02d}", FAMILIES[node - 1]
        if msg.metadata.message_type == MessageType.QUERY:
            return Message(RecordDict({"facility": facility_record(fid, family)}), reply_to=msg)
        got = received_parameters(msg.content["arrays"])
        assert "c.b" not in got  # the local tier is never sent down
        new = {k: (v + 0.5 * (target(node)[k] - v)).astype(np.float32) for k, v in got.items()}
        keys = {k: record_key(TMAP.tier_of(k), k) for k in new}
        out = {keys[k]: v for k, v in new.items()}
        if corrupt is not None:
            out = corrupt(node, out)
        steps = int(context.state["meta"]["steps"]) + 5 if "meta" in context.state else 5
        context.state["meta"] = ConfigRecord({"steps": steps})
        content = reply_content(
            arrays_to_record(out),
            {"num-examples": N_EXAMPLES[node - 1], "local-steps": steps},
            facility_id=fid,
            crop_family=family,
        )
        return Message(content, reply_to=msg)

    return client


def one_round(
    strategy: HierFedCEA, grid: InProcessGrid, rnd: int = 1
) -> tuple[ArrayRecord, list[Message]]:
    msgs = list(strategy.configure_train(rnd, arrays_to_record(initial()), ConfigRecord(), grid))
    replies = list(grid.send_and_receive(msgs))
    arrays, _ = strategy.aggregate_train(rnd, replies)
    assert arrays is not None
    return arrays, replies


def test_refuses_trust_without_a_reference_and_bad_fractions():
    with pytest.raises(ConfigError, match="reference"):
        HierFedCEA(TMAP)
    with pytest.raises(ConfigError, match="fraction_train"):
        HierFedCEA(TMAP, params=HierFedCEAParams(trust=False), fraction_train=0.0)


def test_one_message_per_facility_with_its_own_cluster_tier():
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False, refine=False))
    one_round(s, grid)
    msgs = list(s.configure_train(2, ArrayRecord(), ConfigRecord(), grid))
    assert [m.metadata.dst_node_id for m in msgs] == [1, 2, 3, 4, 5, 6]
    cluster_w = {
        m.metadata.dst_node_id: record_to_arrays(m.content["arrays"])["cluster/b.w"] for m in msgs
    }
    # same family -> same tier-2 model; different family -> different model
    np.testing.assert_array_equal(cluster_w[1], cluster_w[2])
    assert not np.allclose(cluster_w[1], cluster_w[4])
    for m in msgs:
        keys = set(m.content["arrays"].keys())
        assert keys == {"global/a.w", "cluster/b.w", "cluster/b.b"}  # never the local tier
        assert m.content["config"]["proximal-mu"] == pytest.approx(0.01)


def test_without_trust_tier1_is_an_n_weighted_np_average():
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False, refine=False))
    arrays, replies = one_round(s, grid)
    sent = initial()["a.w"].astype(np.float64)
    returned = [record_to_arrays(r.content["arrays"])["global/a.w"] for r in replies]
    expected = sent + np.average([r - sent for r in returned], axis=0, weights=N_EXAMPLES)
    np.testing.assert_allclose(record_to_arrays(arrays)["global/a.w"], expected, rtol=1e-6)
    # tier 2 of the cannabis cluster: n-weighted over nodes 1-3 only
    b = initial()["b.w"].astype(np.float64)
    ret_b = [record_to_arrays(r.content["arrays"])["cluster/b.w"] for r in replies[:3]]
    exp_b = b + np.average([r - b for r in ret_b], axis=0, weights=N_EXAMPLES[:3])
    np.testing.assert_allclose(record_to_arrays(arrays)["cluster:cannabis/b.w"], exp_b, rtol=1e-6)


def test_every_parameter_global_without_trust_equals_flower_fedavg():
    flat = TierMap.uniform(SHAPES, Tier.GLOBAL)

    def flat_facility(msg: Message, context: Context) -> Message:
        node = context.node_id
        got = received_parameters(msg.content["arrays"])
        new = {record_key(Tier.GLOBAL, k): v + 0.5 * (target(node)[k] - v) for k, v in got.items()}
        content = reply_content(
            arrays_to_record(new),
            {"num-examples": N_EXAMPLES[node - 1], "local-steps": 5},
            facility_id=f"F{node}",
            crop_family="x",
        )
        return Message(content, reply_to=msg)

    start = arrays_to_record({record_key(Tier.GLOBAL, k): v for k, v in initial().items()})
    ours = HierFedCEA(flat, params=HierFedCEAParams(trust=False, refine=False))
    grid = InProcessGrid(flat_facility, num_nodes=6)
    msgs = list(ours.configure_train(1, start, ConfigRecord(), grid))
    replies = list(grid.send_and_receive(msgs))
    got, _ = ours.aggregate_train(1, replies)
    theirs, _ = FedAvg(min_available_nodes=6).aggregate_train(1, replies)
    assert got is not None
    assert theirs is not None
    for k, v in record_to_arrays(theirs).items():
        np.testing.assert_allclose(record_to_arrays(got)[k], v, rtol=1e-6, atol=1e-7)


def test_trust_weights_follow_the_reference_direction():
    # reference = the update of node 1: aligned facilities get high trust, opposed ones 0
    flat_ref = (target(1)["a.w"] - initial()["a.w"]).ravel()
    s = HierFedCEA(TMAP, reference=lambda g, c, r: flat_ref, params=HierFedCEAParams(refine=False))

    def flip_node_6(node: int, out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if node == 6:
            sent = initial()["a.w"]
            out["global/a.w"] = (sent - 3.0 * (out["global/a.w"] - sent)).astype(np.float32)
        return out

    grid = InProcessGrid(fake_facility(flip_node_6), num_nodes=6)
    one_round(s, grid)
    report = s.last_report()
    outcomes = {o["facility_id"]: o for o in report["outcomes"]}
    assert outcomes["F01"]["trust_score"] == pytest.approx(1.0, abs=1e-6)
    deltas = {n: (target(n)["a.w"] - initial()["a.w"]).ravel() * 0.5 for n in range(1, 7)}
    deltas[6] = -3.0 * deltas[6]
    for n, d in deltas.items():
        cos = float(d @ flat_ref / np.linalg.norm(d) / np.linalg.norm(flat_ref))
        assert outcomes[f"F{n:02d}"]["trust_score"] == pytest.approx(max(0.0, cos), abs=1e-5)


@pytest.mark.parametrize(
    "corruption",
    ["nan", "inf", "shape", "missing", "extra-local", "bad-examples"],
)
def test_a_bad_reply_is_rejected_and_the_round_goes_on(corruption: str):
    def corrupt(node: int, out: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if node != 2:
            return out
        if corruption == "nan":
            out["global/a.w"] = np.full_like(out["global/a.w"], np.nan)
        elif corruption == "inf":
            out["cluster/b.b"] = np.full_like(out["cluster/b.b"], np.inf)
        elif corruption == "shape":
            out["global/a.w"] = np.zeros((2, 3), dtype=np.float32)
        elif corruption == "missing":
            del out["cluster/b.w"]
        elif corruption == "extra-local":
            out["local/c.b"] = np.zeros(1, dtype=np.float32)
        return out

    def tamper(node: int, reply: Message) -> Message:
        if corruption == "bad-examples" and node == 2:
            reply.content["metrics"]["num-examples"] = -5.0
        return reply

    grid = InProcessGrid(fake_facility(corrupt), num_nodes=6, tamper=tamper)
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False, refine=False))
    arrays, replies = one_round(s, grid)
    report = s.last_report()
    rejected = {o["facility_id"] for o in report["outcomes"] if not o["accepted"]}
    assert rejected == {"F02"}
    # the result equals a round with node 2 absent
    sent = initial()["a.w"].astype(np.float64)
    keep = [0, 2, 3, 4, 5]
    returned = [record_to_arrays(replies[i].content["arrays"])["global/a.w"] for i in keep]
    expected = sent + np.average(
        [r - sent for r in returned], axis=0, weights=[N_EXAMPLES[i] for i in keep]
    )
    np.testing.assert_allclose(record_to_arrays(arrays)["global/a.w"], expected, rtol=1e-6)


def test_error_replies_and_missing_replies_are_skipped():
    def tamper(node: int, reply: Message) -> Message | None:
        return None if node == 3 else reply

    grid = InProcessGrid(fake_facility(), num_nodes=6, tamper=tamper)
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False, refine=False))
    one_round(s, grid)
    assert len(s.last_report()["outcomes"]) == 5


def test_a_newcomer_is_queried_and_cold_started_with_its_family_cluster():
    present: set[int] = {1, 2, 3, 4, 5}
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    grid_nodes = grid.get_node_ids

    grid.get_node_ids = lambda: [n for n in grid_nodes() if n in present]  # type: ignore[method-assign]
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False, refine=False, t_warm_steps=10))
    for rnd in (1, 2):
        msgs = list(s.configure_train(rnd, arrays_to_record(initial()), ConfigRecord(), grid))
        s.aggregate_train(rnd, list(grid.send_and_receive(msgs)))
    present.add(6)  # node 6 (fruiting) joins in round 3
    pushed_before = len(grid.pushed)
    msgs = list(s.configure_train(3, ArrayRecord(), ConfigRecord(), grid))
    queries = [
        m for m in grid.pushed[pushed_before:] if m.metadata.message_type == MessageType.QUERY
    ]
    assert [m.metadata.dst_node_id for m in queries] == [6]
    to6 = next(m for m in msgs if m.metadata.dst_node_id == 6)
    assert s.state is not None
    # a new family's cluster starts from the fleet mean of the existing cluster models
    sizes = {"cannabis": 3, "leafy greens": 2}
    mean = sum(sizes[c] * s.state.cluster_tiers[c]["b.w"].astype(np.float64) for c in sizes) / sum(
        sizes.values()
    )
    np.testing.assert_allclose(
        record_to_arrays(to6.content["arrays"])["cluster/b.w"], mean, rtol=1e-6
    )
    s.aggregate_train(3, list(grid.send_and_receive(msgs)))
    out6 = next(o for o in s.last_report()["outcomes"] if o["facility_id"] == "F06")
    assert out6["newcomer"]
    assert not out6["contributing"]
    msgs = list(s.configure_train(4, ArrayRecord(), ConfigRecord(), grid))
    s.aggregate_train(4, list(grid.send_and_receive(msgs)))
    out6 = next(o for o in s.last_report()["outcomes"] if o["facility_id"] == "F06")
    assert out6["contributing"]  # 10 steps now


def test_state_save_and_restore_resumes_identically(tmp_path):
    def run(rounds: range, s: HierFedCEA, grid: InProcessGrid) -> ArrayRecord:
        arrays = arrays_to_record(initial())
        for r in rounds:
            msgs = list(s.configure_train(r, arrays, ConfigRecord(), grid))
            out, _ = s.aggregate_train(r, list(grid.send_and_receive(msgs)))
            assert out is not None
            arrays = out
        return arrays

    params = HierFedCEAParams(trust=False, refine_every=1, t_warm=1, min_cluster_size=1)
    straight = run(range(1, 5), HierFedCEA(TMAP, params=params), InProcessGrid(fake_facility(), 6))
    first = HierFedCEA(TMAP, params=params)
    grid = InProcessGrid(fake_facility(), 6)
    run(range(1, 3), first, grid)
    first.save_state(tmp_path)
    second = HierFedCEA(TMAP, params=params)
    assert second.load_state(tmp_path) == 2
    resumed = run(range(3, 5), second, grid)
    for k, v in record_to_arrays(straight).items():
        np.testing.assert_array_equal(record_to_arrays(resumed)[k], v)


def test_flower_start_loop_runs_the_strategy_as_a_drop_in():
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False), fraction_evaluate=0.0)
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    result = s.start(grid, initial_arrays=arrays_to_record(initial()), num_rounds=3)
    assert set(result.train_metrics_clientapp) == {1, 2, 3}
    assert result.train_metrics_clientapp[3]["accepted"] == 6


def _sampled_nodes(seed: int, *, fraction: float = 0.5, rounds: int = 6) -> list[list[int]]:
    """The nodes HierFedCEA trains each round with ``fraction_train``, replies aggregated."""
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    s = HierFedCEA(
        TMAP,
        params=HierFedCEAParams(trust=False, refine=False),
        fraction_train=fraction,
        seed=seed,
    )
    out = []
    for rnd in range(1, rounds + 1):
        msgs = list(s.configure_train(rnd, arrays_to_record(initial()), ConfigRecord(), grid))
        out.append([m.metadata.dst_node_id for m in msgs])
        s.aggregate_train(rnd, list(grid.send_and_receive(msgs)))
        assert len(s.last_report()["outcomes"]) == len(msgs)  # only the sampled replied
    return out


def test_fraction_train_samples_half_the_nodes_reproducibly_per_seed():
    state = random.getstate()
    a, b, other = _sampled_nodes(0), _sampled_nodes(0), _sampled_nodes(1)
    assert random.getstate() == state  # Python's global RNG is neither used nor disturbed
    for nodes in a:
        assert len(nodes) == 3
        assert len(set(nodes)) == 3
        assert set(nodes) <= set(range(1, 7))
    assert a == b  # same seed, same samples
    assert a != other  # another seed, other samples
    assert len({tuple(n) for n in a}) > 1  # a new sample every round, not one fixed half
    assert [len(n) for n in _sampled_nodes(0, fraction=1.0, rounds=1)] == [6]


def test_sampled_nodes_are_uniform_over_rounds():
    """600 rounds of 3 out of 6 nodes: each node is drawn Binomial(600, 1/2) times (sd 12)."""
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    counts = dict.fromkeys(range(1, 7), 0)
    for rnd in range(1, 601):
        for node in sample_node_ids(
            grid, size=3, min_available_nodes=2, seed=5, server_round=rnd, purpose=PURPOSE_TRAIN
        ):
            counts[node] += 1
    assert all(300 - 60 <= c <= 300 + 60 for c in counts.values()), counts


def evaluating_facility(msg: Message, context: Context) -> Message:
    node = context.node_id
    if msg.metadata.message_type == MessageType.QUERY:
        return Message(
            RecordDict({"facility": facility_record(f"F{node:02d}", FAMILIES[node - 1])}),
            reply_to=msg,
        )
    if node == 3:
        raise RuntimeError("this facility's evaluation crashed")
    metrics = {"num-examples": N_EXAMPLES[node - 1], "rmse": 0.1 * node, "energy": 10.0 - node}
    content = RecordDict({"metrics": MetricRecord(metrics)})
    content["facility"] = facility_record(f"F{node:02d}", FAMILIES[node - 1])
    return Message(content, reply_to=msg)


def test_fraction_evaluate_samples_and_aggregate_evaluate_is_an_example_weighted_mean():
    s = HierFedCEA(
        TMAP, params=HierFedCEAParams(trust=False), fraction_evaluate=0.5, min_available_nodes=1
    )
    grid = InProcessGrid(evaluating_facility, num_nodes=6)
    msgs = list(s.configure_evaluate(4, arrays_to_record(initial()), ConfigRecord(), grid))
    assert len(msgs) == 3
    again = HierFedCEA(
        TMAP, params=HierFedCEAParams(trust=False), fraction_evaluate=0.5, min_available_nodes=1
    )
    repeat = list(again.configure_evaluate(4, arrays_to_record(initial()), ConfigRecord(), grid))
    assert [m.metadata.dst_node_id for m in repeat] == [m.metadata.dst_node_id for m in msgs]
    # aggregate over every node (one reply is an error): weights 100, 300, 400, 50, 250
    every = [
        Message(RecordDict({"config": ConfigRecord()}), dst_node_id=n, message_type="evaluate")
        for n in range(1, 7)
    ]
    replies = list(grid.send_and_receive(every))
    assert sum(r.has_error() for r in replies) == 1
    agg = s.aggregate_evaluate(4, replies)
    assert agg is not None
    ok = [n for n in range(1, 7) if n != 3]
    w = [N_EXAMPLES[n - 1] for n in ok]
    assert agg["rmse"] == pytest.approx(np.average([0.1 * n for n in ok], weights=w), rel=1e-12)
    assert agg["energy"] == pytest.approx(np.average([10.0 - n for n in ok], weights=w), rel=1e-12)
    assert agg["num-examples"] == pytest.approx(sum(w))
    assert agg["rmse"] != pytest.approx(np.mean([0.1 * n for n in ok]))  # the weights matter


def test_train_metrics_are_example_weighted_over_accepted_replies():
    grid = InProcessGrid(fake_facility(), num_nodes=6)
    s = HierFedCEA(TMAP, params=HierFedCEAParams(trust=False, refine=False))
    msgs = list(s.configure_train(1, arrays_to_record(initial()), ConfigRecord(), grid))
    replies = list(grid.send_and_receive(msgs))
    for node, reply in enumerate(replies, start=1):
        reply.content["metrics"]["train-loss"] = float(node**2)
    _, metrics = s.aggregate_train(1, replies)
    assert metrics is not None
    expected = np.average([float(n**2) for n in range(1, 7)], weights=N_EXAMPLES)
    assert metrics["train-loss"] == pytest.approx(expected, rel=1e-12)
    assert metrics["accepted"] == 6
