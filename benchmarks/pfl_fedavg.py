"""FedAvg with Apple's pfl (PyTorch backend) on exported facility datasets; run in pfl's venv.

Called by ``benchmarks/sweep_vs_pfl.py`` with the interpreter of pfl's own virtual
environment (pfl 0.6 pins dp-accounting < 0.6, which this project cannot use); it imports
only pfl, torch and numpy, never ``hierfedcea``. Each ``--data`` file is one job: the 7-3-3
MLP's initial parameters (``init/<name>``) and every facility's scaled training data
(``X/<k>``, ``Y/<k>``), exported by this project.

pfl's configuration (its in-process simulation, as in pfl's own benchmarks): a
``PyTorchModel`` with ``torch.optim.SGD`` local optimiser and a central ``SGD(lr=1)``
(FedAvg: the weighted mean update is applied as is), ``FederatedAveraging`` with
``NNAlgorithmParams(train_cohort_size=K, central_num_iterations=T, val_cohort_size=0)``,
``NNTrainHyperParams(local_num_steps=E, local_batch_size=B, local_learning_rate=lr)``, a
``SimulatedBackend`` with ``WeightByDatapoints`` and a ``FederatedDataset`` whose users
are the K facilities, sampled by ``MinimizeReuseUserSampler`` (a cohort of all K every
round). pfl iterates a user's dataset in order, so the dataset a user gets each round is
E * B rows drawn without replacement from its data (E random minibatches of B, as many
records as hierfedcea's Poisson batches hold on average); every facility holds the same
number of records, so the weights equal hierfedcea FedAvg's n_k weights.

Prints one JSON line: wall seconds (from before the first job's model is built to after the
last job), per job the mean per-example training loss over the last round's local batches,
and the final parameters' file.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import numpy as np
import torch
from pfl.aggregate.simulate import SimulatedBackend
from pfl.aggregate.weighting import WeightByDatapoints
from pfl.algorithm import FederatedAveraging, NNAlgorithmParams
from pfl.callback.base import TrainingProcessCallback
from pfl.data.dataset import Dataset
from pfl.data.federated_dataset import FederatedDataset
from pfl.data.sampling import MinimizeReuseUserSampler
from pfl.hyperparam import NNEvalHyperParams, NNTrainHyperParams
from pfl.metrics import Metrics
from pfl.model.pytorch import PyTorchModel


class PIDMLP(torch.nn.Module):
    """The paper's 7-3-3 sigmoid MLP, with hierfedcea's parameter names and pfl's hooks."""

    def __init__(self) -> None:
        super().__init__()
        self.phys = torch.nn.Linear(5, 3)
        self.err = torch.nn.Linear(2, 3, bias=False)
        self.out_pi = torch.nn.Linear(3, 2)
        self.out_d = torch.nn.Linear(3, 1)
        self.loss_sum = torch.zeros(())
        self.loss_count = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Scaled features (n, 7) -> scaled gains (n, 3)."""
        h = torch.sigmoid(self.phys(x[:, :5]) + self.err(x[:, 5:]))
        return torch.cat([self.out_pi(h), self.out_d(h)], dim=1)

    def loss(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Mean squared error of the batch (hierfedcea's per-example MSE, averaged)."""
        per_example: torch.Tensor = (self(x) - y).square().mean(dim=1)
        self.loss_sum = self.loss_sum + per_example.detach().sum()
        self.loss_count += int(x.shape[0])
        return per_example.mean()

    def metrics(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        eval: bool = False,
    ) -> dict[str, object]:
        """No evaluation metrics: the sweep trains only."""
        return {}


class LastRoundLoss(TrainingProcessCallback):  # type: ignore[misc]
    """Keep the mean training loss of each central iteration's local batches."""

    def __init__(self, module: PIDMLP) -> None:
        self.module = module
        self.per_round: list[float] = []

    def after_central_iteration(self, aggregate_metrics, model, *, central_iteration):  # type: ignore[no-untyped-def]
        """Record the iteration's mean loss and reset the module's sums."""
        m = self.module
        self.per_round.append(float(m.loss_sum) / max(m.loss_count, 1))
        m.loss_sum, m.loss_count = torch.zeros(()), 0
        return False, Metrics()


def run_job(path: Path, args: argparse.Namespace, out_dir: Path) -> dict[str, object]:
    data = np.load(path)
    facilities = sorted(int(k.split("/")[1]) for k in data.files if k.startswith("X/"))
    xs = {k: torch.from_numpy(data[f"X/{k}"]) for k in facilities}
    ys = {k: torch.from_numpy(data[f"Y/{k}"]) for k in facilities}
    module = PIDMLP()
    with torch.no_grad():
        for name, p in module.named_parameters():
            p.copy_(torch.from_numpy(data[f"init/{name}"]))
    rng = np.random.default_rng(int(data["seed"]))
    rows = args.local_steps * args.batch_size

    def make_dataset_fn(user: int) -> Dataset:
        n = int(xs[user].shape[0])
        idx = torch.from_numpy(rng.choice(n, size=min(rows, n), replace=False))
        return Dataset(raw_data=[xs[user][idx], ys[user][idx]], user_id=str(user))

    train = FederatedDataset(make_dataset_fn, MinimizeReuseUserSampler(facilities))
    params = [p for p in module.parameters() if p.requires_grad]
    model = PyTorchModel(
        model=module,
        local_optimizer_create=torch.optim.SGD,
        central_optimizer=torch.optim.SGD(params, 1.0),
    )
    backend = SimulatedBackend(
        training_data=train, val_data=None, postprocessors=[WeightByDatapoints()]
    )
    tracker = LastRoundLoss(module)
    FederatedAveraging().run(
        algorithm_params=NNAlgorithmParams(
            central_num_iterations=args.rounds,
            evaluation_frequency=args.rounds + 1,
            train_cohort_size=len(facilities),
            val_cohort_size=0,
        ),
        backend=backend,
        model=model,
        model_train_params=NNTrainHyperParams(
            local_learning_rate=args.lr,
            local_num_epochs=None,
            local_num_steps=args.local_steps,
            local_batch_size=args.batch_size,
        ),
        model_eval_params=NNEvalHyperParams(local_batch_size=None),
        callbacks=[tracker],
    )
    final = out_dir / f"{path.stem}-final.npz"
    np.savez(final, **{n: p.detach().numpy() for n, p in module.named_parameters()})  # type: ignore[arg-type]
    return {"job": path.stem, "last_round_loss": tracker.per_round[-1], "final": str(final)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", type=Path, nargs="+", required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--rounds", type=int, default=100)
    parser.add_argument("--local-steps", type=int, default=5)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--lr", type=float, default=0.01)
    args = parser.parse_args()
    torch.set_num_threads(1)  # one process per core, as hierfedcea's workers
    logging.getLogger("pfl").setLevel(logging.WARNING)  # no per-iteration metric printing
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    jobs = [run_job(p, args, args.out) for p in args.data]
    print(json.dumps({"wall_s": time.perf_counter() - t0, "jobs": jobs}), flush=True)


if __name__ == "__main__":
    main()
