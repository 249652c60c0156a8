"""ServerApp of the example: HierFedCEA with the example's tier map and its own trust reference."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from flwr.app import ArrayRecord, Context
from flwr.serverapp import Grid, ServerApp

from dropin_example.task import TIER_MAP, SiteNet, site_data, train_steps
from hierfedcea.core import HierFedCEAParams
from hierfedcea.strategies import HierFedCEA, ReferenceFn
from hierfedcea.tiers import Tier

app = ServerApp()


def make_reference(steps: int, lr: float) -> ReferenceFn:
    """g_ref: the server's own global-tier update on a small public set (FLTrust)."""
    x_pub, y_pub, _ = site_data(site=10_000, n=128)
    names = TIER_MAP.names(Tier.GLOBAL)

    def reference(
        global_tier: Mapping[str, np.ndarray],
        cluster_tiers: Mapping[str, Mapping[str, np.ndarray]],
        server_round: int,
    ) -> np.ndarray:
        model = SiteNet()
        state = {k: torch.tensor(np.array(v)) for k, v in global_tier.items()}
        if cluster_tiers:  # pair the global tier with the mean cluster head
            for name in TIER_MAP.names(Tier.CLUSTER):
                state[name] = torch.as_tensor(
                    np.mean([np.asarray(t[name]) for t in cluster_tiers.values()], axis=0)
                )
        model.load_state_dict(state, strict=False)
        before = np.concatenate([np.asarray(global_tier[n]).ravel() for n in names])
        train_steps(model, x_pub, y_pub, steps, lr)
        after = np.concatenate(
            [dict(model.named_parameters())[n].detach().numpy().ravel() for n in names]
        )
        return after - before

    return reference


@app.main()
def main(grid: Grid, context: Context) -> None:
    """Run HierFedCEA with the example's model."""
    rounds = int(context.run_config["num-server-rounds"])
    steps, lr = int(context.run_config["local-steps"]), float(context.run_config["lr"])
    strategy = HierFedCEA(
        TIER_MAP,
        reference=make_reference(steps, lr),
        params=HierFedCEAParams(refine=False, proximal_mu=0.0),
        min_available_nodes=len(list(grid.get_node_ids())),
        fraction_evaluate=0.0,
    )
    strategy.start(grid, initial_arrays=ArrayRecord(SiteNet().state_dict()), num_rounds=rounds)
