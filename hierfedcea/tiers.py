"""Tier maps: which parameter of a model belongs to which sharing tier.

A *tier map* assigns every named parameter of a model to exactly one tier:

``global``
    aggregated over all facilities (HierFedCEA: trust-weighted),
``cluster``
    aggregated inside the facility's cluster (HierFedCEA: crop family, refined),
``local``
    never leaves the facility.

The map is generic (parameter name -> tier) so any torch model can be tiered; the
paper's map for the 7-3-3 PID MLP lives in :mod:`hierfedcea.model`.  This module is
pure numpy (no torch, no flwr) so the aggregation core can use it.

:class:`TierLayout` fixes an order and the shapes of the parameters of each tier so a
tier can be flattened into one vector (for cosine similarities, norms, clipping and
noise) and restored.  Keys of records exchanged with facilities are
``"<tier>/<parameter name>"`` (see :func:`record_key`).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from numpy.typing import NDArray

from hierfedcea.errors import TierMapError

__all__ = [
    "SHARED_TIERS",
    "Tier",
    "TierLayout",
    "TierMap",
    "parse_record_key",
    "record_key",
]


class Tier(str, Enum):
    """Sharing tier of a parameter."""

    GLOBAL = "global"
    CLUSTER = "cluster"
    LOCAL = "local"

    @classmethod
    def parse(cls, value: str | Tier) -> Tier:
        """Return the tier named ``value``.

        Raises
        ------
        TierMapError
            If ``value`` is not one of ``global``, ``cluster``, ``local``.
        """
        if isinstance(value, Tier):
            return value
        try:
            return cls(value)
        except ValueError:
            names = ", ".join(t.value for t in cls)
            raise TierMapError(f"unknown tier {value!r}; expected one of {names}") from None


#: Tiers whose parameters are sent to the server.
SHARED_TIERS: tuple[Tier, ...] = (Tier.GLOBAL, Tier.CLUSTER)


@dataclass(frozen=True)
class TierMap:
    """Immutable assignment of parameter names to tiers.

    Build one with :meth:`from_groups` (tier -> names) or :meth:`from_pairs`; both
    refuse a name that appears twice.  Iteration order is the order given.

    Parameters
    ----------
    pairs : tuple of (str, Tier)
        ``(parameter name, tier)`` in a fixed order.
    """

    pairs: tuple[tuple[str, Tier], ...]
    _index: dict[str, Tier] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index: dict[str, Tier] = {}
        for name, tier in self.pairs:
            if not isinstance(name, str) or not name:
                raise TierMapError(f"parameter names must be non-empty strings. Found {name!r}")
            if name in index:
                raise TierMapError(
                    f"parameter {name!r} is named twice in the tier map "
                    f"(as {index[name].value!r} and {Tier.parse(tier).value!r})"
                )
            index[name] = Tier.parse(tier)
        if not index:
            raise TierMapError("a tier map must name at least one parameter")
        object.__setattr__(self, "pairs", tuple((n, index[n]) for n, _ in self.pairs))
        object.__setattr__(self, "_index", index)

    # ------------------------------------------------------------------ builders
    @classmethod
    def from_pairs(cls, pairs: Iterable[tuple[str, str | Tier]]) -> TierMap:
        """Build a map from ``(name, tier)`` pairs."""
        return cls(tuple((name, Tier.parse(tier)) for name, tier in pairs))

    @classmethod
    def from_groups(cls, groups: Mapping[str | Tier, Iterable[str]]) -> TierMap:
        """Build a map from ``{tier: [parameter names]}``."""
        return cls.from_pairs(
            (name, Tier.parse(tier)) for tier, names in groups.items() for name in names
        )

    @classmethod
    def uniform(cls, names: Iterable[str], tier: str | Tier = Tier.GLOBAL) -> TierMap:
        """Put every parameter in one tier (``global`` gives plain FedAvg)."""
        return cls.from_pairs((name, tier) for name in names)

    @classmethod
    def from_dict(cls, data: Mapping[str, str]) -> TierMap:
        """Inverse of :meth:`to_dict`."""
        return cls.from_pairs(data.items())

    # ------------------------------------------------------------------ queries
    def __iter__(self) -> Iterator[str]:
        return (name for name, _ in self.pairs)

    def __len__(self) -> int:
        return len(self.pairs)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def tier_of(self, name: str) -> Tier:
        """Return the tier of parameter ``name``."""
        try:
            return self._index[name]
        except KeyError:
            raise TierMapError(f"parameter {name!r} is not in the tier map") from None

    def names(self, tier: str | Tier) -> tuple[str, ...]:
        """Return the parameter names of ``tier`` in map order."""
        t = Tier.parse(tier)
        return tuple(name for name, tier_ in self.pairs if tier_ is t)

    @property
    def tiers_present(self) -> tuple[Tier, ...]:
        """Tiers that hold at least one parameter, in canonical order."""
        return tuple(t for t in Tier if self.names(t))

    def to_dict(self) -> dict[str, str]:
        """JSON-friendly ``{name: tier}``."""
        return {name: tier.value for name, tier in self.pairs}

    def check_covers(self, parameter_names: Iterable[str]) -> None:
        """Refuse a map that leaves a parameter out or names one the model lacks.

        Parameters
        ----------
        parameter_names : iterable of str
            The model's parameter names (e.g. ``[n for n, _ in model.named_parameters()]``).

        Raises
        ------
        TierMapError
            Naming the missing and the unknown parameters.
        """
        given = list(parameter_names)
        dupes = sorted({n for n in given if given.count(n) > 1})
        if dupes:
            raise TierMapError(f"the model lists parameters more than once: {dupes}")
        missing = [n for n in given if n not in self._index]
        unknown = [n for n in self._index if n not in set(given)]
        if missing or unknown:
            parts = []
            if missing:
                parts.append(f"parameters without a tier: {missing}")
            if unknown:
                parts.append(f"names the model does not have: {unknown}")
            raise TierMapError("tier map does not match the model; " + "; ".join(parts))


def record_key(tier: str | Tier, name: str) -> str:
    """Key of parameter ``name`` of ``tier`` in an exchanged record: ``"tier/name"``."""
    return f"{Tier.parse(tier).value}/{name}"


def parse_record_key(key: str) -> tuple[Tier, str]:
    """Inverse of :func:`record_key`.

    Raises
    ------
    TierMapError
        If ``key`` has no ``"tier/"`` prefix or the prefix is not a tier.
    """
    tier, sep, name = key.partition("/")
    if not sep or not name:
        raise TierMapError(f"record key {key!r} is not of the form 'tier/name'")
    return Tier.parse(tier), name


@dataclass(frozen=True)
class TierLayout:
    """Fixed order and shapes of each tier's parameters, for flattening.

    Parameters
    ----------
    tier_map : TierMap
        Which tier each parameter is in.
    shapes : mapping of str to tuple of int
        Shape of every parameter named in ``tier_map``.
    """

    tier_map: TierMap
    shapes: Mapping[str, tuple[int, ...]]

    def __post_init__(self) -> None:
        self.tier_map.check_covers(self.shapes.keys())
        frozen = {n: tuple(int(d) for d in self.shapes[n]) for n in self.tier_map}
        object.__setattr__(self, "shapes", frozen)

    @classmethod
    def from_arrays(
        cls, tier_map: TierMap, arrays: Mapping[str, NDArray[np.generic]]
    ) -> TierLayout:
        """Layout whose shapes are those of ``arrays``."""
        return cls(tier_map, {n: tuple(np.shape(a)) for n, a in arrays.items()})

    def size(self, tier: str | Tier) -> int:
        """Number of scalars in ``tier``."""
        return sum(int(np.prod(self.shapes[n], dtype=np.int64)) for n in self.tier_map.names(tier))

    def flatten(
        self, tier: str | Tier, arrays: Mapping[str, NDArray[np.generic]]
    ) -> NDArray[np.float64]:
        """Concatenate the parameters of ``tier`` (map order, C order) into one vector.

        Raises
        ------
        TierMapError
            If a parameter is missing from ``arrays`` or has the wrong shape.
        """
        parts = []
        for name in self.tier_map.names(tier):
            if name not in arrays:
                raise TierMapError(f"parameter {name!r} of tier {Tier.parse(tier).value!r} missing")
            a = np.asarray(arrays[name], dtype=np.float64)
            if a.shape != self.shapes[name]:
                raise TierMapError(
                    f"parameter {name!r} has shape {a.shape}, expected {self.shapes[name]}"
                )
            parts.append(a.ravel())
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.float64)

    def unflatten(
        self, tier: str | Tier, vector: NDArray[np.floating], dtype: type[np.floating] = np.float32
    ) -> dict[str, NDArray[np.floating]]:
        """Split a tier vector back into named arrays of the layout's shapes."""
        vec = np.asarray(vector)
        if vec.shape != (self.size(tier),):
            raise TierMapError(
                f"tier {Tier.parse(tier).value!r} vector has shape {vec.shape}, "
                f"expected ({self.size(tier)},)"
            )
        out: dict[str, NDArray[np.floating]] = {}
        offset = 0
        for name in self.tier_map.names(tier):
            n = int(np.prod(self.shapes[name], dtype=np.int64))
            out[name] = vec[offset : offset + n].reshape(self.shapes[name]).astype(dtype)
            offset += n
        return out
