"""Flower's stock FedAvg over no-op clients with Flower's default settings; prints s/round."""

import json
import time

import numpy as np
from flwr.app import ArrayRecord, Context
from flwr.serverapp import Grid, ServerApp
from flwr.serverapp.strategy import FedAvg

app = ServerApp()


@app.main()
def main(grid: Grid, context: Context) -> None:
    """One warm-up round, then the timed rounds (train + evaluate each, as by default)."""
    rounds = int(context.run_config["num-server-rounds"])
    nodes = len(list(grid.get_node_ids()))
    strategy = FedAvg(min_available_nodes=nodes, min_train_nodes=nodes, min_evaluate_nodes=nodes)
    arrays = ArrayRecord([np.zeros(36, dtype=np.float32)])
    strategy.start(grid=grid, initial_arrays=arrays, num_rounds=1)
    t0 = time.perf_counter()
    strategy.start(grid=grid, initial_arrays=arrays, num_rounds=rounds)
    per_round = (time.perf_counter() - t0) / rounds
    print(
        "NOOP-BASELINE " + json.dumps({"per_round_s": per_round, "rounds": rounds, "nodes": nodes}),
        flush=True,
    )
