"""Tiered differential privacy for hierfedcea: DP-SGD on Opacus, accounting on dp-accounting.

* :class:`PrivacyConfig` describes a setting (mode, delta, per-tier clip norms, noise
  multipliers or epsilon targets, local-tier handling, where the noise comes from);
* :func:`plan_privacy` resolves it for a run, calibrating noise multipliers with
  ``dp_accounting.calibrate_dp_mechanism`` (:class:`PrivacyPlan`, :class:`TierNoise`);
* :class:`TieredDPSGD` computes per-tier clipped and noised gradients from Opacus's
  per-sample gradients; :func:`privatize_update` is facility-level DP (Algorithm 1);
* :class:`PrivacyLedger` records a facility's releases and :func:`account` turns it into the
  joint epsilon (the guarantee, shown first) and each tier's epsilon, RDP and PLD;
  :func:`account_composed` composes several ledgers (jobs on the same data);
* noise and sampling come from the facility's secret (:class:`SecureRandom`, or
  :func:`secret_generator`); seeded noise only with ``reproducible_noise=True``;
* :mod:`hierfedcea.privacy.audit` attacks a facility's release and compares with the bound.

See ``docs/privacy.md`` for the threat models and what is and is not guaranteed.
"""

from __future__ import annotations

from hierfedcea.privacy.accounting import (
    JOINT,
    Epsilon,
    PrivacySpend,
    account,
    account_composed,
    dp_event,
    epsilon,
    privacy_profile,
    round_sampling_rate,
)
from hierfedcea.privacy.calibration import (
    PrivacyPlan,
    calibrate_noise_multiplier,
    noised_tiers,
    plan_privacy,
    resolve_plan,
)
from hierfedcea.privacy.config import (
    ACCOUNTANTS,
    LOCAL_TIER_HANDLING,
    PRIVACY_MODES,
    REPRODUCIBLE_NOISE_WARNING,
    PrivacyConfig,
    TierNoise,
)
from hierfedcea.privacy.dpsgd import PerSampleGradients, TieredDPSGD, mse_per_example
from hierfedcea.privacy.facility import FacilityRelease, privatize_update
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.privacy.noise import (
    RandomSource,
    SecureRandom,
    TorchRandom,
    make_random_source,
    poisson_indices,
    secret_generator,
)

__all__ = [
    "ACCOUNTANTS",
    "JOINT",
    "LOCAL_TIER_HANDLING",
    "PRIVACY_MODES",
    "REPRODUCIBLE_NOISE_WARNING",
    "Epsilon",
    "FacilityRelease",
    "PerSampleGradients",
    "PrivacyConfig",
    "PrivacyLedger",
    "PrivacyPlan",
    "PrivacySpend",
    "RandomSource",
    "SecureRandom",
    "TierNoise",
    "TieredDPSGD",
    "TorchRandom",
    "account",
    "account_composed",
    "calibrate_noise_multiplier",
    "dp_event",
    "epsilon",
    "make_random_source",
    "mse_per_example",
    "noised_tiers",
    "plan_privacy",
    "poisson_indices",
    "privacy_profile",
    "privatize_update",
    "resolve_plan",
    "round_sampling_rate",
    "secret_generator",
]
