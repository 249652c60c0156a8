"""Tiered differential privacy for hierfedcea: DP-SGD on Opacus, accounting on dp-accounting.

* :class:`PrivacyConfig` describes a setting (mode, delta, per-tier clip norms, noise
  multipliers or epsilon targets, local-tier handling, secure RNG);
* :func:`plan_privacy` resolves it for a run, calibrating noise multipliers with
  ``dp_accounting.calibrate_dp_mechanism`` (:class:`PrivacyPlan`, :class:`TierNoise`);
* :class:`TieredDPSGD` computes per-tier clipped and noised gradients from Opacus's
  per-sample gradients; :func:`privatize_update` is facility-level DP (Algorithm 1);
* :class:`PrivacyLedger` records a facility's releases and :func:`account` turns it into the
  joint epsilon (the guarantee, shown first) and each tier's epsilon, RDP and PLD.

See ``docs/privacy.md`` for the threat models and what is and is not guaranteed.
"""

from __future__ import annotations

from hierfedcea.privacy.accounting import (
    JOINT,
    Epsilon,
    PrivacySpend,
    account,
    dp_event,
    epsilon,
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
)

__all__ = [
    "ACCOUNTANTS",
    "JOINT",
    "LOCAL_TIER_HANDLING",
    "PRIVACY_MODES",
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
    "calibrate_noise_multiplier",
    "dp_event",
    "epsilon",
    "make_random_source",
    "mse_per_example",
    "noised_tiers",
    "plan_privacy",
    "poisson_indices",
    "privatize_update",
    "resolve_plan",
    "round_sampling_rate",
]
