"""On-policy training data of a facility: ``testbed.data = "on-policy"`` (DAgger).

Under the paper protocol a facility trains on a window logged under its commissioning PI,
whose states no learned controller visits (off-policy imitation).  Here, as in DAgger (Ross,
Gordon & Bagnell, AISTATS 2011), every round ``t`` the facility

1. runs the model it received (its *deployed* model: the shared tiers plus its own local
   tier) in closed loop for one simulated day ``d_t = D + t - 1`` (``D`` =
   ``fleet.data-days``, the day after its logged history; its own weather, disturbances and
   sensor noise), logging every zone every 860 s (about 1,000 states a day), as the
   cold-start protocol grows a newcomer's data one day per round;
2. labels those states with the oracle (``testbed.labels``) at their true operating point;
3. trains on the last ``W`` = ``testbed.window-days`` days.  At the start the window holds
   the last ``W`` days of the logged history; after ``W`` rounds only states the facility's
   own deployed models visited.

Privacy (``docs/protocol.md``): the neighbouring relation is record-level (one logged state
with its label).  A round's states depend on the data only through the model operated that
day, which is the released tiers plus the local tier, itself DP-trained (or frozen) under
record-level DP; so, given the earlier releases, neighbouring streams log the same states,
and each round's DP-SGD at its real rate ``q_t = B / n_t`` (the ledger records it) is all
there is to count.  A record stays in the window for ``W`` rounds; the ledger composes all
rounds, an upper bound.  (Per-FedAvg's deployment adapts the received model by one plain
gradient step, which is no DP release: its on-policy days run the received model.)

The window lives in the facility's own store (:class:`~hierfedcea.clients.store.FacilityStore`
entry ``onpolicy``: features in physical units of the job's feature mode, labels, day), not
in ``context.state``; a facility's first round of a job starts a fresh window.  Collecting a
day again (a re-delivered message) replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.clients.facility import (
    _ONPOLICY,
    FacilityData,
    derived_seed,
    facility_of,
    logged_dataset,
    scaled_data,
)
from hierfedcea.clients.store import FacilityStore
from hierfedcea.config import RunConfig
from hierfedcea.errors import ConfigError
from hierfedcea.model import paper_view
from hierfedcea.sim import Dataset, MLPPolicy, make_dataset
from hierfedcea.sim.dataset import SAMPLE_EVERY_S

__all__ = [
    "ENTRY",
    "Window",
    "collect",
    "collection_day",
    "load_window",
    "seed_window",
    "window_data",
]

#: The store entry of the window.
ENTRY = "onpolicy"
_DAY_S = 86400.0


@dataclass(frozen=True, eq=False)
class Window:
    """A facility's on-policy window: samples with the day each was logged.

    Attributes
    ----------
    X : ndarray, shape (n, 7)
        Features in physical units (the job's feature mode), float32.
    Y : ndarray, shape (n, 3)
        Oracle gains, float32.
    day : ndarray, shape (n,)
        Day of year each sample was logged (int64).
    """

    X: NDArray[np.float32]
    Y: NDArray[np.float32]
    day: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.day.size)

    @property
    def days(self) -> tuple[int, ...]:
        """The days in the window, oldest first."""
        return tuple(int(d) for d in np.unique(self.day))

    @classmethod
    def of(cls, data: Dataset) -> Window:
        """A window holding ``data`` (each sample's day from its time)."""
        day = np.floor(np.asarray(data.t) / _DAY_S - 1e-9).astype(np.int64)
        return cls(data.X.astype(np.float32), data.Y.astype(np.float32), day)

    def with_day(self, day: int, data: Dataset) -> Window:
        """The window with day ``day``'s samples replaced by ``data``'s."""
        return self._joined(self.day != day, day, data)

    def advance(self, day: int, data: Dataset, days: int) -> Window:
        """``self.with_day(day, data).last(days, day)`` in one pass (one copy, not two)."""
        return self._joined(
            (self.day != day) & (self.day > day - days) & (self.day <= day), day, data
        )

    def _joined(self, keep: NDArray[np.bool_], day: int, data: Dataset) -> Window:
        """The samples ``keep`` selects, then ``data``'s as day ``day``'s."""
        return Window(
            np.concatenate([self.X[keep], data.X.astype(np.float32)]),
            np.concatenate([self.Y[keep], data.Y.astype(np.float32)]),
            np.concatenate([self.day[keep], np.full(len(data), day, dtype=np.int64)]),
        )

    def last(self, days: int, newest: int) -> Window:
        """The samples of the ``days`` days up to and including ``newest``."""
        keep = (self.day > newest - days) & (self.day <= newest)
        return Window(self.X[keep], self.Y[keep], self.day[keep])


def collection_day(cfg: RunConfig, server_round: int) -> int:
    """The day a facility operates its received model in round ``server_round`` (>= 1)."""
    if server_round < 1:
        raise ConfigError(f"server_round must be >= 1. Found {server_round!r}")
    return math.ceil(cfg.fleet.data_days - 1e-9) + server_round - 1


def _day_data(cfg: RunConfig, index: int, day: int, arrays: Any) -> Dataset:
    policy = MLPPolicy.from_paper_view(paper_view(arrays), cfg.testbed.features)
    return make_dataset(
        facility_of(cfg, index),
        days=1.0,
        seed=derived_seed(cfg.seed, index, _ONPOLICY, day),
        start_day=day,
        policy=policy,
        sample_every_s=SAMPLE_EVERY_S,
        labels=cfg.testbed.labels,
        features=cfg.testbed.features,
    )


def seed_window(cfg: RunConfig, index: int, history_days: float | None = None) -> Window:
    """The window a facility starts from: the last ``window-days`` days of its history."""
    logged = Window.of(logged_dataset(cfg, index, history_days))
    newest = max(logged.days)
    return logged.last(cfg.testbed.window_days, newest)


def load_window(
    store: FacilityStore, cfg: RunConfig, index: int, history_days: float | None = None
) -> Window:
    """The stored window, or the logged history's last ``window-days`` days if none."""
    arrays = store.load_arrays(ENTRY)
    if arrays is None or arrays["day"].size == 0:
        return seed_window(cfg, index, history_days)
    return Window(arrays["X"], arrays["Y"], arrays["day"].astype(np.int64))


def collect(
    store: FacilityStore,
    cfg: RunConfig,
    index: int,
    server_round: int,
    deployed: Any,
    *,
    fresh: bool,
    history_days: float | None = None,
) -> Window:
    """Operate ``deployed`` for round ``server_round``'s day, add it, keep the last W days.

    Parameters
    ----------
    store : FacilityStore
        The facility's store for this job.
    cfg : RunConfig
        The job's configuration.
    index : int
        The facility.
    server_round : int
        The round (its day is :func:`collection_day`).
    deployed : PIDMLP or mapping of str to ndarray
        The model the facility controls with this round.
    fresh : bool
        Start from the logged history (the facility's first round of this job).
    history_days : float, optional
        Days of logged history (default ``fleet.data-days``; a late joiner's is shorter).

    Returns
    -------
    Window
        The window the facility trains on this round (saved to the store).
    """
    if fresh:
        store.clear()
        window = seed_window(cfg, index, history_days)
    else:
        window = load_window(store, cfg, index, history_days)
    day = collection_day(cfg, server_round)
    window = window.advance(day, _day_data(cfg, index, day, deployed), cfg.testbed.window_days)
    store.save_arrays(ENTRY, {"X": window.X, "Y": window.Y, "day": window.day})
    return window


def window_data(window: Window, features: str) -> FacilityData:
    """The window as training tensors (all of it trains: selection is in closed loop)."""
    data = Dataset(
        window.X,
        window.Y,
        window.day.astype(np.float64) * _DAY_S,
        np.zeros(len(window), dtype=np.int64),
        "window",
    )
    return scaled_data(data, None, features)
