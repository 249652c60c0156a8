"""Accounting: our epsilons against Opacus's accountants, dp-accounting and closed forms."""

from __future__ import annotations

import math
import re

import dp_accounting
import numpy as np
import pytest
from dp_accounting.pld import pld_privacy_accountant
from dp_accounting.rdp import rdp_privacy_accountant
from opacus.accountants import PRVAccountant, RDPAccountant
from scipy import optimize, stats

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.accounting import (
    PrivacySpend,
    account,
    dp_event,
    epsilon,
    round_sampling_rate,
)
from hierfedcea.privacy.config import TierNoise
from hierfedcea.privacy.ledger import PrivacyLedger

DELTA = 1e-5
#: (z, q, steps): the project's settings (q = 64 / 10000, 100 rounds of 5 steps), others.
SAMPLE_CASES = [(1.0, 0.0064, 500), (0.52, 0.0064, 500), (0.65, 0.0064, 500), (1.1, 0.05, 200)]


@pytest.mark.parametrize(("z", "q", "steps"), [*SAMPLE_CASES, (1.0, 1.0, 100), (6.0, 1.0, 100)])
def test_rdp_agrees_with_opacus_rdp_accountant(z: float, q: float, steps: int) -> None:
    acc = RDPAccountant()
    acc.history = [(z, q, steps)]
    ours = epsilon(z, [(q, steps)], delta=DELTA, accountant="rdp")
    assert ours == pytest.approx(acc.get_epsilon(DELTA), rel=0.01)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize(("z", "q", "steps"), SAMPLE_CASES)
def test_pld_agrees_with_opacus_prv_accountant(z: float, q: float, steps: int) -> None:
    acc = PRVAccountant()
    acc.history = [(z, q, steps)]
    ours = epsilon(z, [(q, steps)], delta=DELTA, accountant="pld")
    assert ours == pytest.approx(acc.get_epsilon(DELTA, eps_error=1e-3), rel=0.01)


@pytest.mark.parametrize(("z", "q", "steps"), SAMPLE_CASES)
def test_agrees_with_dp_accounting_at_its_default_resolution(
    z: float, q: float, steps: int
) -> None:
    event = dp_accounting.SelfComposedDpEvent(
        dp_accounting.PoissonSampledDpEvent(q, dp_accounting.GaussianDpEvent(z)), steps
    )
    rdp = rdp_privacy_accountant.RdpAccountant().compose(event).get_epsilon(DELTA)
    pld = pld_privacy_accountant.PLDAccountant().compose(event).get_epsilon(DELTA)  # 1e-4 grid
    assert epsilon(z, [(q, steps)], delta=DELTA, accountant="rdp") == pytest.approx(rdp, rel=1e-9)
    ours = epsilon(z, [(q, steps)], delta=DELTA, accountant="pld")
    assert ours == pytest.approx(pld, rel=0.01)
    assert ours >= pld * (1 - 1e-9)  # the coarser pessimistic grid only overstates


def _analytic_gaussian_epsilon(mu: float, delta: float) -> float:
    """Balle & Wang (2018) Thm 8: delta(eps) of a mu-GDP Gaussian, inverted by brentq."""

    def log_delta(eps: float) -> float:
        a = stats.norm.logcdf(-eps / mu + mu / 2)
        b = eps + stats.norm.logcdf(-eps / mu - mu / 2)
        return float(a + np.log1p(-np.exp(b - a)))

    return float(optimize.brentq(lambda e: log_delta(e) - math.log(delta), 0.0, 500.0, xtol=1e-12))


@pytest.mark.parametrize(("z", "rounds"), [(1.0, 100), (6.0, 100), (11.5, 100), (1.0, 1)])
def test_plain_gaussian_matches_closed_forms(z: float, rounds: int) -> None:
    pld = epsilon(z, [(1.0, rounds)], delta=DELTA, accountant="pld")
    assert pld == pytest.approx(_analytic_gaussian_epsilon(math.sqrt(rounds) / z, DELTA), rel=1e-6)
    # RDP of the Gaussian is alpha / (2 z^2) per round (Mironov 2017), converted as dp-accounting
    orders = np.array(rdp_privacy_accountant.DEFAULT_RDP_ORDERS, dtype=float)
    closed = rdp_privacy_accountant.compute_epsilon(orders, rounds * orders / (2 * z**2), DELTA)[0]
    assert epsilon(z, [(1.0, rounds)], delta=DELTA, accountant="rdp") == pytest.approx(closed)


def test_segments_compose() -> None:
    segs = [(0.01, 100), (0.02, 50), (1.0, 3)]
    event = dp_event(0.9, segs)
    rdp = rdp_privacy_accountant.RdpAccountant().compose(event).get_epsilon(DELTA)
    pld = pld_privacy_accountant.PLDAccountant(value_discretization_interval=1e-4)
    assert epsilon(0.9, segs, delta=DELTA, accountant="rdp") == pytest.approx(rdp, rel=1e-9)
    assert epsilon(0.9, segs, delta=DELTA, accountant="pld") == pytest.approx(
        pld.compose(event).get_epsilon(DELTA), rel=0.01
    )
    assert epsilon(0.9, [], delta=DELTA) == 0.0
    assert epsilon(0.0, segs, delta=DELTA) == math.inf


def _two_tier_delta(eps: float, q: float, z1: float, z2: float) -> float:
    """delta(eps) of ONE step of two tiers clipped separately and noised with z1, z2 on a shared
    Poisson batch, by direct 2-D numerical integration (no reduction to one dimension).

    In noise units each tier's shift is 1 / z_t along one axis; with the record in the batch
    w.p. q the output density is P = (1 - q) N(0, I) + q N(m, I), without it Q = N(0, I).
    Both directions (remove: P vs Q, add: Q vs P) are integrated; the max is returned.
    """
    m = np.array([1 / z1, 1 / z2])
    grid = np.linspace(-12, 14, 2601)
    h = grid[1] - grid[0]
    q0 = np.outer(stats.norm.pdf(grid), stats.norm.pdf(grid))
    q1 = np.outer(stats.norm.pdf(grid - m[0]), stats.norm.pdf(grid - m[1]))
    p = (1 - q) * q0 + q * q1
    remove = np.sum(np.maximum(p - math.exp(eps) * q0, 0.0)) * h * h
    add = np.sum(np.maximum(q0 - math.exp(eps) * p, 0.0)) * h * h
    return float(max(remove, add))


def _one_dim_delta(eps: float, q: float, z: float) -> float:
    """delta(eps) of one q-subsampled Gaussian of multiplier z, by 1-D numerical integration."""
    grid = np.linspace(-12, 12 + 1 / z, 200_001)
    h = grid[1] - grid[0]
    q0 = stats.norm.pdf(grid)
    p = (1 - q) * q0 + q * stats.norm.pdf(grid - 1 / z)
    remove = np.sum(np.maximum(p - math.exp(eps) * q0, 0.0)) * h
    add = np.sum(np.maximum(q0 - math.exp(eps) * p, 0.0)) * h
    return float(max(remove, add))


@pytest.mark.parametrize(("q", "z1", "z2"), [(0.2, 0.8, 1.0), (1.0, 1.5, 3.0), (0.05, 0.5, 0.7)])
def test_joint_mechanism_is_one_subsampled_gaussian_of_z_joint(
    q: float, z1: float, z2: float
) -> None:
    z_joint = (z1**-2 + z2**-2) ** -0.5
    pld = dp_accounting.pld.privacy_loss_distribution.from_gaussian_mechanism(
        z_joint, sampling_prob=q, value_discretization_interval=1e-4
    )
    for eps in (0.5, 1.0, 2.0):
        direct = _two_tier_delta(eps, q, z1, z2)
        assert direct > 1e-6  # a non-trivial point of the privacy profile
        assert _one_dim_delta(eps, q, z_joint) == pytest.approx(direct, rel=1e-4)
        # dp-accounting's (pessimistic) PLD of that one-dimensional mechanism bounds it tightly
        assert direct * (1 - 1e-4) <= pld.get_delta_for_epsilon(eps) <= direct * 1.01


def _ledger(mode: str, zs: tuple[float, ...], segments: list[tuple[float, int]]) -> PrivacyLedger:
    tiers = ("global", "cluster", "local")[: len(zs)]
    ledger = PrivacyLedger(mode, TierNoise(tiers, (1.0,) * len(zs), zs))
    for q, s in segments:
        ledger = ledger.record(q, s)
    return ledger


def test_joint_exceeds_each_tier_and_matches_the_composed_mechanism() -> None:
    ledger = _ledger("sample", (0.52, 0.65, 0.52), [(0.0064, 5)] * 100)
    spend = account(ledger, delta=DELTA)
    assert spend.rows()[0][0] == "joint"
    z_joint = (2 * 0.52**-2 + 0.65**-2) ** -0.5
    assert spend.joint.noise_multiplier == pytest.approx(z_joint)
    for _, tier in spend.tiers:
        assert spend.joint.rdp > tier.rdp  # type: ignore[operator]
        assert spend.joint.pld > tier.pld  # type: ignore[operator]
    assert spend.joint.pld == pytest.approx(
        epsilon(z_joint, [(0.0064, 500)], delta=DELTA, accountant="pld"), rel=1e-12
    )
    # without subsampling the joint mechanism IS the composition of the tiers' Gaussians
    fac = account(_ledger("facility", (6.0, 11.0), [(1.0, 1)] * 100), delta=DELTA)
    composed = dp_accounting.ComposedDpEvent(
        [dp_event(6.0, [(1.0, 100)]), dp_event(11.0, [(1.0, 100)])]
    )
    reference = pld_privacy_accountant.PLDAccountant().compose(composed).get_epsilon(DELTA)
    assert fac.joint.pld == pytest.approx(reference, rel=0.01)
    assert fac.joint.pld > max(e.pld for _, e in fac.tiers)  # type: ignore[type-var]


def test_the_papers_section_iv_e_claim_does_not_hold() -> None:
    """Paper: eps ~ 3.8 at delta 1e-5 for z = 1, T = 100, q = 1.  The Gaussian mechanism on the
    update composed over 100 rounds gives ~96 (RDP) / ~92 (PLD); 3.8 is ONE round at 1e-4."""
    hundred = account(_ledger("facility", (1.0,), [(1.0, 1)] * 100), delta=1e-5)
    assert hundred.joint.rdp > 90  # type: ignore[operator]
    assert hundred.joint.pld > 85  # type: ignore[operator]
    one = account(_ledger("facility", (1.0,), [(1.0, 1)]), delta=1e-4)
    assert one.joint.pld == pytest.approx(3.8, abs=0.05)


def test_sampling_rate_grid_rounds_up_within_one_step() -> None:
    for q in (0.0064, 0.00641, 0.013, 0.5):
        up = round_sampling_rate(q, 0.01)
        assert q <= up <= q * 1.01 * (1 + 1e-12)
    assert round_sampling_rate(0.0064, 0.0) == 0.0064
    assert round_sampling_rate(1.0, 0.01) == 1.0
    exact = account(_ledger("sample", (0.7,), [(0.00641, 500)]), delta=DELTA)
    coarse = account(
        _ledger("sample", (0.7,), [(0.00641, 500)]), delta=DELTA, sampling_rate_grid=0.05
    )
    assert coarse.joint.rdp >= exact.joint.rdp  # type: ignore[operator]
    assert coarse.joint.pld >= exact.joint.pld  # type: ignore[operator]


def test_ledger_records_merges_round_trips_and_closes() -> None:
    ledger = _ledger("sample", (1.0, 2.0), [(0.01, 5), (0.01, 5), (0.02, 5), (0.02, 0)])
    assert ledger.segments == ((0.01, 10), (0.02, 5))
    assert ledger.rounds == 4
    assert ledger.steps == 15
    assert PrivacyLedger.from_dict(ledger.to_dict()) == ledger
    closed = ledger.close()
    assert closed.closed
    with pytest.raises(ConfigError, match="closed"):
        closed.record(0.01, 5)
    with pytest.raises(ConfigError, match=re.escape("1.5")):
        ledger.record(1.5, 5)
    with pytest.raises(ConfigError, match="-1"):
        ledger.record(0.1, -1)
    with pytest.raises(ConfigError, match="'user'"):
        PrivacyLedger("user", ledger.noise)


def test_spend_views_put_joint_first() -> None:
    spend = account(_ledger("sample", (1.0, 2.0), [(0.01, 50)]), delta=DELTA, accountants=("rdp",))
    assert isinstance(spend, PrivacySpend)
    metrics = spend.as_metrics()
    assert next(iter(metrics)) == "epsilon-joint-rdp"
    assert "epsilon-global-pld" not in metrics
    assert spend.joint.pld is None
    assert next(iter(spend.as_dict()["epsilon"])) == "joint"
    assert spend.summary().startswith("eps joint")
    with pytest.raises(ConfigError, match="prv"):
        account(spend_ledger := _ledger("sample", (1.0,), []), delta=DELTA, accountants=("prv",))
    assert account(spend_ledger, delta=DELTA).joint.rdp == 0.0


@pytest.mark.parametrize(
    ("kwargs", "bad"),
    [({"delta": 0.0}, "0.0"), ({"delta": 1.0}, "1.0"), ({"accountant": "x"}, "'x'")],
)
def test_invalid_accounting_arguments(kwargs: dict[str, object], bad: str) -> None:
    args: dict[str, object] = {"delta": DELTA, "accountant": "rdp", **kwargs}
    with pytest.raises(ConfigError, match="Found") as err:
        epsilon(1.0, [(0.1, 10)], **args)  # type: ignore[arg-type]
    assert bad in str(err.value)
    with pytest.raises(ConfigError, match=re.escape("-1.0")):
        epsilon(-1.0, [(0.1, 10)], delta=DELTA)
