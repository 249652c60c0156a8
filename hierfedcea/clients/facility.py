"""A simulated facility: who it is, its local data, and closed-loop evaluation of a model.

Everything here is derived deterministically from the job's configuration and the
facility's index in the fleet (Flower's ``partition-id`` in simulation; ``facility-index``
in a deployment's node config), so any Ray worker can serve any facility. Fleets and
datasets are memoised per worker process (they are pure functions of their arguments);
nothing is global state.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from numpy.typing import NDArray

from hierfedcea.clients.datacache import cached_arrays
from hierfedcea.config import RunConfig
from hierfedcea.errors import ConfigError
from hierfedcea.model import PIDMLP, paper_view
from hierfedcea.sim import (
    Dataset,
    Facility,
    FacilityMetrics,
    MLPPolicy,
    Policy,
    evaluate,
    make_dataset,
    make_fleet,
)
from hierfedcea.sim.features import scale_features, scale_gains

__all__ = [
    "FacilityData",
    "derived_seed",
    "evaluate_model",
    "evaluate_models",
    "evaluate_policy",
    "facility_data",
    "facility_of",
    "logged_dataset",
    "scaled_data",
    "train_generator",
]

#: Purposes of derived seeds (distinct streams from one job seed).
_DATA, _EVAL, _TRAIN, _FINAL, _ONPOLICY = 1, 2, 3, 4, 5


def derived_seed(seed: int, index: int, purpose: int, *extra: int) -> int:
    """A 62-bit seed for ``purpose`` of facility ``index`` under job ``seed`` (SeedSequence)."""
    entropy = [seed, index, purpose, *(e % 2**32 for e in extra)]
    state = np.random.SeedSequence(entropy).generate_state(2, dtype=np.uint32)
    return int((int(state[0]) << 30) ^ int(state[1]))


@lru_cache(maxsize=64)
def _fleet(num_facilities: int, heterogeneity: str, seed: int) -> tuple[Facility, ...]:
    return make_fleet(num_facilities=num_facilities, heterogeneity=heterogeneity, seed=seed)


def facility_of(cfg: RunConfig, index: int) -> Facility:
    """Facility ``index`` of the job's fleet.

    Raises
    ------
    ConfigError
        If ``index`` is outside the fleet.
    """
    fleet = _fleet(cfg.fleet.num_facilities, cfg.fleet.heterogeneity, cfg.seed)
    if not 0 <= index < len(fleet):
        raise ConfigError(f"facility index must be in [0, {len(fleet)}). Found {index!r}")
    return fleet[index]


@dataclass(frozen=True)
class FacilityData:
    """A facility's scaled local data, split in time order (train first).

    Attributes
    ----------
    X_train, Y_train, X_val, Y_val : torch.Tensor
        Scaled features (n, 7) and scaled oracle gains (n, 3), float32.
    """

    X_train: torch.Tensor
    Y_train: torch.Tensor
    X_val: torch.Tensor
    Y_val: torch.Tensor

    @property
    def num_train(self) -> int:
        """Training examples n_k."""
        return int(self.X_train.shape[0])


def _tensor(a: NDArray[np.floating]) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


@lru_cache(maxsize=256)
def _logged(
    num_facilities: int,
    heterogeneity: str,
    seed: int,
    index: int,
    days: float,
    labels: str,
    features: str,
) -> Dataset:
    fleet = _fleet(num_facilities, heterogeneity, seed)
    return make_dataset(
        fleet[index],
        days=days,
        seed=derived_seed(seed, index, _DATA),
        labels=labels,
        features=features,
    )


def _data_key(
    cfg: RunConfig, index: int, days: float | None
) -> tuple[int, str, int, int, float, str, str]:
    """What a facility's logged data depend on (validates the index)."""
    facility_of(cfg, index)
    return (
        cfg.fleet.num_facilities,
        cfg.fleet.heterogeneity,
        cfg.seed,
        index,
        float(cfg.fleet.data_days if days is None else days),
        cfg.testbed.labels,
        cfg.testbed.features,
    )


def logged_dataset(cfg: RunConfig, index: int, days: float | None = None) -> Dataset:
    """The facility's history logged under its commissioning controller (physical units).

    ``days`` from day 0 (default the config's ``fleet.data-days``), labelled and featured
    as the job's testbed says (``testbed.labels``, ``testbed.features``).
    """
    return _logged(*_data_key(cfg, index, days))


def scaled_data(train: Dataset, val: Dataset | None, features: str) -> FacilityData:
    """Scaled tensors of a training (and validation) dataset of feature mode ``features``."""
    empty = np.zeros((0, 7)), np.zeros((0, 3))
    xv, yv = (val.X, val.Y) if val is not None else empty
    return FacilityData(
        _tensor(scale_features(train.X, features)),
        _tensor(scale_gains(train.Y)),
        _tensor(scale_features(xv, features)),
        _tensor(scale_gains(yv)),
    )


@lru_cache(maxsize=2048)  # a sweep of 35 seeds x 30 facilities: ~0.4 MB each
def _data(
    num_facilities: int,
    heterogeneity: str,
    seed: int,
    index: int,
    days: float,
    labels: str,
    features: str,
    val_fraction: float,
) -> FacilityData:
    def build() -> dict[str, NDArray[np.floating]]:
        logged = _logged(num_facilities, heterogeneity, seed, index, days, labels, features)
        train, val = logged.split(val_fraction)
        return {
            "X_train": scale_features(train.X, features),
            "Y_train": scale_gains(train.Y),
            "X_val": scale_features(val.X, features),
            "Y_val": scale_gains(val.Y),
        }

    key = {"fleet": [num_facilities, heterogeneity, seed], "index": index, "days": days,
           "labels": labels, "features": features}  # fmt: skip
    a = cached_arrays({**key, "val_fraction": val_fraction}, build)  # shared by all workers
    return FacilityData(
        _tensor(a["X_train"]), _tensor(a["Y_train"]), _tensor(a["X_val"]), _tensor(a["Y_val"])
    )


def facility_data(cfg: RunConfig, index: int, days: float | None = None) -> FacilityData:
    """The facility's logged dataset, split in time (``days`` of history; default the window)."""
    return _data(*_data_key(cfg, index, days), float(cfg.fleet.val_fraction))


def evaluate_model(
    cfg: RunConfig,
    index: int,
    model: PIDMLP | Mapping[str, NDArray[np.generic]],
    *,
    days: float,
    start_day: int,
    final: bool,
) -> dict[str, float]:
    """Closed-loop metrics of ``model``'s gains at facility ``index`` (same weather every call).

    Parameters
    ----------
    model : PIDMLP or mapping of str to ndarray
        The model or its parameters by name.
    days : float
        Simulated days (10-s steps, all the facility's zones).
    start_day : int
        Day of the facility's season at which the simulation starts.
    final : bool
        Use the final-evaluation noise stream (otherwise the per-round one, identical every
        round so that rounds are comparable).
    """
    if days <= 0:
        return {}
    policy = MLPPolicy.from_paper_view(paper_view(model), cfg.testbed.features)
    return evaluate_policy(cfg, index, policy, days=days, start_day=start_day, final=final)


def evaluate_models(
    runs: Sequence[tuple[RunConfig, int, PIDMLP | Mapping[str, NDArray[np.generic]]]],
    *,
    days: float,
    start_day: int,
    final: bool,
) -> list[dict[str, float]]:
    """:func:`evaluate_model` of several (job config, facility index, model) in one simulation.

    Every run is simulated on its own lanes (its facility's zones, its own seed), so each
    result equals that run's :func:`evaluate_model` exactly; sharing the call fills the
    compiled kernel's tiles (a facility's 10 zones alone use 10 of 16 lanes) and draws the
    weather and disturbances of runs with the same facility and seed once.  This is how a
    facility evaluates every job of a bundled final EVALUATE message.
    """
    if days <= 0:
        return [{} for _ in runs]
    if not runs:
        return []
    policies = [
        MLPPolicy.from_paper_view(paper_view(model), cfg.testbed.features) for cfg, _, model in runs
    ]
    records = evaluate(
        [facility_of(cfg, index) for cfg, index, _ in runs],
        policies,
        days=days,
        seed=[_eval_seed(cfg, index, final) for cfg, index, _ in runs],
        start_day=start_day,
    )
    return [_metrics(r) for r in records]


def _eval_seed(cfg: RunConfig, index: int, final: bool) -> int:
    return derived_seed(cfg.seed, index, _FINAL if final else _EVAL)


def _metrics(record: FacilityMetrics) -> dict[str, float]:
    return {k: float(v) for k, v in record.as_dict().items() if isinstance(v, int | float)}


def evaluate_policy(
    cfg: RunConfig,
    index: int,
    policy: Policy,
    *,
    days: float,
    start_day: int,
    final: bool,
) -> dict[str, float]:
    """Closed-loop metrics of any ``policy`` at facility ``index``, as :func:`evaluate_model`.

    Same weather, disturbances and sensor noise as :func:`evaluate_model` with the same
    ``final`` flag, so a reference controller (e.g. the facility's oracle gains) can be
    compared with the models a run deploys.
    """
    if days <= 0:
        return {}
    seed = _eval_seed(cfg, index, final)
    (record,) = evaluate(
        [facility_of(cfg, index)], [policy], days=days, seed=seed, start_day=start_day
    )
    return _metrics(record)


def train_generator(
    cfg: RunConfig, index: int, server_round: int, stream: int = 0
) -> torch.Generator | None:
    """The generator of a facility's local round, or None: draw from the facility's secret.

    Under an accounted privacy setting (DP) the sampling and noise come from the facility's
    own secret (OS entropy; :mod:`hierfedcea.privacy.noise`), which nobody who knows the run's
    configuration can reproduce: this returns None.  Only with
    ``privacy.reproducible-noise=true`` (or when nothing is accounted: no DP, clip-only) is it
    a generator seeded from the job's seed, the facility and the round, which the server knows.

    ``stream`` separates independent uses within one round (e.g. Per-FedAvg's adaptation).
    """
    if cfg.privacy.secret_noise:
        return None
    return torch.Generator().manual_seed(
        derived_seed(cfg.seed, index, _TRAIN, server_round, stream)
    )
