"""The tuned oracle: SIMC gains times per-facility multipliers fitted in closed loop.

The SIMC rule of :mod:`hierfedcea.sim.oracle` is an analytic guess; measured in closed loop
it is not the best controller of most facilities (uniform x0.7 / x1.4 and Ki x0.5 / x2
rescalings of it beat it on most of the default fleet, see ``docs/simulator.md``).  The
tuned oracle keeps SIMC's operating-point schedule and multiplies its three gains by
constants ``m = exp(z)`` fitted per facility by Nelder-Mead (:func:`scipy.optimize.minimize`)
on the closed-loop RMSE of VPD over training days (:class:`TuningSpec`), which are disjoint
from the days any test in this project holds out.  In closed loop it is a
:class:`~hierfedcea.sim.policies.ScaledPolicy` of the SIMC oracle, which the kernel runs
natively.

Labels (:func:`oracle_labels`) need the oracle's gains at states another controller visited.
The SIMC rule reads the integrator ``I`` (to tell which actuator carries the load), and
``I`` scales with ``1 / Ki`` of whoever ran the loop; what carries over between controllers
is the integral action ``Ki I`` (the actuator load).  The label is therefore taken at the
integrator the tuned oracle itself would hold for that load: the root of
``I Ki_oracle(x, I) = Ki I`` (:mod:`hierfedcea.sim.labels`, whose
:func:`consistent_integrator` and :func:`oracle_labels` this module re-exports).

Results are cached on disk (:class:`OracleCache`), keyed by a SHA-256 of the facility, the
tuning settings and the source of the simulator's physics modules, so a physics change re-tunes
instead of serving stale gains; a miss costs about 40-90 closed-loop evaluations of
``len(train_days)`` facility-days each (measured in ``docs/simulator.md``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize

from hierfedcea.caches import CACHE_DIR_VARIABLE, node_cache_dir
from hierfedcea.errors import ConfigError
from hierfedcea.sim._jit import KERNEL_MODULES, modules_digest
from hierfedcea.sim.closed_loop import evaluate
from hierfedcea.sim.fleet import Facility
from hierfedcea.sim.labels import consistent_integrator, oracle_labels
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import ScaledPolicy

__all__ = [
    "CACHE_ENV",
    "DEFAULT_TUNING",
    "PHYSICS_MODULES",
    "OracleCache",
    "TunedGains",
    "TuningSpec",
    "consistent_integrator",
    "default_cache_dir",
    "oracle_labels",
    "tune_multipliers",
    "tuned_gains",
    "tuned_oracle",
]

FloatArray = NDArray[np.float64]

#: Environment variable naming the cache directory (default ``$XDG_CACHE_HOME/hierfedcea``).
CACHE_ENV = CACHE_DIR_VARIABLE
_FORMAT = "hierfedcea.sim.tuning/1"


@dataclasses.dataclass(frozen=True)
class TuningSpec:
    """How the multipliers are fitted.

    Parameters
    ----------
    train_days : tuple of int
        Days of year of the training windows (one per season by default: 5, 95, 185, 275).
    window_days : float
        Length of each training window (days).
    seed : int
        Weather, disturbance and sensor-noise seed of the training windows.
    xatol, fatol : float
        Nelder-Mead tolerances on log-multipliers and on the RMSE (kPa).
    maxfev : int
        At most this many closed-loop evaluations.
    initial_step : tuple of float
        Initial simplex steps of log(Kp), log(Ki), log(Kd).
    """

    train_days: tuple[int, ...] = (5, 95, 185, 275)
    window_days: float = 1.0
    seed: int = 101
    xatol: float = 0.04
    fatol: float = 2e-5
    maxfev: int = 90
    initial_step: tuple[float, float, float] = (0.4, 0.5, 0.4)

    def __post_init__(self) -> None:
        if not self.train_days or any(not 0 <= int(d) < 366 for d in self.train_days):
            raise ConfigError(f"train_days must be days of year. Found {self.train_days!r}")
        if not self.window_days > 0:
            raise ConfigError(f"window_days must be > 0. Found {self.window_days!r}")
        if self.maxfev < 4 or self.xatol <= 0 or self.fatol <= 0:
            raise ConfigError(
                f"need maxfev >= 4 and positive tolerances. Found {self.maxfev!r}, "
                f"{self.xatol!r}, {self.fatol!r}"
            )
        if len(self.initial_step) != 3 or not all(s > 0 for s in self.initial_step):
            raise ConfigError(f"initial_step must be 3 values > 0. Found {self.initial_step!r}")


#: The tuning of the project's protocols.
DEFAULT_TUNING = TuningSpec()


@dataclasses.dataclass(frozen=True)
class TunedGains:
    """The fitted multipliers of one facility and what the fit measured.

    Attributes
    ----------
    facility_id : str
    multipliers : tuple of float
        Factors on SIMC's (Kp, Ki, Kd).
    rmse_simc, rmse_tuned : float
        Training objective (RMSE of VPD pooled over the training windows, kPa) of the plain
        SIMC gains and of the tuned ones.
    evaluations : int
        Closed-loop evaluations the fit made.
    seconds : float
        Wall time of the fit.
    """

    facility_id: str
    multipliers: tuple[float, float, float]
    rmse_simc: float
    rmse_tuned: float
    evaluations: int
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {**dataclasses.asdict(self), "multipliers": list(self.multipliers)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TunedGains:
        """Inverse of :meth:`to_dict`."""
        m = tuple(float(v) for v in data["multipliers"])
        if len(m) != 3 or not all(np.isfinite(v) and v > 0 for v in m):
            raise ConfigError(f"multipliers must be 3 positive numbers. Found {m!r}")
        return cls(
            str(data["facility_id"]),
            (m[0], m[1], m[2]),
            float(data["rmse_simc"]),
            float(data["rmse_tuned"]),
            int(data["evaluations"]),
            float(data["seconds"]),
        )

    def policy(self, facility: Facility) -> ScaledPolicy:
        """The tuned oracle of ``facility`` as a kernel-native policy."""
        if facility.facility_id != self.facility_id:
            raise ConfigError(f"these gains are {self.facility_id}'s, not {facility.facility_id}'s")
        return ScaledPolicy(oracle_policy(facility), self.multipliers)


def _objective(facility: Facility, spec: TuningSpec, z: FloatArray) -> float:
    m = np.exp(z)
    policy = ScaledPolicy(oracle_policy(facility), (float(m[0]), float(m[1]), float(m[2])))
    rmse = [
        evaluate([facility], [policy], days=spec.window_days, seed=spec.seed, start_day=d)[
            0
        ].rmse_vpd_kpa
        for d in spec.train_days
    ]
    return float(np.sqrt(np.mean(np.square(rmse))))


def tune_multipliers(facility: Facility, spec: TuningSpec = DEFAULT_TUNING) -> TunedGains:
    """Fit the multipliers of ``facility`` (no cache; see :func:`tuned_oracle`)."""
    if not isinstance(facility, Facility):
        raise ConfigError(f"tune_multipliers needs a Facility. Found {type(facility).__name__}")
    t0 = time.perf_counter()
    seen: dict[tuple[float, ...], float] = {}

    def f(z: FloatArray) -> float:
        key = tuple(np.round(z, 6))
        if key not in seen:
            seen[key] = _objective(facility, spec, z)
        return seen[key]

    z0 = np.zeros(3)
    simplex = np.vstack([z0, np.diag(spec.initial_step)])
    minimize(
        f,
        z0,
        method="Nelder-Mead",
        options={
            "initial_simplex": simplex,
            "xatol": spec.xatol,
            "fatol": spec.fatol,
            "maxfev": spec.maxfev,
        },
    )
    best = min(seen, key=seen.__getitem__)  # never worse than any point evaluated
    m = tuple(float(v) for v in np.exp(np.asarray(best)))
    return TunedGains(
        facility.facility_id,
        (m[0], m[1], m[2]),
        f(z0),
        seen[best],
        len(seen),
        time.perf_counter() - t0,
    )


#: The modules the closed-loop objective is computed by (a change to any re-tunes).
PHYSICS_MODULES = (*KERNEL_MODULES, "closed_loop", "crops", "disturbances", "equipment",
                   "fleet", "policies", "results", "weather")  # fmt: skip


def _sources_digest() -> str:
    """SHA-256 of the sources of :data:`PHYSICS_MODULES`."""
    return modules_digest(sorted(PHYSICS_MODULES))


@functools.cache
def _digest() -> str:
    return _sources_digest()


def default_cache_dir() -> Path:
    """``oracle/`` of the node's cache directory (:func:`hierfedcea.caches.node_cache_dir`)."""
    return node_cache_dir() / "oracle"


@dataclasses.dataclass(frozen=True)
class OracleCache:
    """A directory of tuned multipliers, one JSON file per (facility, spec, sources) key."""

    directory: Path = dataclasses.field(default_factory=default_cache_dir)

    @staticmethod
    def key(facility: Facility, spec: TuningSpec) -> str:
        """The SHA-256 key of everything the tuned gains depend on."""
        material = {
            "format": _FORMAT,
            "facility": dataclasses.asdict(facility),
            "spec": dataclasses.asdict(spec),
            "sources": _digest(),
        }
        text = json.dumps(material, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()

    def path(self, facility: Facility, spec: TuningSpec) -> Path:
        """Where the entry of ``facility`` and ``spec`` lives."""
        return Path(self.directory) / f"{facility.facility_id}-{self.key(facility, spec)[:32]}.json"

    def load(self, facility: Facility, spec: TuningSpec) -> TunedGains | None:
        """The cached entry, or None (missing or unreadable)."""
        path = self.path(facility, spec)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        if data.get("key") != self.key(facility, spec):
            return None
        return TunedGains.from_dict(data["gains"])

    def store(self, facility: Facility, spec: TuningSpec, gains: TunedGains) -> None:
        """Write the entry atomically."""
        from hierfedcea.results import atomic_write_json

        path = self.path(facility, spec)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, {"key": self.key(facility, spec), "gains": gains.to_dict()})

    @contextlib.contextmanager
    def lock(self, facility: Facility, spec: TuningSpec) -> Iterator[None]:
        """Hold an exclusive lock on the entry (other processes wait instead of re-tuning)."""
        path = self.path(facility, spec).with_suffix(".lock")
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            import fcntl
        except ImportError:  # not POSIX: no locking, at worst two processes tune alike
            yield
            return
        with path.open("a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(fh, fcntl.LOCK_UN)


def tuned_gains(
    facility: Facility, spec: TuningSpec = DEFAULT_TUNING, cache: OracleCache | None = None
) -> TunedGains:
    """The tuned multipliers of ``facility``: from the cache, or fitted and cached."""
    cache = OracleCache() if cache is None else cache
    found = cache.load(facility, spec)
    if found is not None:
        return found
    with cache.lock(facility, spec):
        found = cache.load(facility, spec)  # another process may have fitted it meanwhile
        if found is not None:
            return found
        gains = tune_multipliers(facility, spec)
        cache.store(facility, spec, gains)
        return gains


@functools.lru_cache(maxsize=512)
def _tuned_policy(facility: Facility, spec: TuningSpec, directory: str) -> ScaledPolicy:
    return tuned_gains(facility, spec, OracleCache(Path(directory))).policy(facility)


def tuned_oracle(
    facility: Facility, spec: TuningSpec = DEFAULT_TUNING, cache: OracleCache | None = None
) -> ScaledPolicy:
    """The tuned oracle of ``facility`` (SIMC gains times its fitted multipliers)."""
    directory = (OracleCache() if cache is None else cache).directory
    return _tuned_policy(facility, spec, str(directory))
