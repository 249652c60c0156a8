"""Flower Message-API strategies: HierFedCEA and the baselines that Flower does not ship.

``HierFedCEA`` works with any torch model and tier map (see ``docs/dropin.md``). The
CEA-specific pieces — the physics trust reference and the method registry — are imported
lazily so that using the strategy in another project does not load the simulator.
"""

from __future__ import annotations

from typing import Any

from hierfedcea.strategies.hierfedcea import HierFedCEA, ReferenceFn
from hierfedcea.strategies.local import LocalOnly
from hierfedcea.strategies.scaffold import Scaffold, scaffold_update

__all__ = [
    "HierFedCEA",
    "LocalOnly",
    "PhysicsReference",
    "ReferenceFn",
    "Scaffold",
    "build_strategy",
    "scaffold_update",
]


def __getattr__(name: str) -> Any:
    if name == "PhysicsReference":
        from hierfedcea.strategies.reference import PhysicsReference

        return PhysicsReference
    if name == "build_strategy":
        from hierfedcea.strategies.registry import build_strategy

        return build_strategy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
