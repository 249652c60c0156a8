"""ClientApp of the example: a site that trains SiteNet and speaks HierFedCEA's protocol."""

from __future__ import annotations

import torch
from flwr.app import ConfigRecord, Context, Message, RecordDict
from flwr.clientapp import ClientApp

from dropin_example.task import TIER_MAP, SiteNet, site_data, train_steps
from hierfedcea.clients.protocol import (
    facility_record,
    received_parameters,
    reply_content,
    shared_record,
)
from hierfedcea.strategies.records import arrays_to_record, record_to_arrays
from hierfedcea.tiers import Tier

app = ClientApp()


def _site(context: Context) -> int:
    return int(context.node_config["partition-id"])


@app.query()
def query(msg: Message, context: Context) -> Message:
    """Say who this site is, so the server can give it its group's head."""
    _, _, group = site_data(_site(context))
    return Message(
        RecordDict({"facility": facility_record(f"site-{_site(context)}", group)}), reply_to=msg
    )


@app.train()
def train(msg: Message, context: Context) -> Message:
    """Load shared tiers + own local tier, train, reply with the shared tiers only."""
    site = _site(context)
    x, y, group = site_data(site)
    model = SiteNet()
    if "local" in context.state:  # the site's own offset, kept across rounds
        model.load_state_dict(
            {k: torch.as_tensor(v) for k, v in record_to_arrays(context.state["local"]).items()},
            strict=False,
        )
    received = received_parameters(msg.content["arrays"])
    model.load_state_dict({k: torch.as_tensor(v) for k, v in received.items()}, strict=False)
    steps, lr = int(context.run_config["local-steps"]), float(context.run_config["lr"])
    loss = train_steps(model, x, y, steps, lr)
    arrays = {n: p.detach().numpy() for n, p in model.named_parameters()}
    context.state["local"] = arrays_to_record({n: arrays[n] for n in TIER_MAP.names(Tier.LOCAL)})
    done = int(context.state["steps"]["n"]) + steps if "steps" in context.state else steps
    context.state["steps"] = ConfigRecord({"n": done})
    content = reply_content(
        shared_record(arrays, TIER_MAP),
        {"num-examples": len(x), "local-steps": done, "loss": loss},
        facility_id=f"site-{site}",
        crop_family=group,
    )
    return Message(content, reply_to=msg)
