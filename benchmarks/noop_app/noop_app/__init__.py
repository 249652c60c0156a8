"""Stock FedAvg with no-op clients: the round-overhead baseline."""
