"""A facility's privacy ledger: what it has released so far, as an immutable record.

The ledger is the only privacy state a facility keeps between rounds (Flower's
``context.state`` holds its :meth:`PrivacyLedger.to_dict`).  Its segments are
``(sampling rate, steps)`` pairs, run-length merged, from which
:func:`hierfedcea.privacy.accounting.account` computes every epsilon.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, replace
from typing import Any

from hierfedcea.errors import ConfigError
from hierfedcea.privacy.config import TierNoise

__all__ = ["PrivacyLedger", "Segments", "check_segments"]

Segments = tuple[tuple[float, int], ...]


def check_segments(segments: Iterable[tuple[float, int]]) -> Segments:
    """Validate ``(rate in (0, 1], steps >= 0)`` pairs; drop zero-step ones."""
    out = []
    for q, steps in segments:
        if not 0.0 < q <= 1.0:
            raise ConfigError(f"sampling rate must be in (0, 1]. Found {q!r}")
        if isinstance(steps, bool) or int(steps) != steps or steps < 0:
            raise ConfigError(f"steps must be an int >= 0. Found {steps!r}")
        if steps:
            out.append((float(q), int(steps)))
    return tuple(out)


@dataclass(frozen=True)
class PrivacyLedger:
    """What one facility has released so far: an immutable, JSON-friendly record.

    Keep it in the facility's state (``to_dict`` / ``from_dict``) and pass it to each local
    round; :func:`account` turns it into epsilons.

    Parameters
    ----------
    mode : {"sample", "facility"}
        Which mechanism the segments count (see the module docstring).
    noise : TierNoise
        Clip norms and noise multipliers of the noised tiers (fixed for the ledger).
    segments : tuple of (float, int)
        ``(sampling rate, steps)`` run-length merged: local steps in ``"sample"`` mode,
        rounds in ``"facility"`` mode.
    rounds : int
        Releases (rounds) recorded, including ``missed_rounds``.
    last_round : int
        Highest server round recorded (a gap after it is detected and counted), 0 if unknown.
    closed : bool
        True once the facility has made its last release (``after_release`` local tier).
    missed_rounds : int
        Rounds missing from the facility's own round sequence (a lost state update or a
        missed message), counted conservatively as full releases.
    """

    mode: str
    noise: TierNoise
    segments: Segments = ()
    rounds: int = 0
    last_round: int = 0
    closed: bool = False
    missed_rounds: int = 0

    def __post_init__(self) -> None:
        if self.mode not in ("sample", "facility"):
            raise ConfigError(f"ledger mode must be 'sample' or 'facility'. Found {self.mode!r}")
        object.__setattr__(self, "segments", check_segments(self.segments))

    @property
    def steps(self) -> int:
        """Mechanism invocations recorded (local steps or rounds)."""
        return sum(s for _, s in self.segments)

    def record(self, sampling_rate: float, steps: int, *, server_round: int = 0) -> PrivacyLedger:
        """Return the ledger with one more release of ``steps`` mechanisms at ``sampling_rate``.

        Raises
        ------
        ConfigError
            If the ledger is closed (the facility's last release was made).
        """
        return self._add(sampling_rate, steps, rounds=1, missed=0, server_round=server_round)

    def record_missed(
        self, sampling_rate: float, steps: int, *, rounds: int, server_round: int
    ) -> PrivacyLedger:
        """Return the ledger with ``rounds`` missed rounds counted as ``steps`` mechanisms."""
        return self._add(
            sampling_rate, steps, rounds=rounds, missed=rounds, server_round=server_round
        )

    def _add(
        self, sampling_rate: float, steps: int, *, rounds: int, missed: int, server_round: int
    ) -> PrivacyLedger:
        if self.closed:
            raise ConfigError(
                "this facility's ledger is closed (its local tier was trained after its last "
                f"release); releasing again would void the guarantee. Found rounds={self.rounds}"
            )
        segs = list(self.segments)
        for q, n in check_segments([(sampling_rate, steps)]):  # nothing if steps == 0
            if segs and segs[-1][0] == q:
                segs[-1] = (q, segs[-1][1] + n)
            else:
                segs.append((q, n))
        return replace(
            self,
            segments=tuple(segs),
            rounds=self.rounds + rounds,
            last_round=max(self.last_round, int(server_round)),
            missed_rounds=self.missed_rounds + missed,
        )

    def close(self) -> PrivacyLedger:
        """Return the ledger marked as having made its last release."""
        return replace(self, closed=True)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (for Flower's ``context.state`` or results files)."""
        return {
            "mode": self.mode,
            "noise": self.noise.to_dict(),
            "segments": [[q, s] for q, s in self.segments],
            "rounds": self.rounds,
            "last_round": self.last_round,
            "closed": self.closed,
            "missed_rounds": self.missed_rounds,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> PrivacyLedger:
        """Inverse of :meth:`to_dict`."""
        return cls(
            str(data["mode"]),
            TierNoise.from_dict(dict(data["noise"])),
            tuple((float(q), int(s)) for q, s in data["segments"]),
            int(data["rounds"]),
            int(data["last_round"]),
            bool(data["closed"]),
            int(data.get("missed_rounds", 0)),
        )
