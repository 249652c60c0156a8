"""The facility ClientApp: a simulated CEA facility answering train, evaluate and query.

The facility is derived from the node's ``partition-id`` (simulation) or
``facility-index`` (a deployment's ``--node-config``) and the job's configuration, which
the facility rebuilds from the run's ``run_config`` and the ``job-index`` in each message.
Its raw data and its local tier stay in this process and in ``context.state``; replies
carry the shared tiers and metrics only.
"""

from __future__ import annotations

import torch
from flwr.app import Context, Message, RecordDict
from flwr.clientapp import ClientApp

from hierfedcea.bundle import is_bundle
from hierfedcea.clients.algorithms import Call, TieredClient, prepare_plan
from hierfedcea.clients.baselines import PerFedAvgClient, ScaffoldClient
from hierfedcea.clients.bundled import evaluate_bundle, train_bundle
from hierfedcea.clients.facility import evaluate_policy, facility_data, facility_of
from hierfedcea.clients.jobs import job_config
from hierfedcea.clients.protocol import FACILITY_RECORD, facility_record
from hierfedcea.errors import ConfigError
from hierfedcea.logs import configure_app_logging
from hierfedcea.methods import method_spec
from hierfedcea.sim import default_policy, make_dataset

__all__ = ["CLIENT_ALGORITHMS", "app", "facility_index", "job_config", "prepare_facility"]

app = ClientApp()

#: Facility algorithm of each method (:data:`hierfedcea.methods.METHODS` ``client`` column).
CLIENT_ALGORITHMS: dict[str, TieredClient] = {
    "tiered": TieredClient(),
    "scaffold": ScaffoldClient(),
    "perfedavg": PerFedAvgClient(),
}


def facility_index(context: Context) -> int:
    """The facility this node simulates: ``facility-index`` or Flower's ``partition-id``."""
    for key in ("facility-index", "partition-id"):
        if key in context.node_config:
            return int(context.node_config[key])
    raise ConfigError(
        f"node config has neither facility-index nor partition-id: {context.node_config}"
    )


def prepare_facility(
    run_config: dict[str, bool | int | float | str], index: int, num_jobs: int
) -> None:
    """Build facility ``index``'s data and privacy plan for every job; warm the compiled code.

    Data go to the machine's disk cache; the plan (noise calibration) and the loaded kernel
    are memoised in this worker process; the simulator's kernel and, for jobs with tuned
    labels (on-policy days are labelled every round), the labels' root finder are loaded.
    """
    tuned = None  # a job whose labels the on-policy days need the root finder for
    for job in range(num_jobs):
        job_cfg = job_config(run_config, job)
        facility_data(job_cfg, index)
        algorithm = CLIENT_ALGORITHMS[method_spec(job_cfg.strategy.name).client]
        prepare_plan(job_cfg, index, algorithm.private_steps(job_cfg))
        if tuned is None and job_cfg.testbed.labels != "simc":
            tuned = job_cfg
    cfg = job_config(run_config, 0)
    evaluate_policy(
        cfg, index, default_policy(facility_of(cfg, index)), days=0.01, start_day=0, final=False
    )
    if tuned is not None:  # loads (or compiles, once per machine) the labels' root finder
        make_dataset(
            facility_of(tuned, index),
            days=0.01,
            labels=tuned.testbed.labels,
            features=tuned.testbed.features,
        )


def _call(msg: Message, context: Context) -> tuple[Call, TieredClient]:
    configure_app_logging()  # in every worker process (Ray unpickles this app, not client_app)
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)  # one Ray worker per core; a 36-parameter model needs no more
    config = msg.content.config_records.get("config")
    job = int(config.get("job-index", 0)) if config is not None else 0  # type: ignore[arg-type]
    server_round = int(config.get("server-round", 0)) if config is not None else 0  # type: ignore[arg-type]
    cfg = job_config(dict(context.run_config), job)
    call = Call(msg, context, cfg, job, facility_index(context), server_round)
    return call, CLIENT_ALGORITHMS[method_spec(cfg.strategy.name).client]


@app.train()
def train(msg: Message, context: Context) -> Message:
    """Evaluate the received model, train locally, reply with the shared tiers."""
    if is_bundle(msg.content):  # every job's message of the round (engine.bundle)
        return Message(train_bundle(msg, context, _call), reply_to=msg)
    call, algorithm = _call(msg, context)
    return Message(algorithm.train(call), reply_to=msg)


@app.evaluate()
def evaluate(msg: Message, context: Context) -> Message:
    """Closed-loop evaluation of the deployed model over the final horizon."""
    if is_bundle(msg.content):
        return Message(evaluate_bundle(msg, context, _call), reply_to=msg)
    call, algorithm = _call(msg, context)
    return Message(algorithm.evaluate(call), reply_to=msg)


@app.query()
def query(msg: Message, context: Context) -> Message:
    """Say who this facility is (facility id and crop family); prepare if asked.

    With ``prepare-jobs`` = n in the message config (the run's preparation phase,
    :func:`hierfedcea.prepare.prepare_facilities`), first build the facility's data for
    every job and load the compiled simulator, so that round 1 does not pay for them.
    """
    call, _ = _call(msg, context)
    config = msg.content.config_records.get("config")
    if config is not None and "prepare-jobs" in config:
        prepare_facility(dict(context.run_config), call.index, int(config["prepare-jobs"]))  # type: ignore[arg-type]
    facility = facility_of(call.cfg, call.index)
    content = RecordDict(
        {FACILITY_RECORD: facility_record(facility.facility_id, facility.crop_family)}
    )
    return Message(content, reply_to=msg)
