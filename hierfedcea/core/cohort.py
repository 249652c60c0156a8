"""The facility registry and the cold-start protocol (paper section IV-E).

The server learns who a facility is from its replies (``facility-id``, ``crop-family``,
``num-examples``, cumulative ``local-steps``) and keeps one :class:`FacilityRecord` per id.

Founders and newcomers
    A facility whose first reply arrives in server round 1 (or that is registered before the
    run as a founder, round 0) is a *founder*.  A facility first seen in a later round is a
    *newcomer*: it is assigned the cluster of its declared crop family (created if absent,
    see :func:`new_cluster_tier`), is sent the global tier plus that cluster's tier, and its
    updates count in aggregation only once its reported cumulative local steps (including the
    round's own steps) reach ``t_warm_steps`` ("after T_warm local training steps, k_new begins
    contributing").  Founders always count.

A facility whose declared crop family changes keeps its cluster (only refinement moves
facilities); the record stores the latest declared family.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.core.aggregation import weighted_mean
from hierfedcea.core.clustering import cluster_for_family, initial_assignment
from hierfedcea.errors import ConfigError

__all__ = ["FOUNDING_ROUND", "FacilityRecord", "Registry", "new_cluster_tier"]

#: Facilities first seen in a round <= this are founders, not newcomers.
FOUNDING_ROUND = 1


@dataclass(frozen=True)
class FacilityRecord:
    """What the server remembers about one facility.

    Attributes
    ----------
    facility_id, crop_family, cluster : str
        Identity, latest declared crop family and current cluster id.
    first_round, last_round : int
        Server rounds of the first and latest accepted reply (0 = registered before the run).
    local_steps : int
        Cumulative local training steps in the latest reply.
    num_examples : float
        Number of local examples in the latest reply (0 before the first reply).
    """

    facility_id: str
    crop_family: str
    cluster: str
    first_round: int
    last_round: int
    local_steps: int = 0
    num_examples: float = 0.0

    @property
    def newcomer(self) -> bool:
        """Whether the facility joined after the founding round."""
        return self.first_round > FOUNDING_ROUND

    def contributes(self, t_warm_steps: int) -> bool:
        """Whether its updates count: a founder, or a newcomer past its warm-up."""
        return not self.newcomer or self.local_steps >= t_warm_steps


@dataclass(frozen=True)
class Registry:
    """Immutable ``{facility_id: FacilityRecord}``; every change returns a new registry."""

    records: Mapping[str, FacilityRecord] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for fid, rec in self.records.items():
            if rec.facility_id != fid:
                raise ConfigError(f"registry key {fid!r} holds the record of {rec.facility_id!r}")
        object.__setattr__(self, "records", MappingProxyType(dict(self.records)))

    @classmethod
    def of_founders(cls, families: Mapping[str, str]) -> Registry:
        """Registry of facilities known before round 1, clustered by crop family."""
        clusters = initial_assignment(families)
        return cls({f: FacilityRecord(f, families[f], clusters[f], 0, 0) for f in families})

    def __contains__(self, facility_id: object) -> bool:
        return facility_id in self.records

    def __iter__(self) -> Iterator[str]:
        return iter(self.records)

    def __len__(self) -> int:
        return len(self.records)

    def __getitem__(self, facility_id: str) -> FacilityRecord:
        try:
            return self.records[facility_id]
        except KeyError:
            raise ConfigError(f"unknown facility {facility_id!r}") from None

    def assignment(self) -> dict[str, str]:
        """``{facility_id: cluster id}``."""
        return {f: r.cluster for f, r in self.records.items()}

    def cluster_sizes(self) -> dict[str, int]:
        """Number of facilities assigned to each cluster that has members."""
        return dict(Counter(r.cluster for r in self.records.values()))

    def observe(
        self,
        facility_id: str,
        crop_family: str,
        server_round: int,
        local_steps: int,
        num_examples: float,
    ) -> Registry:
        """Record an accepted reply; a new id gets the cluster of its crop family."""
        return self.observe_many(
            [(facility_id, crop_family, server_round, local_steps, num_examples)]
        )

    def observe_many(self, replies: Iterable[tuple[str, str, int, int, float]]) -> Registry:
        """Record several replies ``(facility_id, crop_family, round, local_steps, n)`` at once."""
        records = dict(self.records)
        for fid, family, rnd, steps, n in replies:
            old = records.get(fid)
            if old is None:
                records[fid] = FacilityRecord(
                    fid, family, cluster_for_family(family), rnd, rnd, steps, n
                )
            else:
                records[fid] = replace(
                    old, crop_family=family, last_round=rnd, local_steps=steps, num_examples=n
                )
        return Registry(records)

    def reassign(self, assignment: Mapping[str, str]) -> Registry:
        """Registry with the clusters of ``assignment`` (ids must be known)."""
        unknown = sorted(set(assignment) - set(self.records))
        if unknown:
            raise ConfigError(f"cannot reassign unknown facilities {unknown!r}")
        return Registry(
            {f: replace(r, cluster=assignment.get(f, r.cluster)) for f, r in self.records.items()}
        )

    def to_list(self) -> list[dict[str, Any]]:
        """JSON-friendly list of the records (insertion order)."""
        return [asdict(r) for r in self.records.values()]

    @classmethod
    def from_list(cls, rows: list[dict[str, Any]]) -> Registry:
        """Inverse of :meth:`to_list`."""
        return cls({row["facility_id"]: FacilityRecord(**row) for row in rows})


def new_cluster_tier(
    cluster_tiers: Mapping[str, Mapping[str, NDArray[np.floating]]],
    cluster_sizes: Mapping[str, int],
    initial: Mapping[str, NDArray[np.floating]],
    method: str,
) -> dict[str, NDArray[np.floating]]:
    """Starting model of a cluster created for a newcomer's unknown crop family.

    Parameters
    ----------
    cluster_tiers : mapping
        ``{cluster id: {parameter name: array}}`` of the existing clusters.
    cluster_sizes : mapping
        ``{cluster id: number of members}``.
    initial : mapping
        The round-0 cluster tier ``{parameter name: array}``.
    method : {"fleet-mean", "initial"}
        ``"fleet-mean"``: mean of the existing cluster models weighted by their member counts
        (the fleet's tier-2 knowledge, like a FedAvg model of tier 2); falls back to
        ``initial`` while no cluster has members.  ``"initial"``: a copy of ``initial``.

    Returns
    -------
    dict of str to ndarray
        Fresh arrays of the dtypes of ``initial``.
    """
    if method not in ("fleet-mean", "initial"):
        raise ConfigError(f"new-cluster init must be 'fleet-mean' or 'initial'. Found {method!r}")
    weights = {c: cluster_sizes.get(c, 0) for c in cluster_tiers}
    total = sum(weights.values())
    if method == "initial" or total == 0:
        return {name: np.array(a, copy=True) for name, a in initial.items()}
    members = [c for c, w in weights.items() if w > 0]
    w = [weights[c] for c in members]
    return {
        name: weighted_mean(np.stack([np.ravel(cluster_tiers[c][name]) for c in members]), w)
        .reshape(np.shape(a))
        .astype(a.dtype)
        for name, a in initial.items()
    }
