"""The privacy configuration: which guarantee, which clip norms, which noise (or which target).

:class:`PrivacyConfig` is a frozen, validated dataclass of primitive fields so it can be a
Hydra structured config and travel in a Flower ``run_config``.  It only *describes* the
privacy setting; :func:`hierfedcea.privacy.calibration.plan_privacy` turns it into the noise
multipliers of a concrete run (which needs the sampling rate and the planned rounds).

Modes
-----
``"none"``
    No differential privacy (the epsilon = infinity reference).
``"sample"``
    Record-level DP-SGD inside each facility: every local step draws a Poisson batch
    (rate ``q = B / n``), clips each example's gradient *per tier* to ``C_t`` and adds
    ``N(0, z_t^2 C_t^2 I)`` to each tier's summed gradient.  Neighbouring datasets differ
    by one record of one facility (add/remove).
``"facility"``
    Facility-level DP, the paper's Algorithm 1 lines 11-12: local training is not private
    per record; each tier's round update is clipped to ``C_t`` (L2) and noised with
    ``N(0, z_t^2 C_t^2 I)`` before it leaves the facility.  Neighbouring: one facility's
    whole data replaced by none (its update replaced by zero, sensitivity ``C_t``).
``"clip-only"``
    Per-example clipping exactly as in ``"sample"`` mode (same tiers, same ``C_t``, same
    Poisson batches and divisor) but **no noise**: a baseline that separates what clipping
    does to learning from what the noise does.  It is not private: nothing is accounted and
    no epsilon is reported.

Where the randomness comes from
-------------------------------
DP noise and Poisson sampling are drawn from a secret of the facility that the server never
sees: the operating system's entropy (``secure_rng=True``, the default: every draw from the
OS CSPRNG; ``False``: a generator seeded from OS entropy once per round).  Only
``reproducible_noise=True`` derives them from the run's seed, facility and round, for
simulation studies that must be bit-reproducible; then **epsilon assumes the seed is secret,
and a server that knows the run seed can remove the noise** (it sets all three).

The local tier
--------------
The local tier never leaves the facility, but in ``"sample"`` mode it is computed from the
data and feeds the next gradients of the shared tiers; trained without noise it would be
hidden data-dependent state and void the guarantee for the shared tiers.  ``local_tier``
chooses how it is handled:

``"noised"`` (default)
    clipped and noised as its own tier (``clip_local``, ``noise_local`` /
    ``target_epsilon_local``) and counted in the joint epsilon;
``"frozen"``
    not trained at all while the facility releases updates;
``"after_release"``
    frozen while updates are released; trained (without noise) only after the
    facility's last release, see :meth:`hierfedcea.training.LocalTrainer.personalize`.

In ``"facility"`` mode the whole facility is the privacy unit: any processing of its own
data before the update is clipped, the local tier included, is covered by the clip, so the
local tier is trained normally (``local_tier`` is ignored).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hierfedcea.errors import ConfigError

__all__ = [
    "ACCOUNTANTS",
    "ACCOUNTED_MODES",
    "LOCAL_TIER_HANDLING",
    "PER_EXAMPLE_MODES",
    "PRIVACY_MODES",
    "REPRODUCIBLE_NOISE_WARNING",
    "SEND_METRICS_WARNING",
    "PrivacyConfig",
    "TierNoise",
]

#: Privacy modes (see the module docstring).
PRIVACY_MODES: tuple[str, ...] = ("none", "sample", "facility", "clip-only")
#: Modes whose releases are accounted (an epsilon is reported).
ACCOUNTED_MODES: tuple[str, ...] = ("sample", "facility")
#: Modes that run per-example clipping (DP-SGD) during local training.
PER_EXAMPLE_MODES: tuple[str, ...] = ("sample", "clip-only")
#: What a run that opts into reproducible noise prints wherever its epsilon appears.
REPRODUCIBLE_NOISE_WARNING = (
    "epsilon assumes the seed is secret; a server that knows the run seed can remove the noise"
)
#: What a run that sends its monitoring metrics to the server prints.
SEND_METRICS_WARNING = (
    "monitoring metrics (train-loss, eval.*) are sent to the server un-noised: they are "
    "outside the privacy guarantee"
)
#: How the local tier is handled in ``"sample"`` mode.
LOCAL_TIER_HANDLING: tuple[str, ...] = ("noised", "frozen", "after_release")
#: dp-accounting accountants: Renyi DP and privacy loss distributions.
ACCOUNTANTS: tuple[str, ...] = ("rdp", "pld")


def _positive_finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} must be a number. Found {value!r}")
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be finite and > 0. Found {value!r}")


def _noise(name: str, value: float | None) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} must be a number or None. Found {value!r}")
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{name} must be finite and >= 0. Found {value!r}")


@dataclass(frozen=True)
class PrivacyConfig:
    """Differential-privacy settings of a run.

    Per-tier fields come in the fixed order global (tier 1), cluster (tier 2), local (tier 3).
    A noise multiplier left ``None`` is calibrated from the tier's epsilon target (or from the
    joint target) for the planned rounds before training.

    Parameters
    ----------
    mode : {"none", "sample", "facility", "clip-only"}
        Which guarantee (see the module docstring).  Default ``"sample"`` (DP-SGD);
        ``"clip-only"`` is the non-private clipping baseline.
    delta : float
        Target delta, in (0, 1); must also be below 1/n where n is the number of privacy
        units (records of a facility in ``"sample"`` mode, facilities in ``"facility"``
        mode), checked by :meth:`check_delta` once n is known.  Default 1e-5.
    clip_global, clip_cluster, clip_local : float
        L2 clip norms C_t (> 0): of each example's tier gradient in ``"sample"`` mode, of the
        tier's round update in ``"facility"`` mode.  Default 1.0 (paper: C = 1.0).
    noise_global, noise_cluster, noise_local : float or None
        Noise multipliers z_t (>= 0; noise std z_t C_t).  ``None``: calibrate from a target.
    target_epsilon_global, target_epsilon_cluster, target_epsilon_local : float
        Per-tier epsilon targets (> 0) at ``delta`` over the planned rounds, each tier's
        noise on its own.  Defaults 8 / 4 (paper Table I).  They are *not* a joint
        guarantee: see :mod:`hierfedcea.privacy.accounting`.  The local tier is never
        released, so its target is not a release budget but a bound on what its hidden,
        noised training adds to the joint epsilon: the default 1 adds ~20 % (sample level,
        100 rounds: joint RDP 17.3 with the local tier frozen, 21.2 with it noised at 1,
        36.0 at 8).
    target_epsilon_joint : float or None
        If set, calibrate the joint mechanism (all noised tiers together) to this epsilon
        and split it over the tiers by ``joint_split``; every ``noise_*`` must be ``None``.
    joint_split : tuple of float
        Shares (global, cluster, local) of the joint target, >= 0, normalised over the
        noised tiers: tier t gets ``z_t = z_joint / sqrt(w_t)``, i.e. the share ``w_t`` of
        the joint mechanism's inverse noise variance ``z_joint^-2 = sum_t z_t^-2``.
        Default equal shares (the same noise multiplier on every tier).
    accountant : {"rdp", "pld"}
        Accountant used to calibrate (both are always reported).  Default ``"rdp"``.
    local_tier : {"noised", "frozen", "after_release"}
        Local-tier handling in ``"sample"`` mode (see the module docstring).
    secure_rng : bool
        How the facility's secret randomness is drawn: True (default), every Poisson and
        noise draw from the operating system's CSPRNG (:class:`~hierfedcea.privacy.noise.
        SecureRandom`); False, a ``torch.Generator`` seeded from OS entropy for each local
        round (secret, faster, not cryptographically strong).  Ignored when
        ``reproducible_noise`` is True.
    reproducible_noise : bool
        Derive noise and sampling from the run's seed, facility index and round (a seeded
        ``torch.Generator``) so that simulation studies are bit-reproducible.  Default
        False.  The server knows all three, so it can regenerate and subtract the noise:
        every report of such a run carries :data:`REPRODUCIBLE_NOISE_WARNING`.
    send_metrics : bool
        Send the un-noised monitoring metrics (training loss, closed-loop evaluation) in the
        replies to the server.  Default False: the facility writes them to its own store,
        which only a simulation harness on the same machine reads.  True puts them outside
        the guarantee (:data:`SEND_METRICS_WARNING`).
    sampling_rate_grid : float
        Relative grid step r >= 0 for the accountant's cache: a sampling rate q is rounded
        *up* to the next point of the geometric grid (1 + r)^k, a valid (conservative)
        bound because epsilon grows with q.  0 (default): exact q.
    """

    mode: str = "sample"
    delta: float = 1e-5
    clip_global: float = 1.0
    clip_cluster: float = 1.0
    clip_local: float = 1.0
    noise_global: float | None = None
    noise_cluster: float | None = None
    noise_local: float | None = None
    target_epsilon_global: float = 8.0
    target_epsilon_cluster: float = 4.0
    target_epsilon_local: float = 1.0
    target_epsilon_joint: float | None = None
    joint_split: tuple[float, ...] = (1.0, 1.0, 1.0)
    accountant: str = "rdp"
    local_tier: str = "noised"
    secure_rng: bool = True
    reproducible_noise: bool = False
    send_metrics: bool = False
    sampling_rate_grid: float = 0.0

    def __post_init__(self) -> None:
        if self.mode not in PRIVACY_MODES:
            raise ConfigError(f"mode must be one of {PRIVACY_MODES}. Found {self.mode!r}")
        if self.local_tier not in LOCAL_TIER_HANDLING:
            raise ConfigError(
                f"local_tier must be one of {LOCAL_TIER_HANDLING}. Found {self.local_tier!r}"
            )
        if self.accountant not in ACCOUNTANTS:
            raise ConfigError(f"accountant must be one of {ACCOUNTANTS}. Found {self.accountant!r}")
        if isinstance(self.delta, bool) or not isinstance(self.delta, int | float):
            raise ConfigError(f"delta must be a number. Found {self.delta!r}")
        if not 0.0 < self.delta < 1.0:
            raise ConfigError(f"delta must be in (0, 1). Found {self.delta!r}")
        for name in ("clip_global", "clip_cluster", "clip_local"):
            _positive_finite(name, getattr(self, name))
        for name in ("noise_global", "noise_cluster", "noise_local"):
            _noise(name, getattr(self, name))
        for name in ("target_epsilon_global", "target_epsilon_cluster", "target_epsilon_local"):
            _positive_finite(name, getattr(self, name))
        if self.target_epsilon_joint is not None:
            _positive_finite("target_epsilon_joint", self.target_epsilon_joint)
            given = [
                n
                for n in ("noise_global", "noise_cluster", "noise_local")
                if getattr(self, n) is not None
            ]
            if given:
                raise ConfigError(
                    "target_epsilon_joint calibrates every noise multiplier; leave "
                    f"{given} as None. Found target_epsilon_joint={self.target_epsilon_joint!r}"
                )
        split = tuple(self.joint_split)
        if len(split) != 3 or not all(
            isinstance(w, int | float) and not isinstance(w, bool) and math.isfinite(w) and w >= 0
            for w in split
        ):
            raise ConfigError(
                "joint_split must be three finite shares >= 0 (global, cluster, local). "
                f"Found {self.joint_split!r}"
            )
        if not sum(split[:2]) > 0:
            raise ConfigError(
                f"joint_split must give the shared tiers a share > 0. Found {self.joint_split!r}"
            )
        object.__setattr__(self, "joint_split", tuple(float(w) for w in split))
        for name in ("secure_rng", "reproducible_noise", "send_metrics"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be a bool. Found {getattr(self, name)!r}")
        if not (math.isfinite(self.sampling_rate_grid) and 0.0 <= self.sampling_rate_grid < 1.0):
            raise ConfigError(
                f"sampling_rate_grid must be in [0, 1). Found {self.sampling_rate_grid!r}"
            )

    @property
    def enabled(self) -> bool:
        """True unless ``mode == "none"``."""
        return self.mode != "none"

    @property
    def accounted(self) -> bool:
        """True if releases are accounted and an epsilon is reported (``sample``, ``facility``)."""
        return self.mode in ACCOUNTED_MODES

    @property
    def per_example(self) -> bool:
        """True if local training clips per example (``sample``, ``clip-only``)."""
        return self.mode in PER_EXAMPLE_MODES

    @property
    def secret_noise(self) -> bool:
        """True if DP noise and sampling come from the facility's own secret (OS entropy)."""
        return self.accounted and not self.reproducible_noise

    def notes(self) -> tuple[str, ...]:
        """Warnings every report of a run under this setting must carry (may be empty)."""
        out = []
        if self.accounted and self.reproducible_noise:
            out.append(REPRODUCIBLE_NOISE_WARNING)
        if self.send_metrics and self.enabled:
            out.append(SEND_METRICS_WARNING)
        if self.clip_only:
            out.append("clip-only: per-example clipping without noise is not private")
        return tuple(out)

    @property
    def clip_only(self) -> bool:
        """Whether this is a clip-only control: per-example clipping, no noise at all.

        The ``"clip-only"`` mode, or record-level DP-SGD (``"sample"``) with every noise
        multiplier 0 (the same clipping and sampling; epsilon infinite).  Methods that add no
        noise otherwise (Local-Only, the pooled baselines) clip in this control too.
        """
        if self.mode == "clip-only":
            return True
        noise = (self.noise_global, self.noise_cluster, self.noise_local)
        return self.mode == "sample" and all(z == 0.0 for z in noise)

    def check_delta(self, num_units: int) -> None:
        """Refuse a delta that is not below ``1 / num_units``.

        Parameters
        ----------
        num_units : int
            Number of privacy units: records of the facility (``"sample"``) or facilities
            (``"facility"``).  With delta >= 1/n a mechanism that publishes one random unit
            in the clear would satisfy the definition.

        Raises
        ------
        ConfigError
            If ``num_units < 1`` or ``delta >= 1 / num_units``.
        """
        if isinstance(num_units, bool) or not isinstance(num_units, int) or num_units < 1:
            raise ConfigError(f"num_units must be an int >= 1. Found {num_units!r}")
        if not self.delta < 1.0 / num_units:
            raise ConfigError(
                f"delta must be < 1/n = {1.0 / num_units:.3g} for n = {num_units} privacy units. "
                f"Found delta={self.delta!r}"
            )


@dataclass(frozen=True)
class TierNoise:
    """Resolved per-tier DP parameters: each noised tier's clip norm C_t and multiplier z_t.

    Built by :func:`hierfedcea.privacy.calibration.plan_privacy`; used by the DP-SGD engine,
    facility-level DP and the accountant.  Order is the order of ``tiers``.

    Parameters
    ----------
    tiers : tuple of str
        Tier names (``"global"``, ``"cluster"``, ``"local"``), each once.
    clip_norms : tuple of float
        C_t > 0, same order.
    noise_multipliers : tuple of float
        z_t >= 0, same order; the noise std of tier t is z_t C_t.
    """

    tiers: tuple[str, ...]
    clip_norms: tuple[float, ...]
    noise_multipliers: tuple[float, ...]

    def __post_init__(self) -> None:
        tiers = tuple(str(t) for t in self.tiers)
        if not tiers or len(set(tiers)) != len(tiers):
            raise ConfigError(f"tiers must be non-empty and distinct. Found {self.tiers!r}")
        if len(self.clip_norms) != len(tiers) or len(self.noise_multipliers) != len(tiers):
            raise ConfigError(
                f"need one clip norm and one noise multiplier per tier {tiers}. Found "
                f"clip_norms={self.clip_norms!r}, noise_multipliers={self.noise_multipliers!r}"
            )
        for tier, c, z in zip(tiers, self.clip_norms, self.noise_multipliers, strict=True):
            _positive_finite(f"clip norm of tier {tier!r}", c)
            _noise(f"noise multiplier of tier {tier!r}", z)
        object.__setattr__(self, "tiers", tiers)
        object.__setattr__(self, "clip_norms", tuple(float(c) for c in self.clip_norms))
        object.__setattr__(
            self, "noise_multipliers", tuple(float(z) for z in self.noise_multipliers)
        )

    def clip_norm(self, tier: str) -> float:
        """C_t of ``tier``."""
        return self.clip_norms[self._index(tier)]

    def noise_multiplier(self, tier: str) -> float:
        """z_t of ``tier``."""
        return self.noise_multipliers[self._index(tier)]

    def _index(self, tier: str) -> int:
        try:
            return self.tiers.index(str(getattr(tier, "value", tier)))
        except ValueError:
            raise ConfigError(f"tier {tier!r} is not noised here; noised: {self.tiers}") from None

    @property
    def joint_noise_multiplier(self) -> float:
        """z_joint = (sum_t z_t^-2)^-1/2 of the joint mechanism (0 if any z_t is 0)."""
        if any(z == 0.0 for z in self.noise_multipliers):
            return 0.0
        return float(sum(z**-2 for z in self.noise_multipliers) ** -0.5)

    def to_dict(self) -> dict[str, dict[str, float]]:
        """``{tier: {"clip_norm": C_t, "noise_multiplier": z_t}}`` (JSON-friendly)."""
        return {
            t: {"clip_norm": c, "noise_multiplier": z}
            for t, c, z in zip(self.tiers, self.clip_norms, self.noise_multipliers, strict=True)
        }

    @classmethod
    def from_dict(cls, data: dict[str, dict[str, float]]) -> TierNoise:
        """Inverse of :meth:`to_dict`."""
        tiers = tuple(data)
        return cls(
            tiers,
            tuple(float(data[t]["clip_norm"]) for t in tiers),
            tuple(float(data[t]["noise_multiplier"]) for t in tiers),
        )
