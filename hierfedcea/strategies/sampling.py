"""Which nodes a round uses: a seeded sample, the same for the same seed and round.

Flower's :func:`~flwr.serverapp.strategy.strategy_utils.sample_nodes` draws from Python's
global, unseeded ``random`` module, so a strategy that samples fewer than all nodes with it
is not reproducible (and every other user of ``random`` shifts its draws). Here Flower's
function only waits for enough nodes to connect; the sample itself comes from a
``numpy.random.Generator`` seeded with ``(seed, server_round, purpose)``: reproducible per
seed, independent across rounds and purposes, and the same after a resume from a checkpoint
(no generator state to save).
"""

from __future__ import annotations

import numpy as np
from flwr.serverapp import Grid
from flwr.serverapp.strategy.strategy_utils import sample_nodes

from hierfedcea.errors import ConfigError

__all__ = ["PURPOSE_EVALUATE", "PURPOSE_TRAIN", "sample_node_ids"]

#: Seed purposes of the two kinds of sample (a train and an evaluate sample of one round
#: are drawn independently).
PURPOSE_TRAIN, PURPOSE_EVALUATE = 1, 2


def sample_node_ids(
    grid: Grid,
    *,
    size: int,
    min_available_nodes: int,
    seed: int,
    server_round: int,
    purpose: int,
) -> list[int]:
    """``size`` distinct connected node ids, sorted; waits for ``min_available_nodes`` first.

    Parameters
    ----------
    grid : Grid
        The ServerApp's grid.
    size : int
        How many nodes to sample (at most the number connected).
    min_available_nodes : int
        Wait until at least this many nodes (and at least ``size``) are connected.
    seed : int
        The run's seed.
    server_round : int
        The round the sample is for.
    purpose : int
        :data:`PURPOSE_TRAIN` or :data:`PURPOSE_EVALUATE`.

    Raises
    ------
    ConfigError
        If ``size`` or ``seed`` is negative.
    """
    if size < 0:
        raise ConfigError(f"sample size must be >= 0. Found {size!r}")
    if seed < 0:
        raise ConfigError(f"seed must be >= 0. Found {seed!r}")
    # sample size 0: Flower's function only waits and lists the nodes (draws nothing)
    _, connected = sample_nodes(grid, max(min_available_nodes, size), 0)
    nodes = sorted(connected)
    rng = np.random.default_rng([seed, max(server_round, 0), purpose])
    chosen = rng.choice(len(nodes), size=min(size, len(nodes)), replace=False)
    return sorted(nodes[int(i)] for i in chosen)
