"""Closed-loop simulation of many facilities at once: :func:`simulate` and :func:`evaluate`.

Every zone of every facility is one lane of the kernel (:mod:`hierfedcea.sim.kernel`);
the run goes in chunks of ``chunk_days`` (weather and disturbances generated per chunk, the
state carried over).  Policies recognised by the kernel (fixed gains, the MLP, the oracle,
and scaled versions of these) run inside it; any other callable is called once per
facility at every gain update with the (n_zones, 7) features of its zones.

The metrics are defined in :mod:`hierfedcea.sim.results`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim.control import (
    HUMID_VENT,
    KIND_CALLABLE,
    KIND_FIXED,
    KIND_MLP,
    KIND_MLP_IA,
    KIND_ORACLE,
    commands,
    temperature_feedforward,
)
from hierfedcea.sim.disturbances import events
from hierfedcea.sim.drivers import get_numba_runner, lane_features, run_numpy
from hierfedcea.sim.fleet import Facility
from hierfedcea.sim.kernel import SOLAR_SENSIBLE
from hierfedcea.sim.physics import CP_AIR, cop_cooling, cop_heating, schedule
from hierfedcea.sim.plant import (
    DT_S,
    NBUF,
    Lanes,
    build_lanes,
    facility_params,
    steady_transpiration,
)
from hierfedcea.sim.policies import FixedGainPolicy, MLPPolicy, OraclePolicy, ScaledPolicy
from hierfedcea.sim.psychro import LATENT_HEAT_J_KG, _es_kpa, _w_from_e
from hierfedcea.sim.results import FacilityMetrics, SimulationResult, Traces, facility_records
from hierfedcea.sim.weather import WeatherSeries, weather_series

__all__ = ["evaluate", "simulate"]

FloatArray = NDArray[np.float64]
GRID_DT_S = 300.0
OVERSHOOT_WINDOW_S = 7200.0


def _weather_grid(fac: Facility, seed: int, start_day: int, days: float) -> FloatArray:
    """(G, 3) T_out, w_out, GHI of ``fac``'s site; short windows are cached (FL rounds)."""
    if days <= 2.0:
        return _weather_grid_cached(fac.climate_zone, fac.seed, seed, start_day, days)
    return _weather_grid_cached.__wrapped__(fac.climate_zone, fac.seed, seed, start_day, days)


@functools.lru_cache(maxsize=512)
def _weather_grid_cached(
    zone: str, fac_seed: int, seed: int, start_day: int, days: float
) -> FloatArray:
    wseed = int(np.random.SeedSequence([seed, fac_seed, 1]).generate_state(1)[0])
    w = weather_series(zone, start_day=start_day, days=days, dt_s=GRID_DT_S, seed=wseed)
    grid = np.stack([w.t_out_c, w.w_out, w.ghi_w_m2], axis=1)
    grid.flags.writeable = False
    return grid


#: Runs at most this long (days) are prepared once and cached: the per-round evaluation of
#: federated learning re-runs the same window with a new policy every round.
_PREPARED_MAX_DAYS = 2.0


@dataclass(frozen=True)
class _Prepared:
    """Everything of a run that does not depend on the policies (read-only; copy to mutate)."""

    lanes: Lanes
    weather: FloatArray
    events: tuple[tuple[int, int, FloatArray, FloatArray], ...]  # (c0, n, weather, events)
    rng: NDArray[np.uint64]
    state: FloatArray
    buffer: FloatArray


def _prepare(
    facs: tuple[Facility, ...],
    seed: int | tuple[int, ...],
    start_day: int,
    days: float,
    disturbances: bool,
    chunk: int,
    lanes: Lanes | None = None,
    weather: Sequence[WeatherSeries] | None = None,
) -> _Prepared:
    lanes = build_lanes(facs) if lanes is None else lanes
    seeds = (seed,) * len(facs) if isinstance(seed, int) else seed
    n_steps = round(days * 86400.0 / DT_S)
    if weather is None:
        grids: dict[tuple[str, int, int], FloatArray] = {}  # one per site and seed
        keys = [(f.climate_zone, f.seed, s) for f, s in zip(facs, seeds, strict=True)]
        for f, key in zip(facs, keys, strict=True):
            if key not in grids:
                grids[key] = _weather_grid(f, key[2], start_day, days)
        wx_full = np.stack([grids[key] for key in keys])
    else:
        wx_full = np.stack([np.stack([w.t_out_c, w.w_out, w.ghi_w_m2], axis=1) for w in weather])
    ratio = round(GRID_DT_S / DT_S)
    S, buf = _initial_state(
        lanes,
        wx_full[lanes.facility, 0, 0],
        wx_full[lanes.facility, 0, 1],
        wx_full[lanes.facility, 0, 2],
    )
    rng = np.array(
        [
            np.random.SeedSequence([seeds[fi], facs[fi].seed, 3, int(z)]).generate_state(
                1, np.uint64
            )[0]
            | np.uint64(1)
            for fi, z in zip(lanes.facility, lanes.zone, strict=True)
        ],
        dtype=np.uint64,
    )
    chunks = []
    for c0 in range(0, n_steps, chunk):
        n = min(chunk, n_steps - c0)
        g0 = c0 // ratio
        n_grid = (n + ratio - 1) // ratio + 1
        wx = np.ascontiguousarray(wx_full[:, g0 : g0 + n_grid])
        if wx.shape[1] < n_grid:
            raise ConfigError(
                f"weather covers {wx_full.shape[1]} grid points; the run needs {g0 + n_grid}"
            )
        ev = (
            events(lanes, seeds, start_day, c0 // 8640, n_grid, GRID_DT_S)
            if disturbances
            else np.zeros((lanes.n, n_grid, 2))
        )
        chunks.append((c0, n, wx, ev))
    return _Prepared(lanes, wx_full, tuple(chunks), rng, S, buf)


@functools.lru_cache(maxsize=256)
def _prepared(
    facs: tuple[Facility, ...],
    seed: int | tuple[int, ...],
    start_day: int,
    days: float,
    disturbances: bool,
    chunk: int,
) -> _Prepared:
    return _prepare(facs, seed, start_day, days, disturbances, chunk)


def _policy_rows(
    policy: Callable[[ArrayLike], FloatArray], fac: Facility
) -> tuple[int, FloatArray, FloatArray, Callable[..., FloatArray] | None]:
    """(kind, 39 policy params, oracle params, python callable or None) for one facility."""
    pol = np.zeros(39)
    scale = np.ones(3)
    while isinstance(policy, ScaledPolicy):
        scale *= np.asarray(policy.scale)
        policy = policy.base
    pol[36:39] = scale
    pnom = facility_params(fac)
    if isinstance(policy, FixedGainPolicy):
        pol[:3] = policy.gains
        return KIND_FIXED, pol, pnom, None
    if isinstance(policy, MLPPolicy):
        pol[:36] = policy.flat
        kind = KIND_MLP_IA if policy.feature_mode == "integral-action" else KIND_MLP
        return kind, pol, pnom, None
    if isinstance(policy, OraclePolicy):
        return KIND_ORACLE, pol, facility_params(policy.facility), None
    if not callable(policy):
        raise ConfigError(f"policy of {fac.facility_id} is not callable. Found {policy!r}")
    return KIND_CALLABLE, pol, pnom, policy


def _initial_state(
    lanes: Lanes, t_out: FloatArray, w_out: FloatArray, ghi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Steady-looking start: set points met, actuators at their balance outputs."""
    P = lanes.params
    p = P.T
    lam = LATENT_HEAT_J_KG
    day, target, t_sp = schedule(p, 0.0)
    es = _es_kpa(t_sp)
    e_a = np.maximum(es - target, 0.05 * es)
    w = _w_from_e(e_a, p[L.P_P])
    lamp = day * (ghi < p[L.P_LAMP_OFF])
    sol = p[L.P_GH] * p[L.P_TAUCOV] * ghi
    co2 = np.where(day > 0, p[L.P_CO2_SP], 600.0)
    e, t_leaf, lvpd = steady_transpiration(p, t_sp, e_a, lamp * p[L.P_LAMP_RAD] + sol, co2)
    rho = p[L.P_RHO]
    need = e + rho * p[L.P_GLEAK] * (w - w_out)
    cap_pos = p[L.P_DCAP] + HUMID_VENT * p[L.P_VMAX] * rho * np.maximum(w - w_out, 2e-4)
    u0 = np.clip(
        np.where(
            need > 0, need / np.maximum(cap_pos, 1e-12), need / np.maximum(p[L.P_HCAP], 1e-12)
        ),
        -1,
        1,
    )
    d = (1 - p[L.P_GH]) * np.maximum(u0, 0) * p[L.P_DCAP]
    h = np.maximum(-u0, 0) * p[L.P_HCAP]
    g = p[L.P_GLEAK] + p[L.P_GH] * HUMID_VENT * np.maximum(u0, 0) * p[L.P_VMAX]
    gains = (
        lamp * p[L.P_LAMP_W]
        + sol
        + p[L.P_FAN]
        + p[L.P_QINT]
        + p[L.P_DEH_ROOM] * d * (lam + 3.6e6 / p[L.P_DEH_EFF])
        + h * p[L.P_HUM_KWH] * 3.6e6
        - lam * (e + h)
        - (p[L.P_UA] + rho * CP_AIR * g) * (t_sp - t_out)
    )
    v0 = np.clip(-gains, -p[L.P_QCREF], p[L.P_QHEAT])
    q0, d0, vent0, h0 = (np.asarray(c) for c in commands(p, u0, v0, 0.0))
    S = np.zeros((lanes.n, L.N_STATE))
    s = S.T
    s[L.S_T], s[L.S_W], s[L.S_CO2] = t_sp, w, co2
    s[L.S_QS], s[L.S_YD], s[L.S_YV], s[L.S_YH] = q0, d0, vent0, h0
    t_set = t_sp + p[L.P_BIAS_T] * u0
    vent_w_k = rho * CP_AIR * p[L.P_VMAX] * vent0
    ff = temperature_feedforward(
        p, t_set, lamp * p[L.P_LAMP_W] + SOLAR_SENSIBLE * sol, t_out, vent_w_k
    )
    s[L.S_IT] = (v0 - ff - p[L.P_KP_T] * p[L.P_BIAS_T] * u0) / p[L.P_KI_T]
    s[L.S_ES] = es
    s[L.S_EA] = e_a
    s[L.S_COPC], s[L.S_COPH] = 1.0 / cop_cooling(p, t_out), 1.0 / cop_heating(p, t_out)
    s[L.S_YF] = target
    s[L.S_MT], s[L.S_MRH] = t_sp, 100.0 * e_a / es
    s[L.S_MTL] = s[L.S_TL] = t_leaf
    s[L.S_LVPD] = lvpd
    s[L.S_MCO2] = co2
    s[L.S_MPPFD] = s[L.S_PPFD] = lamp * p[L.P_PPFD_LAMP] + sol * 2.3
    s[L.S_U], s[L.S_V], s[L.S_U0], s[L.S_TGT], s[L.S_E] = u0, v0, u0, target, e
    buf = np.zeros((lanes.n, 4, NBUF))
    for c, val in enumerate((q0, d0, vent0, h0)):
        buf[:, c, :] = val[:, None]
    return S, buf


def simulate(
    facilities: Sequence[Facility],
    policies: Sequence[Callable[[ArrayLike], FloatArray]],
    days: float = 1.0,
    seed: int | Sequence[int] = 0,
    start_day: int = 0,
    *,
    gain_update_s: float = 60.0,
    warmup_s: float = 3600.0,
    trace_every_s: float | None = None,
    backend: str = "numba",
    chunk_days: int = 10,
    lanes: Lanes | None = None,
    weather: Sequence[WeatherSeries] | None = None,
    disturbances: bool = True,
    ledger: bool = False,
) -> SimulationResult:
    """Run the closed loop of ``facilities`` (one policy each) for ``days``.

    Parameters
    ----------
    facilities : sequence of Facility
    policies : sequence of callables
        One per facility: ``policy(X (n, 7)) -> gains (n, 3)`` in physical units.
    days : float
        Simulated days (> 0; 0.25 = 6 h).
    seed : int or sequence of int
        Seed of weather, disturbances and sensor noise (>= 0), or one per facility.  A
        facility's results depend only on it, its policy and its seed, never on the other
        facilities of the call: several runs of one facility (e.g. several jobs' models)
        can share a call, filling the kernel's tiles (16 lanes) with useful lanes.
    start_day : int
        Day of year of the start (0 = 1 January).
    gain_update_s : float
        Period of gain updates from the policies (s, a multiple of 10 s).
    warmup_s : float
        Excluded from the metrics (s), at most a quarter of the run.
    trace_every_s : float, optional
        Record traces every this many seconds (a multiple of 10 s).
    backend : {"numba", "numpy"}
        Compiled per-lane kernel or the vectorised numpy reference.
    chunk_days : int
        Days per chunk of generated weather and disturbances.
    lanes, weather, disturbances
        Overrides for tests: prebuilt lanes, one weather series per facility on a 300-s
        grid covering the run, and whether irrigation/door events happen.
    """
    facs = tuple(facilities)
    pols = list(policies)
    if not facs:
        raise ConfigError("facilities must not be empty")
    if len(pols) != len(facs):
        raise ConfigError(
            f"need one policy per facility: {len(facs)} facilities, {len(pols)} policies"
        )
    if not (np.isfinite(days) and days > 0):
        raise ConfigError(f"days must be > 0. Found {days!r}")
    seeds = _check_seeds(seed, len(facs))
    if backend not in ("numba", "numpy"):
        raise ConfigError(f"backend must be 'numba' or 'numpy'. Found {backend!r}")
    upd = round(gain_update_s / DT_S)
    if upd < 1 or abs(upd * DT_S - gain_update_s) > 1e-9:
        raise ConfigError(
            f"gain_update_s must be a positive multiple of {DT_S} s. Found {gain_update_s!r}"
        )
    tr_every = 0 if trace_every_s is None else round(trace_every_s / DT_S)
    if trace_every_s is not None and (tr_every < 1 or abs(tr_every * DT_S - trace_every_s) > 1e-9):
        raise ConfigError(
            f"trace_every_s must be a positive multiple of {DT_S} s. Found {trace_every_s!r}"
        )
    if chunk_days < 1:
        raise ConfigError(f"chunk_days must be >= 1. Found {chunk_days!r}")
    n_steps = round(days * 86400.0 / DT_S)
    if n_steps < 1:
        raise ConfigError(f"days is shorter than one 10-s step. Found {days!r}")
    warm = round(min(warmup_s, 0.25 * days * 86400.0) / DT_S)
    chunk = chunk_days * 86400 // int(DT_S)
    if lanes is None and weather is None and days <= _PREPARED_MAX_DAYS:
        prep = _prepared(facs, seeds, int(start_day), float(days), disturbances, chunk)
    else:
        prep = _prepare(
            facs, seeds, int(start_day), float(days), disturbances, chunk, lanes, weather
        )
    lanes, chunk_events, rng = prep.lanes, prep.events, prep.rng
    S, buf = prep.state.copy(), prep.buffer.copy()
    state0 = prep.state.copy()

    rows = [_policy_rows(pol, f) for pol, f in zip(pols, facs, strict=True)]
    kind = np.array([rows[i][0] for i in lanes.facility], dtype=np.int64)
    pol_arr = np.array([rows[i][1] for i in lanes.facility])
    pnom = np.array([rows[i][2] for i in lanes.facility])
    callables = {i: r[3] for i, r in enumerate(rows) if r[3] is not None}

    M = np.zeros((lanes.n, L.N_METRIC))
    LG = np.zeros((lanes.n, L.N_LEDGER))
    rng = rng.copy()
    n_rec = n_steps // tr_every if tr_every else 0
    TR = np.zeros((lanes.n, n_rec, L.N_TRACE))
    gains = np.zeros((lanes.n, 3))
    runner = get_numba_runner() if backend == "numba" else run_numpy
    for c0, n, wx, ev in chunk_events:
        args = (
            lanes.params,
            pnom,
            S,
            M,
            LG,
            buf,
            rng,
            lanes.delays,
            wx,
            lanes.facility,
            ev,
            kind,
            pol_arr,
            gains,
            TR,
        )
        consts = (DT_S, GRID_DT_S, upd, warm, tr_every, OVERSHOOT_WINDOW_S / DT_S, ledger)
        if not callables:
            runner(*args, c0, n, c0, *consts)
            continue
        k = c0
        while k < c0 + n:
            if k % upd == 0:
                x = lane_features(lanes.params, S, k, DT_S)
                for fi, fn in callables.items():
                    sel = lanes.facility == fi
                    gains[sel] = _call_policy(fn, x[sel], facs[fi])
            step = min(upd - k % upd, c0 + n - k)
            runner(*args, k, step, c0, *consts)
            k += step
    traces = Traces(TR, lanes.facility, lanes.zone) if tr_every else None
    records = tuple(facility_records(facs, lanes, M, days))
    return SimulationResult(records, traces, LG, state0, S, lanes)


def _check_seeds(seed: int | Sequence[int], n: int) -> int | tuple[int, ...]:
    """``seed`` as an int (one for all) or a tuple of ``n`` ints; each an integer >= 0."""
    many = isinstance(seed, Sequence) and not isinstance(seed, str)
    values: list[object] = list(seed) if isinstance(seed, Sequence) and many else [seed]
    for s in values:
        if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
            raise ConfigError(f"seed must be an integer >= 0. Found {s!r}")
    if many and len(values) != n:
        raise ConfigError(f"need one seed per facility: {n} facilities, {len(values)} seeds")
    ints = tuple(int(s) for s in values)  # type: ignore[call-overload]
    return ints if many else ints[0]


def _call_policy(fn: Callable[..., FloatArray], x: FloatArray, fac: Facility) -> FloatArray:
    out = np.asarray(fn(x), dtype=np.float64)
    if out.shape != (x.shape[0], 3) or not np.all(np.isfinite(out)):
        raise ConfigError(
            f"policy of {fac.facility_id} must return finite gains of shape "
            f"{(x.shape[0], 3)}. Found shape {out.shape}"
        )
    return out


def evaluate(
    facilities: Sequence[Facility],
    policies: Sequence[Callable[[ArrayLike], FloatArray]],
    days: float = 1.0,
    seed: int | Sequence[int] = 0,
    start_day: int = 0,
    **options: Any,
) -> tuple[FacilityMetrics, ...]:
    """Closed-loop metrics of each facility under its policy (see :func:`simulate`)."""
    return simulate(facilities, policies, days, seed, start_day, **options).records
