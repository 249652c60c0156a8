"""Batched local rounds: every job's result equals its one-job LocalTrainer.train round."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hierfedcea.errors import ConfigError
from hierfedcea.methods import tier_map_named
from hierfedcea.model import PAPER_TIER_MAP, PIDMLP, state_arrays
from hierfedcea.privacy.calibration import plan_privacy
from hierfedcea.privacy.config import PrivacyConfig
from hierfedcea.privacy.noise import SecureRandom, TorchRandom, poisson_indices
from hierfedcea.training import LocalTrainer
from hierfedcea.training.batched import (
    BatchedJob,
    batchable,
    poisson_many,
    sample_gradients,
    train_batched,
)

RTOL, ATOL = 1e-5, 1e-6


def _data(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    rng = np.random.default_rng(seed)
    X = torch.from_numpy(rng.normal(size=(n, 7)).astype(np.float32))
    Y = torch.from_numpy(rng.normal(size=(n, 3)).astype(np.float32))
    return X, Y


def _params(seed: int) -> dict[str, np.ndarray]:
    arrays = state_arrays(PIDMLP(torch.Generator().manual_seed(seed)))
    arrays["out_d.bias"] = arrays["out_d.bias"] + 0.1 * seed  # a non-zero local tier
    return arrays


def _trainer(tier_map: str = "paper", privacy=None, **kw: float) -> LocalTrainer:  # type: ignore[no-untyped-def]
    tm = PAPER_TIER_MAP if tier_map == "paper" else tier_map_named(tier_map)
    return LocalTrainer(PIDMLP(), tm, privacy=privacy, **kw)  # type: ignore[arg-type]


def _sample_plan(local_tier: str = "noised", n: int = 600) -> object:
    cfg = PrivacyConfig(
        local_tier=local_tier,
        clip_global=0.5,
        clip_cluster=0.3,
        clip_local=0.2,
        noise_global=0.9,
        noise_cluster=1.3,
        noise_local=0.6,
        reproducible_noise=True,  # seeded sources: the batched and one-job rounds compared
    )
    return plan_privacy(cfg, PAPER_TIER_MAP, rounds=10, num_examples=n, batch_size=32)


def _facility_plan() -> object:
    cfg = PrivacyConfig(
        mode="facility",
        noise_global=0.4,
        noise_cluster=0.7,
        clip_global=0.05,
        reproducible_noise=True,
    )
    return plan_privacy(cfg, PAPER_TIER_MAP, rounds=10, num_facilities=30)


#: (name, trainer, data size, steps, prox shift): a mix of methods and settings in one batch
CASES = [
    ("hierfedcea-dp", lambda: _trainer(privacy=_sample_plan(), batch_size=32, prox_mu=0.1), 600, 5),
    ("fedavg-plain", lambda: _trainer("flat", batch_size=64, lr=0.05, prox_mu=0.0), 900, 5),
    ("fedprox-plain", lambda: _trainer("flat", batch_size=16, lr=0.01, prox_mu=0.5), 300, 3),
    ("fedper-plain", lambda: _trainer("fedper", batch_size=64, lr=0.02, prox_mu=0.0), 500, 7),
    ("frozen-local", lambda: _trainer(privacy=_sample_plan("frozen"), batch_size=32), 600, 5),
    ("facility-dp", lambda: _trainer(privacy=_facility_plan(), batch_size=64, prox_mu=0.2), 800, 4),
    ("local-only", lambda: _trainer("local", batch_size=200, lr=0.03), 150, 6),
]


def _run_both(cases, shared_data: bool = False):  # type: ignore[no-untyped-def]
    specs, expected = [], []
    for k, (_, make, n, steps) in enumerate(cases):
        X, Y = _data(n if not shared_data else 700, 0 if shared_data else k)
        params = _params(k)
        ref = {name: v + 0.05 * (k + 1) for name, v in params.items()}
        one = make()
        one.load(params)
        ledger = None
        r1 = one.train(
            X, Y, steps=steps, prox_ref=ref, generator=torch.Generator().manual_seed(100 + k)
        )
        expected.append((state_arrays(one.model), r1))
        source = TorchRandom(torch.Generator().manual_seed(100 + k))
        specs.append(
            BatchedJob(make(), params, X, Y, source, steps=steps, prox_ref=ref, ledger=ledger)
        )
    return train_batched(specs), expected


def _assert_same(outcome, expected, label: str) -> None:  # type: ignore[no-untyped-def]
    arrays, r1 = expected
    r2 = outcome.result
    assert r2.batch_sizes == r1.batch_sizes, label  # the same draws
    assert r2.steps == r1.steps
    assert r2.examples_seen == r1.examples_seen
    assert r2.sampling_rate == r1.sampling_rate
    assert r2.mean_loss == pytest.approx(r1.mean_loss, rel=RTOL), label
    for name, value in arrays.items():
        np.testing.assert_allclose(
            outcome.params[name], value, rtol=RTOL, atol=ATOL, err_msg=f"{label} {name}"
        )
    assert (r1.ledger is None) == (r2.ledger is None)
    if r1.ledger is not None:
        assert r2.ledger == r1.ledger
        assert r1.spend is not None
        assert r2.spend is not None
        assert r2.spend.as_metrics() == r1.spend.as_metrics()
    assert r2.update_norms.keys() == r1.update_norms.keys()
    for tier, norm in r1.update_norms.items():
        assert r2.update_norms[tier] == pytest.approx(norm, rel=1e-5)


def test_each_job_of_a_mixed_batch_equals_its_one_job_round() -> None:
    outcomes, expected = _run_both(CASES)
    for (label, *_), outcome, exp in zip(CASES, outcomes, expected, strict=True):
        _assert_same(outcome, exp, label)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_a_batch_of_one_equals_the_one_job_round(case) -> None:  # type: ignore[no-untyped-def]
    (outcome,), (exp,) = _run_both([case])
    _assert_same(outcome, exp, case[0])


def test_jobs_sharing_one_dataset_train_independently() -> None:
    cases = [CASES[1], CASES[1], CASES[0]]
    outcomes, expected = _run_both(cases, shared_data=True)
    for outcome, exp in zip(outcomes, expected, strict=True):
        _assert_same(outcome, exp, "shared")
    # different seeds and start points: different models
    assert not np.allclose(outcomes[0].params["phys.weight"], outcomes[1].params["phys.weight"])


def test_rows_select_a_subset_without_copying() -> None:
    X, Y = _data(1000, 3)
    rows = torch.cat([torch.arange(0, 300), torch.arange(500, 1000)])
    params = _params(1)
    one = _trainer("flat", prox_mu=0.0)
    one.load(params)
    r1 = one.train(X[rows], Y[rows], steps=20, generator=torch.Generator().manual_seed(7))
    (out,) = train_batched(
        [
            BatchedJob(
                _trainer("flat", prox_mu=0.0),
                params,
                X,
                Y,
                TorchRandom(torch.Generator().manual_seed(7)),
                steps=20,
                rows=rows,
            )
        ]
    )
    _assert_same(out, (state_arrays(one.model), r1), "rows")


def test_dp_noise_is_each_jobs_own_and_clipping_bounds_the_step() -> None:
    """With huge gradients, each DP job's step is clip + noise; the plain job's is not."""
    X, Y = _data(600, 0)
    Y = Y * 1e4  # every example's gradient far above the clip norms
    plan = _sample_plan()
    params = _params(0)
    jobs = [
        BatchedJob(
            _trainer(privacy=plan, batch_size=32, prox_mu=0.0),
            params,
            X,
            Y,
            SecureRandom(),
            steps=1,
        )
        for _ in range(2)
    ]
    jobs.append(BatchedJob(_trainer(batch_size=32, prox_mu=0.0), params, X, Y, SecureRandom(), 1))
    a, b, plain = train_batched(jobs)
    moved = [
        np.linalg.norm(
            np.concatenate(
                [(o.params[n] - params[n]).ravel() for n in PAPER_TIER_MAP.names("global")]
            )
        )
        for o in (a, b, plain)
    ]
    # clipped sum of <= ~50 examples at C = 0.5 plus noise, / 32, * lr 0.01: small
    assert moved[0] < 0.01
    assert moved[1] < 0.01
    assert moved[2] > 1.0  # unclipped: the huge targets move the plain job far
    assert not np.allclose(a.params["phys.weight"], b.params["phys.weight"])  # own noise


def test_sample_gradients_match_autograd() -> None:
    X, Y = _data(16, 5)
    models = [PIDMLP(torch.Generator().manual_seed(s)) for s in range(3)]
    theta = torch.stack(
        [torch.cat([p.detach().reshape(-1) for p in m.parameters()]) for m in models]
    )
    x, y = X.expand(3, -1, -1).contiguous(), Y.expand(3, -1, -1).contiguous()
    grads, losses = sample_gradients(theta, x, y)
    for j, model in enumerate(models):
        for i in range(4):
            loss = (model(X[i : i + 1]) - Y[i : i + 1]).square().mean()
            g = torch.autograd.grad(loss, list(model.parameters()))
            torch.testing.assert_close(grads[j, i], torch.cat([t.reshape(-1) for t in g]))
            torch.testing.assert_close(losses[j, i], loss.detach())


def test_what_cannot_be_batched_is_refused() -> None:
    uniform = _trainer("flat", sampling="uniform")  # type: ignore[arg-type]
    assert not batchable(uniform)
    assert batchable(_trainer())
    X, Y = _data(50, 0)
    with pytest.raises(ConfigError, match="cannot be batched"):
        train_batched([BatchedJob(uniform, _params(0), X, Y, SecureRandom())])
    with pytest.raises(ConfigError, match="params lacks"):
        train_batched(
            [BatchedJob(_trainer(), {"phys.weight": np.zeros((3, 5))}, X, Y, SecureRandom())]
        )
    assert train_batched([]) == []


class _Zeros:
    """A source whose uniforms are all 0: every gap is 0, so a chunk never reaches n."""

    secure = False

    def uniform(self, n: int) -> torch.Tensor:
        return torch.zeros(n, dtype=torch.float64)

    def normal(self, n: int) -> torch.Tensor:
        return torch.zeros(n)


def test_poisson_many_draws_exactly_what_poisson_indices_draws() -> None:
    cases = [(1000, 0.064), (8000, 0.008), (50, 0.9), (10, 1.0), (0, 0.5), (3, 0.3)]
    for seed in range(20):
        sources = [TorchRandom(torch.Generator().manual_seed(seed * 10 + k)) for k in range(6)]
        again = [TorchRandom(torch.Generator().manual_seed(seed * 10 + k)) for k in range(6)]
        many = poisson_many(sources, [n for n, _ in cases], [q for _, q in cases])
        for (n, q), got, source in zip(cases, many, again, strict=True):
            torch.testing.assert_close(got, poisson_indices(source, n, q), rtol=0, atol=0)
            assert got.dtype == torch.int64
        # both sources are at the same state afterwards: the same number of draws
        assert all(
            torch.equal(a.uniform(3), b.uniform(3)) for a, b in zip(sources, again, strict=True)
        )
    # a chunk that ends inside [0, n) continues as poisson_indices does
    (got,) = poisson_many([_Zeros()], [1000], [0.01])
    torch.testing.assert_close(got, poisson_indices(_Zeros(), 1000, 0.01))
    assert got.numel() == 1000  # u = 0 includes every record
    with pytest.raises(ConfigError, match="sampling rate"):
        poisson_many([_Zeros()], [10], [0.0])
