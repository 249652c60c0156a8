"""The empirical audit: its bounds against closed forms, its statistics, and the attack itself."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.audit import (
    AuditConfig,
    eps_delta_bound,
    run_audit,
    tpr_at_fpr,
    tradeoff_bound,
)


@pytest.mark.parametrize(("z", "steps"), [(9.0, 5), (2.5, 5), (1.0, 1)])
@pytest.mark.parametrize("fpr", [0.01, 0.05, 0.2])
def test_tradeoff_bound_at_q_1_is_the_gaussian_tradeoff(z: float, steps: int, fpr: float) -> None:
    """E Gaussian steps of multiplier z are mu-GDP with mu = sqrt(E) / z (Dong, Roth & Su)."""
    mu = math.sqrt(steps) / z
    gdp = float(stats.norm.cdf(stats.norm.ppf(fpr) + mu))
    bound = tradeoff_bound(z, 1.0, steps, fpr)
    assert gdp - 1e-9 <= bound <= gdp + 0.01  # PLD is pessimistic: never below the truth


def test_tradeoff_bound_is_below_the_eps_delta_bound_and_falls_with_sampling() -> None:
    from hierfedcea.privacy.accounting import epsilon

    z, steps, fpr = 1.2, 5, 0.05
    eps = epsilon(z, [(1.0, steps)], delta=1e-5, accountant="pld")
    assert tradeoff_bound(z, 1.0, steps, fpr) <= eps_delta_bound(eps, 1e-5, fpr) + 1e-9
    assert tradeoff_bound(z, 0.1, steps, fpr) < tradeoff_bound(z, 1.0, steps, fpr)
    assert tradeoff_bound(0.0, 1.0, steps, fpr) == 1.0


def test_eps_delta_bound_closed_form() -> None:
    assert eps_delta_bound(1.0, 0.0, 0.05) == pytest.approx(math.e * 0.05)
    assert eps_delta_bound(0.0, 0.0, 0.3) == pytest.approx(0.3)  # eps = 0: no better than chance
    assert eps_delta_bound(1.0, 1e-5, 0.5) == pytest.approx(1 - math.exp(-1) * (0.5 - 1e-5))
    assert eps_delta_bound(math.inf, 1e-5, 0.01) == 1.0


def test_tpr_at_fpr_on_gaussians_of_known_shift() -> None:
    rng = np.random.default_rng(0)
    mu, fpr = 1.5, 0.05
    neg, pos = rng.normal(size=20_000), rng.normal(mu, size=10_000)
    tpr, tpr_ci, got_fpr, fpr_ci = tpr_at_fpr(neg, pos, fpr, 0.999)
    assert tpr_ci[0] <= stats.norm.cdf(stats.norm.ppf(fpr) + mu) <= tpr_ci[1]
    assert fpr_ci[0] <= fpr <= fpr_ci[1]
    assert tpr_ci[0] <= tpr <= tpr_ci[1]
    assert fpr_ci[0] <= got_fpr <= fpr_ci[1]


def test_bad_audit_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="trials"):
        AuditConfig(trials=5)
    with pytest.raises(ConfigError, match="fpr"):
        AuditConfig(fpr=0.7)
    with pytest.raises(ConfigError, match="epsilons"):
        AuditConfig(epsilons=(0.0,))


@pytest.mark.slow
def test_the_server_cannot_beat_the_bound_under_secret_noise_but_can_with_the_seed() -> None:
    cfg = AuditConfig(epsilons=(1.0,), trials=200, confidence=0.999)
    secret, seeded, plain = run_audit(cfg)
    assert (secret.noise, seeded.noise, plain.noise) == ("secret", "seed-known", "none")
    # The secret row's draws come from the OS CSPRNG: "violates" is a flake rate per CI run.
    # Its 99.9 % Clopper-Pearson limits give at most 1e-3 for an attack at the bound; for
    # the optimal (likelihood-ratio) attack on this mechanism, Gaussian scores N(0, 1) vs
    # N(mu, 1) with mu = sqrt(5) / z = 0.247 (z = 9.05 for epsilon 1), integrating over the
    # threshold's order statistic gives 1.1e-7 (200,000 simulated games: none closer than
    # 0.035 in TPR); this attack is weaker still. The seeded rows are fixed outcomes.
    assert not secret.violates  # within its trade-off bound
    assert secret.tpr_ci[0] <= secret.bound_tradeoff
    assert seeded.violates  # the seed removes the noise: epsilon 1 protects nothing
    assert seeded.tpr_ci[0] > 0.9
    assert plain.tpr == 1.0  # without DP the server tells every time (q = 1: no sampling noise)
    assert secret.noise_multiplier == seeded.noise_multiplier
