"""The facility side of the HierFedCEA message protocol, for any ClientApp.

A ClientApp that works with :class:`hierfedcea.strategies.HierFedCEA` (or with the other
strategies of this package) needs four moves, each one function here:

* :func:`received_parameters` — the parameters in a server message, by parameter name;
* :func:`shared_record` — the reply's ArrayRecord: the shared tiers only, never the local tier;
* :func:`facility_record` — the ``"facility"`` ConfigRecord naming the facility and crop family;
* :func:`reply_content` — the whole reply RecordDict (arrays, metrics, facility).

Example (a project's own ClientApp)::

    @app.train()
    def train(msg, context):
        params = received_parameters(msg.content["arrays"])
        model.load_state_dict({**local_state(context), **params}, strict=False)
        ...  # train
        content = reply_content(
            shared_record(model_arrays(model), tier_map),
            {"num-examples": n, "local-steps": steps},
            facility_id="site-12", crop_family="leafy greens",
        )
        return Message(content, reply_to=msg)

    @app.query()
    def query(msg, context):
        return Message(RecordDict({"facility": facility_record("site-12", "leafy greens")}),
                       reply_to=msg)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from flwr.app import ArrayRecord, ConfigRecord, MetricRecord, RecordDict
from numpy.typing import NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.strategies.records import FACILITY_RECORD, arrays_to_record, record_to_arrays
from hierfedcea.tiers import SHARED_TIERS, Tier, TierMap, parse_record_key, record_key

__all__ = [
    "FACILITY_RECORD",
    "facility_record",
    "received_parameters",
    "reply_content",
    "shared_record",
]


def received_parameters(record: ArrayRecord) -> dict[str, NDArray[Any]]:
    """Parameters of a server message by name (``"global/phys.weight"`` -> ``"phys.weight"``).

    Raises
    ------
    ConfigError
        If the server sent a local-tier key (the protocol never does) or a key without a
        tier prefix.
    """
    out: dict[str, NDArray[Any]] = {}
    for key, value in record_to_arrays(record).items():
        tier, name = parse_record_key(key)
        if tier is Tier.LOCAL:
            raise ConfigError(f"the server sent a local-tier parameter {key!r}")
        out[name] = value
    return out


def shared_record(arrays: Mapping[str, NDArray[Any]], tier_map: TierMap) -> ArrayRecord:
    """The shared tiers of ``arrays`` under ``"<tier>/<name>"`` keys; the local tier is left out."""
    return arrays_to_record(
        {
            record_key(tier, name): np.asarray(arrays[name], dtype=np.float32)
            for tier in SHARED_TIERS
            for name in tier_map.names(tier)
        }
    )


def facility_record(facility_id: str, crop_family: str) -> ConfigRecord:
    """The ConfigRecord in which a facility says who it is."""
    return ConfigRecord({"facility-id": facility_id, "crop-family": crop_family})


def reply_content(
    arrays: ArrayRecord,
    metrics: Mapping[str, float | int],
    *,
    facility_id: str,
    crop_family: str,
) -> RecordDict:
    """A reply: ``{"arrays": ..., "metrics": ..., "facility": ...}``."""
    return RecordDict(
        {
            "arrays": arrays,
            "metrics": MetricRecord({k: float(v) for k, v in metrics.items()}),
            FACILITY_RECORD: facility_record(facility_id, crop_family),
        }
    )
