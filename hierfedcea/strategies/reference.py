"""The default trust reference g_ref: the server's own update on a physics-derived set.

FLTrust (Cao et al., NDSS 2021) scores each client update by its cosine with the update
the server computes on a small *root* dataset it trusts. Here the root set is generated
by the simulator's first-principles model (:func:`hierfedcea.sim.reference_dataset`: a
nominal reference facility's operating points, labelled with oracle gains) — no facility's
data. Each round the server assembles the current global tier with the coordinate-wise
median of the cluster models (local tier 0, as for a newcomer), runs the same E local steps
the facilities run (lr, batch; no proximal term, no DP: the set is public physics), and
returns the global tier's update direction (new - old), which is what trust scores compare
facility updates with.

The median, not the mean: one cluster whose model was poisoned (a cluster of one faulty
facility, say) cannot move it while most clusters are sound, so it cannot turn the
reference into NaN or 0.  Should the reference still come out unusable, the core keeps
tier 1 for that round (``no-reference``) and the run goes on.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from numpy.typing import NDArray

from hierfedcea.config import RunConfig
from hierfedcea.model import PIDMLP
from hierfedcea.sim import reference_dataset
from hierfedcea.sim.features import scale_features, scale_gains
from hierfedcea.tiers import Tier, TierLayout, TierMap
from hierfedcea.training import LocalTrainer

__all__ = ["PhysicsReference"]

Arrays = Mapping[str, NDArray[np.floating]]


class PhysicsReference:
    """Callable ``(global_tier, cluster_tiers, server_round) -> g_ref`` (global-tier vector).

    Parameters
    ----------
    tier_map : TierMap
        The tier map of the PID MLP in use.
    X, Y : ndarray
        The reference set: scaled features (n, 7) and scaled oracle gains (n, 3).
    steps, batch_size : int
        Local steps and batch size of the reference round (as the facilities').
    lr : float
        Learning rate.
    seed : int
        Seed of the reference round's batch sampling (one stream per round).
    """

    def __init__(
        self,
        tier_map: TierMap,
        X: NDArray[np.floating],
        Y: NDArray[np.floating],
        *,
        steps: int = 5,
        batch_size: int = 64,
        lr: float = 0.01,
        seed: int = 0,
    ) -> None:
        self.tier_map = tier_map
        self.model = PIDMLP()
        self.trainer = LocalTrainer(
            self.model, tier_map, privacy=None, batch_size=batch_size, lr=lr, prox_mu=0.0
        )
        self.X = torch.as_tensor(np.asarray(X, dtype=np.float32))
        self.Y = torch.as_tensor(np.asarray(Y, dtype=np.float32))
        self.steps = steps
        self.seed = seed
        shapes = {n: tuple(p.shape) for n, p in self.model.named_parameters()}
        self.layout = TierLayout(tier_map, shapes)

    @classmethod
    def from_config(
        cls, cfg: RunConfig, tier_map: TierMap, num_samples: int = 512
    ) -> PhysicsReference:
        """The reference of a run: the simulator's reference set, the run's local settings."""
        X, Y = reference_dataset(
            num_samples=num_samples,
            seed=cfg.seed,
            labels=cfg.testbed.labels,
            features=cfg.testbed.features,
        )
        return cls(
            tier_map,
            scale_features(X, cfg.testbed.features),
            scale_gains(Y),
            steps=cfg.training.local_steps,
            batch_size=cfg.training.batch_size,
            lr=cfg.training.lr,
            seed=cfg.seed,
        )

    def __call__(
        self, global_tier: Arrays, cluster_tiers: Mapping[str, Arrays], server_round: int
    ) -> NDArray[np.float64]:
        """The server's global-tier update direction for ``server_round``."""
        full: dict[str, NDArray[np.floating]] = {
            n: np.zeros(s, dtype=np.float32) for n, s in self.layout.shapes.items()
        }
        full.update({n: np.asarray(a) for n, a in global_tier.items()})
        cluster_names = self.tier_map.names(Tier.CLUSTER)
        if cluster_names and cluster_tiers:
            for name in cluster_names:
                full[name] = np.median(
                    [np.asarray(t[name], dtype=np.float64) for t in cluster_tiers.values()], axis=0
                ).astype(np.float32)
        self.trainer.load(full)
        before = self.layout.flatten(Tier.GLOBAL, full)
        generator = torch.Generator().manual_seed(int(self.seed) * 1_000_003 + int(server_round))
        self.trainer.train(
            self.X, self.Y, steps=self.steps, generator=generator, account_spend=False
        )
        after = self.layout.flatten(
            Tier.GLOBAL, {n: p.detach().numpy() for n, p in self.model.named_parameters()}
        )
        with np.errstate(invalid="ignore", over="ignore"):
            return after - before
