"""Random sources for DP-SGD: Gaussian noise and Poisson sampling, seeded or from the OS CSPRNG.

Two sources implement :class:`RandomSource`:

:class:`TorchRandom`
    a :class:`torch.Generator` (CPU: Mersenne Twister), either seeded by the caller
    (reproducible noise, for simulation studies: whoever knows the seed can predict the noise
    and subtract it) or seeded from 64 bits of OS entropy (:func:`secret_generator`, the
    ``secure_rng=False`` secret source: nobody knows the seed, but Mersenne Twister is not a
    cryptographic generator).
:class:`SecureRandom`
    the operating system's CSPRNG (``os.urandom``; on Linux the kernel's ChaCha20-based
    ``getrandom``).  Opacus's own ``secure_mode`` needs ``torchcsprng`` (its ``PrivacyEngine``
    raises without it), and the package index offers no distribution of it for this Python
    and torch, so this module provides the equivalent:

    * uniforms are 53-bit fractions of 64-bit words from ``os.urandom``;
    * a standard normal is the Box-Muller transform of two such uniforms, computed in
      float64;
    * every noise value is ``(g1 + g2 + g3 + g4) / 2`` of four such normals, the defence of
      Holohan & Braghin (2021, arXiv:2107.10138, section 5.1, n = 2) against floating-point
      attacks on Gaussian samplers, the same construction as Opacus's ``secure_mode``.

    What this does **not** guarantee: the samples are floating-point approximations of a
    Gaussian (a discrete Gaussian sampler, Canonne, Kamath & Steinke 2020, would be exact);
    the noise is added to float32 gradients; no defence against timing side channels.
    It cannot be seeded (runs are not reproducible), by design.

Poisson sampling (:func:`poisson_indices`) includes each of n records independently with
probability q.  It draws the gaps between included records, which are geometric,
``G = floor(log U / log(1 - q))``: the same distribution as n Bernoulli(q) trials (up to
float64 rounding of the logarithms) for about q*n uniforms instead of n.
"""

from __future__ import annotations

import math
import os
import secrets
from typing import Protocol, runtime_checkable

import numpy as np
import torch

from hierfedcea.errors import ConfigError

__all__ = [
    "RandomSource",
    "SecureRandom",
    "TorchRandom",
    "make_random_source",
    "poisson_indices",
    "secret_generator",
]

_TWO_PI = 2.0 * math.pi
_INV_2_53 = 2.0**-53


@runtime_checkable
class RandomSource(Protocol):
    """Where DP randomness comes from."""

    @property
    def secure(self) -> bool:
        """True if the draws come from a cryptographically secure generator."""
        ...

    def uniform(self, n: int) -> torch.Tensor:
        """Return ``n`` independent U[0, 1) draws, float64."""
        ...

    def normal(self, n: int) -> torch.Tensor:
        """Return ``n`` independent N(0, 1) draws, float32."""
        ...


class TorchRandom:
    """Seeded source: draws from a :class:`torch.Generator` (reproducible, not secure).

    Parameters
    ----------
    generator : torch.Generator
        CPU generator; the caller seeds it (``torch.Generator().manual_seed(seed)``).
    """

    secure = False

    def __init__(self, generator: torch.Generator) -> None:
        if not isinstance(generator, torch.Generator):
            raise ConfigError(f"generator must be a torch.Generator. Found {generator!r}")
        self.generator = generator

    def uniform(self, n: int) -> torch.Tensor:
        """Return ``n`` U[0, 1) draws (float64)."""
        return torch.rand(n, generator=self.generator, dtype=torch.float64)

    def normal(self, n: int) -> torch.Tensor:
        """Return ``n`` N(0, 1) draws (float32)."""
        return torch.randn(n, generator=self.generator, dtype=torch.float32)


class SecureRandom:
    """Unseedable source on the OS CSPRNG, with the 2n-Gaussian-sum defence (n = 2).

    See the module docstring for what is and is not guaranteed.
    """

    secure = True

    @staticmethod
    def _uniform_np(n: int) -> np.ndarray:
        words = np.frombuffer(os.urandom(8 * n), dtype=np.uint64) >> np.uint64(11)
        return words.astype(np.float64) * _INV_2_53

    def uniform(self, n: int) -> torch.Tensor:
        """Return ``n`` U[0, 1) draws (float64, multiples of 2^-53)."""
        return torch.from_numpy(self._uniform_np(n))

    def normal(self, n: int) -> torch.Tensor:
        """Return ``n`` N(0, 1) draws (float32): each the half-sum of four Box-Muller normals."""
        pairs = 2 * n  # 4 n normals = 2 n Box-Muller pairs
        u = self._uniform_np(2 * pairs).reshape(2, pairs)
        radius = np.sqrt(-2.0 * np.log1p(-u[0]))  # 1 - u in (0, 1]: log finite
        angle = _TWO_PI * u[1]
        normals = np.concatenate([radius * np.cos(angle), radius * np.sin(angle)])
        out = normals.reshape(4, n).sum(axis=0) * 0.5
        return torch.from_numpy(out.astype(np.float32))


def secret_generator() -> torch.Generator:
    """A ``torch.Generator`` seeded with 64 bits of OS entropy (``secrets``): secret, not stored."""
    return torch.Generator().manual_seed(secrets.randbits(64))


def make_random_source(*, secure: bool, generator: torch.Generator | None) -> RandomSource:
    """Return the source a privacy setting asks for.

    Parameters
    ----------
    secure : bool
        ``PrivacyConfig.secure_rng``: with no ``generator``, draw everything from the OS
        CSPRNG (:class:`SecureRandom`) rather than from a generator seeded from OS entropy.
    generator : torch.Generator or None
        A seeded generator (reproducible noise: whoever knows its seed knows the noise);
        ``None``: a secret source from OS entropy, as ``secure`` says.

    Raises
    ------
    ConfigError
        If ``secure`` and a generator is given: a seeded generator would defeat the CSPRNG
        (Opacus refuses the same combination).
    """
    if generator is not None:
        if secure:
            raise ConfigError(
                "secure_rng=True draws from the OS CSPRNG and cannot be seeded; "
                f"do not pass a generator. Found {generator!r}"
            )
        return TorchRandom(generator)
    return SecureRandom() if secure else TorchRandom(secret_generator())


def poisson_indices(source: RandomSource, num_records: int, rate: float) -> torch.Tensor:
    """Indices of a Poisson sample: each of ``num_records`` included with probability ``rate``.

    Parameters
    ----------
    source : RandomSource
        Where the uniforms come from.
    num_records : int
        n >= 0.
    rate : float
        q in (0, 1].

    Returns
    -------
    torch.Tensor
        Sorted int64 indices in ``[0, n)``; the batch size is Binomial(n, q).
    """
    if not 0.0 < rate <= 1.0:
        raise ConfigError(f"sampling rate must be in (0, 1]. Found {rate!r}")
    if num_records < 0:
        raise ConfigError(f"num_records must be >= 0. Found {num_records!r}")
    if rate == 1.0 or num_records == 0:
        return torch.arange(num_records, dtype=torch.int64)
    log_keep = math.log1p(-rate)
    mean = num_records * rate
    chunk = int(mean + 4.0 * math.sqrt(mean) + 8.0)
    parts: list[torch.Tensor] = []
    start = -1  # position of the last included record
    while True:
        u = source.uniform(chunk)
        gaps = torch.floor(torch.log1p(-u) / log_keep)  # 1 - u in (0, 1]: Geometric(q) on {0,1,..}
        positions = torch.cumsum(gaps + 1.0, dim=0) + start
        inside = positions < num_records
        if bool(inside.all()):
            parts.append(positions)
            start = int(positions[-1].item())
            continue
        parts.append(positions[inside])
        break
    return torch.cat(parts).to(torch.int64)
