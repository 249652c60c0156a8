"""The whole server-side state of HierFedCEA, immutable, with a lossless save / load.

:class:`StrategyState` holds everything the server step needs: the round counter, the tier
layout, the global tier, one tier-2 model per cluster (emptied clusters keep theirs), the
round-0 cluster tier, the facility registry (clusters, first rounds, local steps) and a short
history (per round: what happened to tier 1 and which facilities moved).  The server step is a
pure function of this state and the round's replies, so restoring a saved state and carrying
on gives bit-identical results to never stopping.

Arrays keep the dtype they were given (the dtype sent to facilities, so deltas are computed
against exactly what was sent); they are stored read-only.

On disk a state is one ``.npz`` file: the arrays plus a ``__meta__`` entry holding the JSON
metadata (numbers in JSON are written with Python's shortest round-trip repr, so floats come
back exactly).  :meth:`StrategyState.save` writes a temporary file in the same directory,
fsyncs it and renames it over the target with :func:`os.replace`, so a crash never leaves a
half-written state behind.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from contextlib import suppress
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.core.clustering import Move, SimilarityMemory
from hierfedcea.core.cohort import Registry
from hierfedcea.errors import ConfigError
from hierfedcea.tiers import Tier, TierLayout, TierMap

__all__ = ["STATE_FORMAT", "STATE_VERSION", "ArrayMap", "HistoryEntry", "StrategyState"]

STATE_FORMAT = "hierfedcea.core.state"
STATE_VERSION = 1

#: ``{parameter name: array}`` of one tier.
ArrayMap = Mapping[str, NDArray[np.floating]]


@dataclass(frozen=True)
class HistoryEntry:
    """What a round did to the shared structure: tier-1 outcome and cluster moves."""

    round: int
    global_update: str
    moves: tuple[Move, ...] = ()


def _frozen_tier(what: str, layout: TierLayout, tier: Tier, arrays: ArrayMap) -> ArrayMap:
    """Check ``arrays`` is exactly ``tier`` of ``layout`` (finite floats); read-only copies."""
    names = layout.tier_map.names(tier)
    if set(arrays) != set(names):
        raise ConfigError(f"{what} must hold exactly {list(names)}. Found {sorted(arrays)!r}")
    out: dict[str, NDArray[np.floating]] = {}
    for name in names:
        a = arrays[name]
        if not isinstance(a, np.ndarray) or not np.issubdtype(a.dtype, np.floating):
            raise ConfigError(f"{what}[{name!r}] must be a floating numpy array. Found {a!r}")
        if a.shape != layout.shapes[name]:
            raise ConfigError(
                f"{what}[{name!r}] has shape {a.shape}, expected {layout.shapes[name]}"
            )
        if not np.isfinite(a).all():
            raise ConfigError(f"{what}[{name!r}] must be finite")
        if a.flags.writeable or a.base is not None:
            a = np.array(a, copy=True)
            a.flags.writeable = False
        out[name] = a
    return MappingProxyType(out)


@dataclass(frozen=True, eq=False)  # holds arrays: compare fields explicitly
class StrategyState:
    """Immutable server state of HierFedCEA (see the module docstring).

    Attributes
    ----------
    layout : TierLayout
        Tier map and parameter shapes.
    round : int
        Number of aggregated server rounds (0 before the first).
    global_tier : mapping of str to ndarray
        Tier-1 parameters.
    initial_cluster_tier : mapping of str to ndarray
        The round-0 tier-2 parameters (start of every cluster created from them).
    cluster_tiers : mapping of str to mapping of str to ndarray
        ``{cluster id: tier-2 parameters}``; never loses a cluster.
    registry : Registry
        Every facility seen, with its cluster.
    history : tuple of HistoryEntry
        One entry per aggregated round.
    similarity : SimilarityMemory
        Similarities since the last refinement (the smoothed refinement rule; empty else).
    """

    layout: TierLayout
    round: int
    global_tier: ArrayMap
    initial_cluster_tier: ArrayMap
    cluster_tiers: Mapping[str, ArrayMap]
    registry: Registry = field(default_factory=Registry)
    history: tuple[HistoryEntry, ...] = ()
    similarity: SimilarityMemory = field(default_factory=SimilarityMemory)

    def __post_init__(self) -> None:
        if isinstance(self.round, bool) or not isinstance(self.round, int) or self.round < 0:
            raise ConfigError(f"round must be an integer >= 0. Found {self.round!r}")
        lay = self.layout
        set_ = object.__setattr__
        set_(self, "global_tier", _frozen_tier("global_tier", lay, Tier.GLOBAL, self.global_tier))
        set_(
            self,
            "initial_cluster_tier",
            _frozen_tier("initial_cluster_tier", lay, Tier.CLUSTER, self.initial_cluster_tier),
        )
        clusters = {
            c: _frozen_tier(f"cluster_tiers[{c!r}]", lay, Tier.CLUSTER, arrays)
            for c, arrays in self.cluster_tiers.items()
        }
        set_(self, "cluster_tiers", MappingProxyType(clusters))
        orphans = sorted({r.cluster for r in self.registry.records.values()} - set(clusters))
        if orphans:
            raise ConfigError(f"facilities are assigned to clusters without a model: {orphans!r}")
        set_(self, "history", tuple(self.history))

    # ------------------------------------------------------------------ construction
    @classmethod
    def initial(
        cls,
        tier_map: TierMap | Mapping[str, str],
        arrays: Mapping[str, NDArray[np.floating]],
        founders: Mapping[str, str] | None = None,
    ) -> StrategyState:
        """State before round 1.

        Parameters
        ----------
        tier_map : TierMap or mapping of str to str
            ``{parameter name: "global" | "cluster" | "local"}``; an unknown tier name, a
            parameter without a tier or a name the model lacks raises ``TierMapError``.
        arrays : mapping of str to ndarray
            Initial value of *every* parameter of the model (the local tier gives only its
            shape; it is never stored).
        founders : mapping of str to str, optional
            ``{facility_id: crop family}`` known before the run; they start in their family's
            cluster.  Facilities first seen in round 1 are founders too.
        """
        tmap = tier_map if isinstance(tier_map, TierMap) else TierMap.from_dict(tier_map)
        layout = TierLayout.from_arrays(tmap, arrays)
        glob = {n: np.asarray(arrays[n]) for n in tmap.names(Tier.GLOBAL)}
        init = {n: np.asarray(arrays[n]) for n in tmap.names(Tier.CLUSTER)}
        registry = Registry.of_founders(founders or {})
        clusters = {c: init for c in registry.cluster_sizes()}
        return cls(layout, 0, glob, init, clusters, registry)

    # ------------------------------------------------------------------ round trips
    def to_dict(self) -> dict[str, Any]:
        """Plain data (str, int, float, list, dict, writable ndarray copies)."""

        def copy(arrays: ArrayMap) -> dict[str, NDArray[np.floating]]:
            return {n: np.array(a, copy=True) for n, a in arrays.items()}

        return {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "round": self.round,
            "tier_map": self.layout.tier_map.to_dict(),
            "shapes": {n: list(s) for n, s in self.layout.shapes.items()},
            "global_tier": copy(self.global_tier),
            "initial_cluster_tier": copy(self.initial_cluster_tier),
            "cluster_tiers": {c: copy(a) for c, a in self.cluster_tiers.items()},
            "registry": self.registry.to_list(),
            "history": [
                {
                    "round": h.round,
                    "global_update": h.global_update,
                    "moves": [asdict(m) for m in h.moves],
                }
                for h in self.history
            ],
            "similarity": self.similarity.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> StrategyState:
        """Inverse of :meth:`to_dict`."""
        if data.get("format") != STATE_FORMAT or data.get("version") != STATE_VERSION:
            raise ConfigError(
                f"not a {STATE_FORMAT} v{STATE_VERSION} state. Found format "
                f"{data.get('format')!r} version {data.get('version')!r}"
            )
        layout = TierLayout(
            TierMap.from_dict(data["tier_map"]),
            {n: tuple(s) for n, s in data["shapes"].items()},
        )
        history = tuple(
            HistoryEntry(h["round"], h["global_update"], tuple(Move(**m) for m in h["moves"]))
            for h in data["history"]
        )
        return cls(
            layout,
            data["round"],
            data["global_tier"],
            data["initial_cluster_tier"],
            data["cluster_tiers"],
            Registry.from_list(data["registry"]),
            history,
            SimilarityMemory.from_dict(data.get("similarity") or {}),
        )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the state to ``path`` (one ``.npz``) atomically; return the path."""
        target = Path(path)
        data = self.to_dict()
        arrays: dict[str, Any] = {}  # Any: np.savez's stub types **kwds like allow_pickle

        def pack(prefix: str, tier: dict[str, NDArray[np.floating]]) -> list[str]:
            for i, a in enumerate(tier.values()):
                arrays[f"{prefix}{i}"] = a
            return list(tier)

        data["global_tier"] = pack("g", data["global_tier"])
        data["initial_cluster_tier"] = pack("i", data["initial_cluster_tier"])
        data["cluster_tiers"] = [
            [c, pack(f"c{j}_", t)] for j, (c, t) in enumerate(data["cluster_tiers"].items())
        ]
        meta = json.dumps(data).encode("utf-8")
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, __meta__=np.frombuffer(meta, dtype=np.uint8), **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except BaseException:
            with suppress(FileNotFoundError):
                os.unlink(tmp)
            raise
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> StrategyState:
        """Read a state written by :meth:`save`."""
        with np.load(Path(path), allow_pickle=False) as z:
            data = json.loads(z["__meta__"].tobytes().decode("utf-8"))

            def unpack(prefix: str, names: list[str]) -> dict[str, NDArray[np.floating]]:
                return {name: z[f"{prefix}{i}"] for i, name in enumerate(names)}

            data["global_tier"] = unpack("g", data["global_tier"])
            data["initial_cluster_tier"] = unpack("i", data["initial_cluster_tier"])
            data["cluster_tiers"] = {
                c: unpack(f"c{j}_", names) for j, (c, names) in enumerate(data["cluster_tiers"])
            }
        return cls.from_dict(data)
