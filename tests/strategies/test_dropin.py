"""HierFedCEA as a drop-in: another project's model, tier map, ClientApp and trust reference."""

from __future__ import annotations

import numpy as np
import torch
from dropin_example.client_app import app as client_app  # examples/dropin (pytest pythonpath)
from dropin_example.server_app import make_reference
from dropin_example.task import TIER_MAP, SiteNet, site_data
from flwr.app import ArrayRecord, Message

from hierfedcea.core import HierFedCEAParams
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.strategies import HierFedCEA
from hierfedcea.strategies.records import record_to_arrays

RUN_CONFIG = {"num-server-rounds": 6, "local-steps": 10, "lr": 0.05}


def _mse(model: SiteNet, site: int) -> float:
    x, y, _ = site_data(site)
    return float(((model(x) - y) ** 2).mean().detach())


def test_another_projects_model_trains_under_hierfedcea_without_sending_its_local_tier():
    replies: list[Message] = []
    grid = InProcessGrid(
        client_app, 6, run_config=RUN_CONFIG, tamper=lambda n, r: replies.append(r) or r
    )
    strategy = HierFedCEA(
        TIER_MAP,
        reference=make_reference(10, 0.05),
        params=HierFedCEAParams(refine=False, proximal_mu=0.0),
        min_available_nodes=6,
        fraction_evaluate=0.0,
    )
    initial = ArrayRecord(SiteNet().state_dict())
    result = strategy.start(grid, initial_arrays=initial, num_rounds=6)
    assert result.train_metrics_clientapp[6]["accepted"] == 6
    for reply in replies:
        assert not any("site_bias" in k for k in reply.content["arrays"])
    # two groups -> two cluster heads; the global body is shared
    final = record_to_arrays(result.arrays)
    heads = {k.split("/")[0] for k in final if k.startswith("cluster:")}
    assert heads == {"cluster:north", "cluster:south"}
    # training helped: each site's own model (global + its head + its local offset) fits
    # its data better than the initial model
    for node, ctx in grid.contexts.items():
        site = node - 1
        group = site_data(site)[2]
        model = SiteNet()
        state = {k.split("/", 1)[1]: v for k, v in final.items() if k.startswith("global/")}
        state.update(
            {k.split("/", 1)[1]: v for k, v in final.items() if k.startswith(f"cluster:{group}/")}
        )
        state.update(record_to_arrays(ctx.state["local"]))
        model.load_state_dict({k: torch.tensor(np.array(v)) for k, v in state.items()})
        assert _mse(model, site) < _mse(SiteNet(), site)
