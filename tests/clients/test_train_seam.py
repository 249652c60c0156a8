"""The facility's train step through the real ClientApp, against an independent recomputation.

A TRAIN message goes through ``hierfedcea.client_app.app`` (a real Flower Message and
Context, behind the in-process Grid) to a facility whose local data are replaced by a tiny
batch (6 examples, batch size 64: every step is a full-batch step, so no sampling is
involved). The expected reply is computed here, in float64, from the paper's eq. (1)
written out with torch autograd and the proximal term mu/2 ||theta_shared - theta_sent||^2:
a facility that trains from anything but the parameters the server sent, forgets its
local tier, or drops the proximal weight the server sent, fails.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import torch
from flwr.app import ConfigRecord, Message, MessageType, RecordDict

from hierfedcea.client_app import app as client_app
from hierfedcea.clients import algorithms
from hierfedcea.clients.facility import FacilityData
from hierfedcea.clients.state import load_state
from hierfedcea.config import RunConfig, to_run_config
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.model import PAPER_TIER_MAP, state_arrays
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays
from hierfedcea.strategies.registry import initial_model
from hierfedcea.tiers import SHARED_TIERS, Tier, record_key
from hierfedcea.training import LocalTrainer
from tests.runconfig import small_config

Arrays = dict[str, np.ndarray]

SHARED = [n for t in SHARED_TIERS for n in PAPER_TIER_MAP.names(t)]
LOCAL = PAPER_TIER_MAP.names(Tier.LOCAL)
LR = 0.05
BASE = {
    "num-facilities": 4,
    "num-server-rounds": 3,
    "fleet.data-days": 1.0,
    "eval.round-hours": 0.0,  # no closed-loop evaluation: only the local round is checked
    "eval.final-days": 0.25,
    "privacy.mode": "none",
    "training.lr": LR,
}


def tiny_data(index: int) -> FacilityData:
    rng = np.random.default_rng(10 + index)
    x = torch.from_numpy(rng.normal(size=(6, 7)).astype(np.float32))
    y = torch.from_numpy(rng.normal(size=(6, 3)).astype(np.float32))
    return FacilityData(x, y, x[:2], y[:2])


@pytest.fixture
def tiny(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(algorithms, "local_data", lambda call: tiny_data(call.index))


def sent_parameters(cfg: RunConfig, server_round: int) -> Arrays:
    """Shared tiers the 'server' sends: far from the facility's own initial model."""
    rng = np.random.default_rng(server_round)
    start = state_arrays(initial_model(cfg))
    return {n: (start[n] + rng.normal(0, 0.5, start[n].shape)).astype(np.float32) for n in SHARED}


def train_message(node: int, sent: Arrays, server_round: int, mu: float) -> Message:
    keyed = {record_key(PAPER_TIER_MAP.tier_of(n), n): v for n, v in sent.items()}
    arrays = arrays_to_record(keyed)
    config = ConfigRecord({"job-index": 0, "server-round": server_round, "proximal-mu": mu})
    return Message(
        RecordDict({"arrays": arrays, "config": config}),
        dst_node_id=node,
        message_type=MessageType.TRAIN,
    )


def send(grid: InProcessGrid, node: int, sent: Arrays, server_round: int, mu: float) -> Arrays:
    (reply,) = grid.send_and_receive([train_message(node, sent, server_round, mu)])
    assert not reply.has_error(), reply.error.reason if reply.has_error() else ""
    return {k.split("/", 1)[1]: v for k, v in record_to_arrays(reply.content["arrays"]).items()}


def reference_round(
    start: Arrays, data: FacilityData, *, steps: int, lr: float, mu: float, sent: Arrays
) -> Arrays:
    """E full-batch gradient steps on MSE(eq. 1) + mu/2 ||theta_shared - sent||^2 (float64)."""
    theta = {n: torch.tensor(v, dtype=torch.float64, requires_grad=True) for n, v in start.items()}
    ref = {n: torch.tensor(v, dtype=torch.float64) for n, v in sent.items()}
    x, y = data.X_train.double(), data.Y_train.double()
    for _ in range(steps):
        W1 = torch.cat([theta["phys.weight"], theta["err.weight"]], dim=1)
        W2 = torch.cat([theta["out_pi.weight"], theta["out_d.weight"]], dim=0)
        b2 = torch.cat([theta["out_pi.bias"], theta["out_d.bias"]])
        out = torch.sigmoid(x @ W1.T + theta["phys.bias"]) @ W2.T + b2
        loss = ((out - y) ** 2).mean()
        loss = loss + 0.5 * mu * sum(((theta[n] - ref[n]) ** 2).sum() for n in SHARED)
        grads = torch.autograd.grad(loss, list(theta.values()))
        with torch.no_grad():
            for p, g in zip(theta.values(), grads, strict=True):
                p -= lr * g
    return {n: p.detach().numpy() for n, p in theta.items()}


def make_grid(cfg: RunConfig) -> InProcessGrid:
    return InProcessGrid(client_app, cfg.fleet.num_facilities, run_config=to_run_config(cfg))


def test_reply_is_E_steps_from_the_sent_parameters_and_the_kept_local_tier(tiny, monkeypatch):
    cfg = small_config(BASE, **{"training.local-steps": 3})
    grid = make_grid(cfg)
    calls: list[dict[str, Any]] = []
    real_train = LocalTrainer.train

    def spy(self: LocalTrainer, X: Any, Y: Any, **kw: Any) -> Any:
        calls.append({"start": state_arrays(self.model), "prox_ref": kw.get("prox_ref")})
        return real_train(self, X, Y, **kw)

    monkeypatch.setattr(LocalTrainer, "train", spy)
    mu = 0.3
    local = {n: state_arrays(initial_model(cfg))[n] for n in LOCAL}  # the cold-start local tier
    for server_round in (1, 2):  # round 2 starts from round 1's local tier, kept by the facility
        sent = sent_parameters(cfg, server_round)
        reply = send(grid, 2, sent, server_round, mu)
        expected = reference_round(
            {**sent, **local}, tiny_data(1), steps=3, lr=LR, mu=mu, sent=sent
        )
        assert set(reply) == set(SHARED)
        for name in SHARED:
            moved = expected[name] - sent[name]
            assert np.abs(moved).max() > 1e-3, name  # the step is visible above round-off
            np.testing.assert_allclose(reply[name] - sent[name], moved, atol=2e-6, err_msg=name)
        local = {n: expected[n] for n in LOCAL}
        kept = load_state(grid.contexts[2], 0)
        for name in LOCAL:
            np.testing.assert_allclose(kept.local[name], local[name], atol=2e-6, err_msg=name)
        assert kept.local_steps == 3 * server_round
    # the local round's contract with LocalTrainer: start from, and be pulled toward, what was
    # sent (LocalTrainer's default reference is its start point, so only this spy sees a
    # dropped prox_ref)
    assert len(calls) == 2
    for call in calls:
        assert call["prox_ref"] is not None
        for name in SHARED:
            np.testing.assert_array_equal(call["prox_ref"][name], call["start"][name])


def test_the_proximal_term_pulls_toward_the_sent_model_by_the_closed_form_amount(tiny):
    """Two steps: theta_1 = theta_0 - lr g(theta_0) whatever mu is, and theta_2 = theta_1 -
    lr g(theta_1) - lr mu (theta_1 - theta_0). So reply(E=2, mu) - reply(E=2, 0) is exactly
    -lr mu (reply(E=1) - sent) on the shared tiers, for any model and loss, and the local
    tier (no proximal reference) ends the same for every mu."""
    replies: dict[tuple[int, float], Arrays] = {}
    kept: dict[tuple[int, float], Arrays] = {}
    mu = 2.0
    for steps, m in ((1, 0.0), (2, 0.0), (2, mu)):
        cfg = small_config(BASE, **{"training.local-steps": steps})
        sent = sent_parameters(cfg, 1)
        grid = make_grid(cfg)
        replies[steps, m] = send(grid, 1, sent, 1, m)
        kept[steps, m] = load_state(grid.contexts[1], 0).local
    pulled, free, first = replies[2, mu], replies[2, 0.0], replies[1, 0.0]
    for name in SHARED:
        first_step = first[name].astype(np.float64) - sent[name]
        assert np.abs(first_step).max() > 1e-3, name
        np.testing.assert_allclose(
            pulled[name].astype(np.float64) - free[name], -LR * mu * first_step, atol=1e-6
        )
    # the local tier has no proximal term: it takes the same two steps whatever mu is
    for name in LOCAL:
        assert np.abs(kept[1, 0.0][name] - kept[2, 0.0][name]).max() > 1e-3, name  # it moves
        np.testing.assert_allclose(kept[2, mu][name], kept[2, 0.0][name], atol=1e-6)
    distance = {
        k: np.sqrt(sum(((r[n] - sent[n]).astype(np.float64) ** 2).sum() for n in SHARED))
        for k, r in replies.items()
    }
    assert distance[2, mu] < distance[2, 0.0]  # mu > 0 pulls toward the sent model
