"""Local rounds of the baselines that change the local update: SCAFFOLD and Per-FedAvg.

Both are built from single :meth:`LocalTrainer.train` steps, so batch sampling, DP-SGD
clipping and noise and the privacy ledger are exactly those of every other method; the
extra arithmetic uses only data-independent quantities (control variates, parameter
differences), which is post-processing of the private steps.

SCAFFOLD, option II (Karimireddy et al., ICML 2020, Alg. 1)::

    y <- y - lr (g(y) - c_k + c)            (E times)
    c_k+ = c_k - c + (x - y) / (E lr)

Per-FedAvg, first-order (Fallah et al., NeurIPS 2020, eq. (9) with the FO approximation)::

    w' = w - alpha g(w; D)
    w  <- w - beta g(w'; D')                (E times; alpha = beta = lr here)

and the deployed model is the received one after one step ``w - alpha g(w; D)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace

import numpy as np
import torch
from numpy.typing import NDArray

from hierfedcea.model import state_arrays
from hierfedcea.privacy.ledger import PrivacyLedger
from hierfedcea.training.data import ArrayLike
from hierfedcea.training.local import LocalTrainer, LocalTrainResult

__all__ = ["perfedavg_round", "scaffold_round"]

Arrays = dict[str, NDArray[np.float32]]


def _merge(
    last: LocalTrainResult, steps: int, seen: int, sizes: list[int], loss: float
) -> LocalTrainResult:
    return replace(last, steps=steps, examples_seen=seen, batch_sizes=tuple(sizes), mean_loss=loss)


def scaffold_round(
    trainer: LocalTrainer,
    X: ArrayLike,
    Y: ArrayLike,
    *,
    x: Mapping[str, NDArray[np.floating]],
    c: Mapping[str, NDArray[np.floating]],
    c_k: Mapping[str, NDArray[np.floating]] | None,
    steps: int,
    generator: torch.Generator | None = None,
    ledger: PrivacyLedger | None = None,
    server_round: int = 0,
) -> tuple[LocalTrainResult, Arrays, Arrays]:
    """One SCAFFOLD local round on ``trainer.model`` (which must hold ``x`` and the local tier).

    Parameters
    ----------
    x : mapping
        The received global model (the parameters the control variates cover).
    c, c_k : mapping
        Server and facility control variates (``c_k`` None: zeros, the first round).
    steps : int
        E.

    Returns
    -------
    result : LocalTrainResult
        The round (ledger and epsilons after the last step).
    c_k_new : dict
        The facility's new control variate (keep it).
    delta_c : dict
        ``c_k_new - c_k`` (send it).
    """
    named = dict(trainer.model.named_parameters())
    ck = {n: np.asarray(c_k[n], np.float64) if c_k else np.zeros(np.shape(v)) for n, v in x.items()}
    cs = {n: np.asarray(c.get(n, np.zeros(np.shape(v))), np.float64) for n, v in x.items()}
    corr = {n: torch.as_tensor(trainer.lr * (cs[n] - ck[n]), dtype=named[n].dtype) for n in x}
    result: LocalTrainResult | None = None
    seen, loss = 0, 0.0
    sizes: list[int] = []
    for step in range(steps):
        result = trainer.train(
            X,
            Y,
            steps=1,
            generator=generator,
            ledger=ledger,
            account_spend=step == steps - 1,
            server_round=server_round,
        )
        ledger = result.ledger
        seen += result.examples_seen
        sizes.extend(result.batch_sizes)
        loss += result.mean_loss * result.examples_seen if result.examples_seen else 0.0
        with torch.no_grad():
            for n, t in corr.items():
                named[n].sub_(t)
    if result is None:
        raise ValueError(f"steps must be >= 1. Found {steps!r}")
    y = state_arrays(trainer.model)
    new_ck = {
        n: (ck[n] - cs[n] + (np.asarray(x[n], np.float64) - y[n]) / (steps * trainer.lr)).astype(
            np.float32
        )
        for n in x
    }
    delta = {n: (new_ck[n] - ck[n]).astype(np.float32) for n in x}
    return _merge(result, steps, seen, sizes, loss / seen if seen else float("nan")), new_ck, delta


def perfedavg_round(
    trainer: LocalTrainer,
    X: ArrayLike,
    Y: ArrayLike,
    *,
    steps: int,
    generator: torch.Generator | None = None,
    ledger: PrivacyLedger | None = None,
    server_round: int = 0,
) -> LocalTrainResult:
    """One first-order Per-FedAvg local round on ``trainer.model`` in place (2E private steps)."""
    named = dict(trainer.model.named_parameters())
    result: LocalTrainResult | None = None
    seen, loss = 0, 0.0
    sizes: list[int] = []
    for step in range(steps):
        theta = {n: p.detach().clone() for n, p in named.items()}
        inner: dict[str, torch.Tensor] = {}
        for half in (0, 1):
            result = trainer.train(
                X,
                Y,
                steps=1,
                generator=generator,
                ledger=ledger,
                account_spend=step == steps - 1 and half == 1,
                server_round=server_round,
            )
            ledger = result.ledger
            seen += result.examples_seen
            sizes.extend(result.batch_sizes)
            loss += result.mean_loss * result.examples_seen if result.examples_seen else 0.0
            if half == 0:
                inner = {n: p.detach().clone() for n, p in named.items()}
        with torch.no_grad():  # w <- w - beta g(w'): the outer step is taken from w, not w'
            for n, p in named.items():
                p.copy_(theta[n] + (p - inner[n]))
    if result is None:
        raise ValueError(f"steps must be >= 1. Found {steps!r}")
    return _merge(result, steps, seen, sizes, loss / seen if seen else float("nan"))
