"""Training data of a facility and the server's physics reference set.

:func:`make_dataset` runs a facility under its incumbent controller (the commissioning
default unless another policy is given) and samples every zone every ``sample_every_s``
(860 s: 10 zones x 100 samples a day, about 10,000 samples per 10-day window, the paper's
"8,640 ... n ~ 10,000").  Features are what the controller measures (sensor noise
included); labels are the oracle's gains at the *true* operating point (noise-free T, RH,
leaf temperature, CO2, PPFD, VPD error and the integrator), i.e. paper eq. (2)'s targets.
Windows are prefix-consistent: the first day of a 2-day dataset is the 1-day dataset, so a
newcomer's data can grow day by day.

Two choices make the data of the project's two protocols (``docs/protocol.md``):

* ``labels`` (:data:`LABEL_MODES`): ``"simc"`` labels with the SIMC oracle at the true
  operating point including the logging controller's integrator (the paper protocol);
  ``"tuned"`` with the closed-loop tuned oracle of :mod:`hierfedcea.sim.tuning`, at the
  integrator that oracle would hold for the load the loop carries (``oracle_labels``), so a
  label does not depend on which controller logged the state;
* ``features`` (:data:`hierfedcea.sim.features.FEATURE_MODES`): ``"paper"`` or
  ``"integral-action"`` (feature 6 is ``Ki I`` instead of ``I``).

:func:`reference_dataset` is the FLTrust-style trust reference of the strategy: operating
points of nominal reference facilities (each crop in climate zone 4A with the integrated
HVAC-D profile, nominal size) drawn around their set points from physics alone (the leaf
temperature from the canopy energy balance, the integrator at its steady-state value),
labelled by their oracle.  No fleet facility's data enters it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim.closed_loop import simulate
from hierfedcea.sim.crops import CROPS
from hierfedcea.sim.features import check_feature_mode
from hierfedcea.sim.fleet import Facility, make_facility
from hierfedcea.sim.labels import consistent_integrator, oracle_labels
from hierfedcea.sim.oracle import OraclePolicy, oracle_policy
from hierfedcea.sim.plant import DT_S, facility_params, steady_transpiration
from hierfedcea.sim.policies import Policy, ScaledPolicy, default_policy
from hierfedcea.sim.psychro import _es_kpa, _w_from_e
from hierfedcea.sim.tuning import tuned_oracle

__all__ = [
    "LABEL_MODES",
    "SAMPLE_EVERY_S",
    "Dataset",
    "check_label_mode",
    "make_dataset",
    "reference_dataset",
]

#: Label modes: the SIMC oracle as logged (paper) or the closed-loop tuned oracle.
LABEL_MODES: tuple[str, ...] = ("simc", "tuned")


def check_label_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`LABEL_MODES`, else raise ConfigError."""
    if mode not in LABEL_MODES:
        raise ConfigError(f"label mode must be one of {LABEL_MODES}. Found {mode!r}")
    return mode


def _label_oracle(
    facility: Facility, labels: str, oracle: OraclePolicy | ScaledPolicy | None
) -> OraclePolicy | ScaledPolicy:
    if oracle is not None:
        return oracle
    return oracle_policy(facility) if labels == "simc" else tuned_oracle(facility)


SAMPLE_EVERY_S = 860.0

F32 = NDArray[np.float32]


@dataclasses.dataclass(frozen=True, eq=False)
class Dataset:
    """Time-ordered samples of one facility.

    Attributes
    ----------
    X : numpy.ndarray
        (n, 7) float32 measured features (:mod:`hierfedcea.sim.features` order and units).
    Y : numpy.ndarray
        (n, 3) float32 oracle gains [Kp, Ki, Kd] at the true operating points.
    t : numpy.ndarray
        (n,) float64 time of each sample (s since 00:00 of day 0; non-decreasing).
    zone : numpy.ndarray
        (n,) int64 zone of each sample.
    facility_id : str
    """

    X: F32
    Y: F32
    t: NDArray[np.float64]
    zone: NDArray[np.int64]
    facility_id: str

    def __len__(self) -> int:
        return int(self.X.shape[0])

    def split(self, val_fraction: float = 0.2) -> tuple[Dataset, Dataset]:
        """Split in time order: the last ``val_fraction`` of sample times is validation.

        The cut falls between two sampling instants, so all zones sampled at one instant
        land on the same side.
        """
        if not 0.0 < val_fraction < 1.0:
            raise ConfigError(f"val_fraction must be in (0, 1). Found {val_fraction!r}")
        times = np.unique(self.t)
        if times.size < 2:
            raise ConfigError(f"{self.facility_id}: need two sampling instants to split")
        n_train = min(max(round((1.0 - val_fraction) * times.size), 1), times.size - 1)
        train = self.t < times[n_train]
        return self._take(train), self._take(~train)

    def _take(self, mask: NDArray[np.bool_]) -> Dataset:
        return Dataset(self.X[mask], self.Y[mask], self.t[mask], self.zone[mask], self.facility_id)


def make_dataset(
    facility: Facility,
    days: float = 10.0,
    seed: int = 0,
    start_day: int = 0,
    *,
    policy: Policy | None = None,
    sample_every_s: float = SAMPLE_EVERY_S,
    labels: str = "simc",
    features: str = "paper",
    oracle: OraclePolicy | ScaledPolicy | None = None,
) -> Dataset:
    """Closed-loop samples of ``facility`` over ``days`` from ``start_day``.

    Parameters
    ----------
    facility : Facility
    days : float
        Length of the window (days, > 0; 0.5 or 1 for a newcomer's first data).
    seed : int
        Seed of weather, disturbances and sensor noise.
    start_day : int
        First day of the window (0 = 1 January).
    policy : callable, optional
        The controller that runs the facility while the data are logged (default: its
        commissioning default, :func:`~hierfedcea.sim.policies.default_policy`).
    sample_every_s : float
        Sampling period of every zone (s, a multiple of 10 s).
    labels : {"simc", "tuned"}
        The oracle of the labels (module docstring).
    features : {"paper", "integral-action"}
        Feature 6: the integrator I (kPa s) or the integral action Ki I.
    oracle : OraclePolicy or ScaledPolicy, optional
        Label with this oracle instead (``"tuned"`` semantics unless ``labels="simc"``).

    Returns
    -------
    Dataset
    """
    if not isinstance(facility, Facility):
        raise ConfigError(f"make_dataset needs a Facility. Found {type(facility).__name__}")
    if not (np.isfinite(days) and days > 0):
        raise ConfigError(f"days must be > 0. Found {days!r}")
    if days * 86400.0 < sample_every_s:
        raise ConfigError(f"days={days!r} is shorter than one sampling period ({sample_every_s} s)")
    check_label_mode(labels)
    check_feature_mode(features)
    pol = default_policy(facility) if policy is None else policy
    res = simulate([facility], [pol], days=days, seed=seed, start_day=start_day,
                   trace_every_s=sample_every_s)  # fmt: skip
    assert res.traces is not None
    data = res.traces.data  # (zones, samples, channels)
    n_zones, n_samples, _ = data.shape
    flat = data.transpose(1, 0, 2).reshape(n_zones * n_samples, -1)  # time-major order
    x = flat[:, L.T_X0 : L.T_X6 + 1].copy()
    integral_action = flat[:, L.T_KI] * flat[:, L.T_XT6]  # the controller's own state
    if features == "integral-action":
        x[:, 6] = integral_action
    truth = flat[:, L.T_XT0 : L.T_XT6 + 1]
    label_oracle = _label_oracle(facility, labels, oracle)
    if labels == "simc" and oracle is None:
        y = label_oracle(truth)
    else:
        y = oracle_labels(label_oracle, truth, integral_action)
    t = flat[:, L.T_TS] + start_day * 86400.0
    zone = np.tile(np.arange(n_zones, dtype=np.int64), n_samples)
    return Dataset(x.astype(np.float32), y.astype(np.float32), t, zone, facility.facility_id)


def _reference_facilities() -> list[Facility]:
    return [make_facility(c, "4A", "integrated_hvacd", seed=0) for c in sorted(CROPS)]


def reference_dataset(
    num_samples: int = 512, seed: int = 0, *, labels: str = "simc", features: str = "paper"
) -> tuple[F32, F32]:
    """The server's physics reference set: (X (n, 7) float32, Y (n, 3) float32).

    Parameters
    ----------
    num_samples : int
        Number of operating points (>= 1), spread evenly over the six reference facilities.
    seed : int
        Seed of the operating points (>= 0).
    labels, features : str
        As :func:`make_dataset` (the tuned oracle of each reference facility for ``"tuned"``;
        feature 6 the steady integral action for ``"integral-action"``).
    """
    check_label_mode(labels)
    check_feature_mode(features)
    if isinstance(num_samples, bool) or not isinstance(num_samples, int | np.integer):
        raise ConfigError(f"num_samples must be an integer. Found {num_samples!r}")
    if num_samples < 1:
        raise ConfigError(f"num_samples must be >= 1. Found {num_samples!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ConfigError(f"seed must be an integer >= 0. Found {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x2EF]))
    refs = _reference_facilities()
    which = np.arange(num_samples) % len(refs)
    xs, ys = np.empty((num_samples, 7)), np.empty((num_samples, 3))
    for i, fac in enumerate(refs):
        rows = np.flatnonzero(which == i)
        n = rows.size
        if n == 0:
            continue
        crop, p = fac.crop_params, facility_params(fac)
        day = rng.random(n) < crop.photoperiod_h / 24.0
        t = np.where(day, crop.t_day_c, crop.t_night_c) + rng.uniform(-2.0, 2.0, n)
        target = np.where(day, crop.vpd_day_kpa, crop.vpd_night_kpa)
        vpd = np.clip(target + rng.normal(0.0, 0.15, n), 0.1, None)
        es = _es_kpa(t)
        e_a = np.maximum(es - vpd, 0.05 * es)
        ppfd = np.where(day, p[L.P_PPFD_LAMP] * rng.uniform(0.9, 1.1, n), 0.0)
        co2 = np.where(day, crop.co2_day_ppm + rng.normal(0, 80, n), 450 + rng.normal(0, 40, n))
        pm = np.repeat(p[:, None], n, axis=1)
        e, t_leaf, _ = steady_transpiration(pm, t, e_a, ppfd * p[L.P_RCAN_PPFD], co2)
        # the integrator at the steady output that balances the moisture load, with the
        # oracle's own Ki (two fixed-point passes)
        w = _w_from_e(e_a, p[L.P_P])
        need = e + p[L.P_RHO] * p[L.P_GLEAK] * (w - p[L.P_WOUT_NOM])
        u_ss = np.clip(need / p[L.P_DCAP], 0.0, 1.0)
        x = np.column_stack([t, 100.0 * e_a / es, t_leaf, co2, ppfd,
                             rng.normal(0.0, 0.08, n), np.full(n, 100.0)])  # fmt: skip
        if labels == "simc":
            oracle = oracle_policy(fac)
            for _ in range(2):
                x[:, 6] = u_ss / oracle(x)[:, 1]
            y = oracle(x)
        else:
            y = oracle_labels(tuned_oracle(fac), x, u_ss)
            x[:, 6] = consistent_integrator(tuned_oracle(fac), x, u_ss)
        if features == "integral-action":
            x[:, 6] = u_ss
        xs[rows], ys[rows] = x, y
    return xs.astype(np.float32), ys.astype(np.float32)


def samples_per_day(num_zones: int = 10, sample_every_s: float = SAMPLE_EVERY_S) -> float:
    """Samples a facility logs per day (1004.7 for 10 zones every 860 s)."""
    return num_zones * 86400.0 / (round(sample_every_s / DT_S) * DT_S)
