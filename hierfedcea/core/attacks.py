"""Byzantine corruptions of a facility's update, for robustness experiments.

Each attack maps an honest update ``Δ`` (returned minus received parameters) to the update a
faulty or malicious facility sends instead.  They are pure: randomness comes only from the
``numpy.random.Generator`` passed in.

========================  ====================================================
``"none"``                ``Δ``
``"sign-flip"``           ``-Δ`` (reverses the honest direction)
``"scale"``               ``factor * Δ`` (boosting; ``factor < 0`` also flips)
``"gaussian"``            ``Δ + N(0, std² I)`` (noise of ``std`` per coordinate)
``"garbage"``             arbitrary finite values: each coordinate ``±10^e`` with a random
                          sign and ``e ~ U(-3, log10 |factor|)`` (``Δ`` is ignored)
========================  ====================================================

:func:`corrupt_parameters` applies one to a whole record of parameter arrays, which is what a
client returns.  ``AttackConfig.tiers`` says which shared tiers the attacker corrupts:
``"shared"`` (every parameter it sends), ``"global"`` (tier 1 only) or ``"cluster"`` (tier 2
only); the other tiers go out as honest training left them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.core.validation import require_choice, require_real
from hierfedcea.errors import ConfigError

__all__ = [
    "ATTACKS",
    "ATTACK_TIERS",
    "AttackConfig",
    "corrupt_parameters",
    "garbage",
    "gaussian_noise",
    "scale",
    "sign_flip",
]


def sign_flip(update: ArrayLike) -> NDArray[np.float64]:
    """Return ``-update``."""
    return -np.asarray(update, dtype=np.float64)


def scale(update: ArrayLike, factor: float) -> NDArray[np.float64]:
    """Return ``factor * update`` (``factor`` finite)."""
    f = require_real("factor", factor)
    return f * np.asarray(update, dtype=np.float64)


def gaussian_noise(update: ArrayLike, std: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """Return ``update + N(0, std² I)`` drawn from ``rng`` (``std`` >= 0, in update units)."""
    s = require_real("std", std, 0.0)
    u = np.asarray(update, dtype=np.float64)
    return u + rng.normal(0.0, s, size=u.shape)


def garbage(update: ArrayLike, factor: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """Arbitrary finite values of the shape of ``update``: ``±10^e``, ``e ~ U(-3, log10|f|)``.

    Magnitudes spread over many decades up to ``|factor|`` (>= 1e-3), random signs; nothing
    of ``update`` is kept. Drawn from ``rng``.
    """
    f = abs(require_real("factor", factor))
    u = np.asarray(update, dtype=np.float64)
    top = np.log10(max(f, 1e-3))
    exponent = rng.uniform(-3.0, top, size=u.shape)
    sign = np.where(rng.random(size=u.shape) < 0.5, -1.0, 1.0)
    return np.asarray(sign * 10.0**exponent, dtype=np.float64)


def _none(u: NDArray[np.float64], c: AttackConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    return u


#: Attack name -> ``f(update, config, rng)``.
ATTACKS: Mapping[
    str, Callable[[NDArray[np.float64], AttackConfig, np.random.Generator], NDArray[np.float64]]
] = {
    "none": _none,
    "sign-flip": lambda u, c, rng: sign_flip(u),
    "scale": lambda u, c, rng: scale(u, c.factor),
    "gaussian": lambda u, c, rng: gaussian_noise(u, c.std, rng),
    "garbage": lambda u, c, rng: garbage(u, c.factor, rng),
}


#: Which shared tiers an attacker corrupts (see the module docstring).
ATTACK_TIERS: tuple[str, ...] = ("shared", "global", "cluster")


@dataclass(frozen=True)
class AttackConfig:
    """One attack and its parameters.

    Parameters
    ----------
    kind : str
        A key of :data:`ATTACKS`.
    factor : float
        Multiplier of ``"scale"``, largest magnitude of ``"garbage"`` (finite).
    std : float
        Standard deviation of ``"gaussian"``, >= 0, in the units of the parameters.
    tiers : str
        One of :data:`ATTACK_TIERS`: the tiers corrupted (default every shared one).
    """

    kind: str = "none"
    factor: float = 10.0
    std: float = 1.0
    tiers: str = "shared"

    def __post_init__(self) -> None:
        require_choice("kind", self.kind, tuple(ATTACKS))
        require_real("factor", self.factor)
        require_real("std", self.std, 0.0)
        require_choice("tiers", self.tiers, ATTACK_TIERS)

    def targets(self, tier: str) -> bool:
        """Whether parameters of ``tier`` (``"global"``, ``"cluster"``, ...) are corrupted."""
        return self.tiers == "shared" or self.tiers == tier

    def apply(self, update: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
        """Corrupt one update vector (any shape)."""
        return ATTACKS[self.kind](np.asarray(update, dtype=np.float64), self, rng)


def corrupt_parameters(
    sent: Mapping[str, NDArray[np.floating]],
    trained: Mapping[str, NDArray[np.floating]],
    attack: AttackConfig,
    rng: np.random.Generator,
    tier_of: Callable[[str], str] | None = None,
) -> dict[str, NDArray[np.floating]]:
    """Parameters a Byzantine facility returns: ``sent + attack(trained - sent)``.

    Parameters
    ----------
    sent, trained : mapping of str to ndarray
        Same keys and shapes: what the server sent and what honest training produced.
    attack : AttackConfig
    rng : numpy.random.Generator
        Source of any randomness (draws follow the key order of ``sent``, corrupted keys
        only).
    tier_of : callable, optional
        The tier of a key (e.g. ``"global"``); keys whose tier ``attack.tiers`` does not
        target are returned as ``trained``.  None: every key is corrupted.

    Returns
    -------
    dict of str to ndarray
        Arrays of the dtypes of ``trained``.
    """
    if set(sent) != set(trained):
        raise ConfigError(
            f"sent and trained must have the same keys. Found {sorted(sent)!r} and "
            f"{sorted(trained)!r}"
        )
    out: dict[str, NDArray[np.floating]] = {}
    for key, s in sent.items():
        t = trained[key]
        if np.shape(s) != np.shape(t):
            raise ConfigError(f"{key!r}: shapes differ, {np.shape(s)} and {np.shape(t)}")
        if tier_of is not None and not attack.targets(tier_of(key)):
            out[key] = np.asarray(t)
            continue
        base = np.asarray(s, dtype=np.float64)
        delta = attack.apply(np.asarray(t, dtype=np.float64) - base, rng)
        out[key] = (base + delta).astype(np.asarray(t).dtype)
    return out
