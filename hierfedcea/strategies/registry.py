"""Build the server-side strategy of each method from a :class:`~hierfedcea.config.RunConfig`.

One builder per method in a registry (no if-chains on names). Flower's own strategies are
used where they exist (FedAvg, FedProx, Krum, FedMedian, FedTrimmedAvg); FedPer and
Per-FedAvg aggregate with Flower's FedAvg too — they differ on the facility side (what is
kept local, how the model is adapted), see :mod:`hierfedcea.methods`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from flwr.app import ArrayRecord
from flwr.serverapp.strategy import FedAvg, FedMedian, FedProx, FedTrimmedAvg, Krum, Strategy

from hierfedcea.clients.protocol import shared_record
from hierfedcea.config import RunConfig
from hierfedcea.errors import ConfigError
from hierfedcea.methods import tier_map_for
from hierfedcea.model import PIDMLP, state_arrays
from hierfedcea.strategies.hierfedcea import HierFedCEA
from hierfedcea.strategies.local import LocalOnly
from hierfedcea.strategies.records import arrays_to_record
from hierfedcea.strategies.reference import PhysicsReference
from hierfedcea.strategies.scaffold import Scaffold

__all__ = ["STRATEGY_BUILDERS", "build_strategy", "initial_model"]

Builder = Callable[[RunConfig, int], Strategy]


#: Nodes a strategy waits for before sampling. The engine gives strategies the round's
#: connected nodes after its own, bounded wait for missing ones (``engine.node-wait``;
#: :class:`hierfedcea.exchange.Fleet`): a strategy that waited for the whole federation
#: itself, as Flower's ``sample_nodes`` does, would wait forever for a lost SuperNode.
MIN_NODES = 1


def _flower(cls: type[FedAvg], num_nodes: int, **extra: Any) -> Strategy:
    """One of Flower's FedAvg-family strategies: every node trains and evaluates each round."""
    return cls(
        fraction_train=1.0,
        fraction_evaluate=1.0,
        min_train_nodes=MIN_NODES,
        min_evaluate_nodes=MIN_NODES,
        min_available_nodes=MIN_NODES,
        **extra,
    )


def _hierfedcea(cfg: RunConfig, num_nodes: int) -> Strategy:
    params = cfg.strategy.hierfedcea_params(cfg.training.prox_mu, cfg.bounds)
    reference = PhysicsReference.from_config(cfg, tier_map_for(cfg)) if params.trust else None
    return HierFedCEA(
        tier_map_for(cfg),
        reference=reference,
        params=params,
        min_available_nodes=MIN_NODES,
        seed=cfg.seed,
    )


STRATEGY_BUILDERS: dict[str, Builder] = {
    "hierfedcea": _hierfedcea,
    "fedavg": lambda cfg, n: _flower(FedAvg, n),
    "fedprox": lambda cfg, n: _flower(FedProx, n, proximal_mu=cfg.training.prox_mu),
    "fedper": lambda cfg, n: _flower(FedAvg, n),
    "perfedavg": lambda cfg, n: _flower(FedAvg, n),
    "scaffold": lambda cfg, n: Scaffold(min_available_nodes=MIN_NODES, seed=cfg.seed),
    "local": lambda cfg, n: LocalOnly(min_available_nodes=MIN_NODES),
    "krum": lambda cfg, n: _flower(Krum, n, num_malicious_nodes=cfg.strategy.krum_byzantine),
    "fedmedian": lambda cfg, n: _flower(FedMedian, n),
    "fedtrimmedavg": lambda cfg, n: _flower(FedTrimmedAvg, n, beta=cfg.strategy.trim_beta),
}


def initial_model(cfg: RunConfig) -> PIDMLP:
    """The round-0 model of a run: seeded by the run's seed, identical for every method."""
    return PIDMLP(torch.Generator().manual_seed(cfg.seed))


def build_strategy(cfg: RunConfig, num_nodes: int) -> tuple[Strategy, ArrayRecord]:
    """The strategy of ``cfg.strategy.name`` and its initial arrays (shared tiers only)."""
    try:
        builder = STRATEGY_BUILDERS[cfg.strategy.name]
    except KeyError:
        raise ConfigError(
            f"{cfg.strategy.name!r} is not a federated strategy; known: {sorted(STRATEGY_BUILDERS)}"
        ) from None
    arrays = state_arrays(initial_model(cfg))
    strategy = builder(cfg, num_nodes)
    if isinstance(strategy, HierFedCEA):
        # it keeps the tiers itself and needs every parameter's shape (the local tier's too);
        # it never sends this record as such
        return strategy, arrays_to_record(arrays)
    return strategy, shared_record(arrays, tier_map_for(cfg))
