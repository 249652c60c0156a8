"""What each method is, in one table both the server and the facilities read.

A method (``strategy=`` in the configs) fixes three things: which tier map splits the
model (what is shared and with whom), what a facility does locally each round, and whether
the proximal term is on. The server-side aggregation for each name is built in
:mod:`hierfedcea.strategies`; this module is pure data (no flwr, no torch).

===============  ==========  ==========  =====  ==========================================
method           tier map    client      prox   source
===============  ==========  ==========  =====  ==========================================
hierfedcea       paper*      tiered      yes    this paper (Algorithm 1)
fedavg           flat        tiered      no     McMahan et al. 2017 (Flower ``FedAvg``)
fedprox          flat        tiered      yes    Li et al. 2020 (Flower ``FedProx``)
scaffold         flat        scaffold    no     Karimireddy et al. 2020
perfedavg        flat        perfedavg   no     Fallah et al. 2020
fedper           fedper      tiered      no     Arivazhagan et al. 2019
local            local       tiered      no     Local-Only: nothing is shared
krum             flat        tiered      no     Blanchard et al. 2017 (Flower ``Krum``)
fedmedian        flat        tiered      no     Yin et al. 2018 (Flower ``FedMedian``)
fedtrimmedavg    flat        tiered      no     Yin et al. 2018 (Flower ``FedTrimmedAvg``)
===============  ==========  ==========  =====  ==========================================

``*`` HierFedCEA's map is ``aggregation.tier-map`` (default ``paper``; ``flat`` is the
"flat tiers" ablation).
"""

from __future__ import annotations

from dataclasses import dataclass

from hierfedcea.config import RunConfig
from hierfedcea.errors import ConfigError
from hierfedcea.model import PAPER_TIER_MAP
from hierfedcea.tiers import Tier, TierMap

__all__ = ["METHODS", "MethodSpec", "method_spec", "prox_mu_for", "tier_map_for", "tier_map_named"]

_NAMES = tuple(PAPER_TIER_MAP)
_OUTPUT_LAYER = ("out_pi.weight", "out_pi.bias", "out_d.weight", "out_d.bias")

_TIER_MAPS: dict[str, TierMap] = {
    "paper": PAPER_TIER_MAP,
    "flat": TierMap.uniform(_NAMES, Tier.GLOBAL),
    "fedper": TierMap.from_pairs(
        (n, Tier.LOCAL if n in _OUTPUT_LAYER else Tier.GLOBAL) for n in _NAMES
    ),
    "local": TierMap.uniform(_NAMES, Tier.LOCAL),
}


@dataclass(frozen=True)
class MethodSpec:
    """One row of the method table.

    Parameters
    ----------
    name : str
        Method name.
    tier_map : str
        Key of the tier map (``paper``, ``flat``, ``fedper``, ``local``); ``None`` for
        HierFedCEA means "from ``aggregation.tier-map``".
    client : str
        Local algorithm a facility runs: ``tiered``, ``scaffold`` or ``perfedavg``.
    prox : bool
        Whether the proximal term (``training.prox-mu``) is on.
    """

    name: str
    tier_map: str | None
    client: str
    prox: bool


METHODS: dict[str, MethodSpec] = {
    m.name: m
    for m in (
        MethodSpec("hierfedcea", None, "tiered", True),
        MethodSpec("fedavg", "flat", "tiered", False),
        MethodSpec("fedprox", "flat", "tiered", True),
        MethodSpec("scaffold", "flat", "scaffold", False),
        MethodSpec("perfedavg", "flat", "perfedavg", False),
        MethodSpec("fedper", "fedper", "tiered", False),
        MethodSpec("local", "local", "tiered", False),
        MethodSpec("krum", "flat", "tiered", False),
        MethodSpec("fedmedian", "flat", "tiered", False),
        MethodSpec("fedtrimmedavg", "flat", "tiered", False),
    )
}


def method_spec(name: str) -> MethodSpec:
    """The row of method ``name``."""
    try:
        return METHODS[name]
    except KeyError:
        raise ConfigError(f"unknown federated method {name!r}; known: {sorted(METHODS)}") from None


def tier_map_named(key: str) -> TierMap:
    """The PID-MLP tier map called ``key``."""
    try:
        return _TIER_MAPS[key]
    except KeyError:
        raise ConfigError(f"unknown tier map {key!r}; known: {sorted(_TIER_MAPS)}") from None


def tier_map_for(cfg: RunConfig) -> TierMap:
    """The tier map a run's method uses."""
    spec = method_spec(cfg.strategy.name)
    return tier_map_named(spec.tier_map or cfg.strategy.tier_map)


def prox_mu_for(cfg: RunConfig) -> float:
    """The proximal weight a run's facilities use (0 when the method has no proximal term)."""
    return cfg.training.prox_mu if method_spec(cfg.strategy.name).prox else 0.0
