"""The two drivers of the step kernel: compiled per lane (numba) and vectorised (numpy).

Both run steps ``k0 .. k0 + n - 1`` (global step numbers) of every lane with the same
``@jitable`` functions of :mod:`hierfedcea.sim.kernel` and differ only in plumbing: the
numba path loops over lanes and then time, with branches where a lane-wise condition lets
it skip work (overshoot windows closed); the numpy path loops over time and evaluates every
function on arrays over lanes (branch-free, masks for the policy kinds).  The test suite
checks that they agree to rtol 1e-9 in metrics, traces and state.

Arguments (shared by both; ``n_lanes`` rows each)::

    P, PN      (n, N_PARAM) lane and oracle (nominal facility) parameters
    S, M, LG   (n, N_STATE), (n, N_METRIC), (n, N_LEDGER) state, metrics, ledger (in place)
    BUF        (n, 4, NBUF) dead-time ring buffers of the four actuators (in place)
    RNG        (n,) uint64 xorshift64* states (in place)
    DEL        (n, 4) int64 dead times (steps)
    WX         (n_facilities, G, 3) weather on the grid: T_out, w_out, GHI
    FAC        (n,) int64 facility of each lane
    EV         (n, G, 2) disturbances on the grid: moisture source, door air
    KIND, POL  (n,) int64 policy kind and (n, 39) policy parameters (36 MLP + 3 scales)
    GAINS      (n, 3) gains of Python-side policies (KIND_CALLABLE), set by the caller
    TR         (n, R, N_TRACE) trace samples (in place; row (k + 1) // tr_every - 1)
    k0, n, kc0 first step, number of steps, step of the chunk's grid start
    dt, grid_dt, upd, warm, tr_every, os_window, ledger   scalars (s, s, steps, steps,
               steps or 0, steps, bool)
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numba.np.unsafe.ndarray import to_fixed_tuple as _to_fixed_tuple
from numpy.typing import NDArray

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim._jit import njit_cached
from hierfedcea.sim.control import (
    KIND_FIXED,
    KIND_MLP,
    KIND_MLP_IA,
    KIND_ORACLE,
    features,
    mlp_gains,
    set_gains,
)
from hierfedcea.sim.kernel import (
    BUF_MASK,
    SLOW_EVERY,
    actuate,
    canopy_step,
    control_step,
    overshoot_close,
    overshoot_open,
    overshoot_track,
    plant_step,
    record,
    sense,
)
from hierfedcea.sim.oracle import oracle_gains
from hierfedcea.sim.physics import schedule

__all__ = ["get_numba_runner", "lane_features", "run_numpy"]

Arr = NDArray[Any]
_N_PARAM = L.N_PARAM
_TO_TUPLE: Any = _to_fixed_tuple  # numba intrinsic (array row -> UniTuple of literal length)
#: The inlinable numba dispatcher of ``_lane_step``; set by :func:`get_numba_runner`.
_LANE_STEP: Any = None


def _lane_step(j, k, x, c_day, c_upd, c_rec, c_slow, views, arrays, consts):  # type: ignore[no-untyped-def]
    """One 10-s step of lane ``j`` (the numba path); returns the lane's new RNG state.

    Views, arrays and constants come packed in tuples: CPython compiles calls with more
    than 30 arguments as ``f(*args)``, which numba cannot inline, and the lane's views are
    made once per lane rather than per step.  (Integer arrays that are written are kept
    out of these tuples: numba 0.68 lost such writes.)
    """
    p, pn, s, m, lg, buf, dl, wx, ev = views
    kinds, pol, gains_in, tr = arrays
    kc0, dt, step_g, spd, upd, warm, os_window, ledger, tr_every, h_step = consts
    g = (k - kc0) * step_g
    i = int(g)
    f = g - i
    t_out = wx[i, 0] + f * (wx[i + 1, 0] - wx[i, 0])
    w_out = wx[i, 1] + f * (wx[i + 1, 1] - wx[i, 1])
    ghi = wx[i, 2] + f * (wx[i + 1, 2] - wx[i, 2])
    ev_m = ev[i, 0] + f * (ev[i + 1, 0] - ev[i, 0])
    ev_v = ev[i, 1] + f * (ev[i + 1, 1] - ev[i, 1])
    day, target, t_sp = schedule(p, c_day * h_step)
    lamp = day * (ghi < p[L.P_LAMP_OFF])
    if c_upd == 0:
        kind = kinds[j]
        x0, x1, x2, x3, x4, x5, x6 = features(s, target)
        if kind == KIND_FIXED:
            kp, ki, kd = pol[j, 0], pol[j, 1], pol[j, 2]
        elif kind == KIND_MLP:
            kp, ki, kd = mlp_gains(pol[j], x0, x1, x2, x3, x4, x5, x6)
        elif kind == KIND_ORACLE:
            kp, ki, kd = oracle_gains(pn, x0, x1, x2, x3, x4, x5, x6, dt)
        elif kind == KIND_MLP_IA:  # the MLP on the integral action Ki I instead of I
            kp, ki, kd = mlp_gains(pol[j], x0, x1, x2, x3, x4, x5, s[L.S_KI] * x6)
        else:
            kp, ki, kd = gains_in[j, 0], gains_in[j, 1], gains_in[j, 2]
        set_gains(s, kp * pol[j, 36], ki * pol[j, 37], kd * pol[j, 38], k == 0)
    u, cq, cd, cv, ch = control_step(p, s, target, t_sp, lamp, ghi, t_out, dt)
    slot = k & BUF_MASK
    buf[0, slot] = cq
    buf[1, slot] = cd
    buf[2, slot] = cv
    buf[3, slot] = ch
    actuate(
        p,
        s,
        buf[0, (k - dl[0]) & BUF_MASK],
        buf[1, (k - dl[1]) & BUF_MASK],
        buf[2, (k - dl[2]) & BUF_MASK],
        buf[3, (k - dl[3]) & BUF_MASK],
    )
    count = 1.0 if k >= warm else 0.0
    if c_slow == 0:
        canopy_step(p, s, t_out, ghi, lamp, day, ev_v, SLOW_EVERY * dt)
    e, p_hvac, p_lamp = plant_step(
        p, s, m, lg, t_out, w_out, ghi, ev_m, ev_v, day, lamp, target, t_sp, u, dt, count, ledger
    )
    if abs(target - s[L.S_TGT]) > 1e-9:  # a VPD-target step
        if s[L.S_OS_LEFT] > 0.0:
            overshoot_close(m, s, 1.0)  # it closes the previous window early
        overshoot_open(s, target, 1.0, count, os_window)
    if s[L.S_OS_LEFT] > 0.0 and overshoot_track(s, target) > 0.0:
        overshoot_close(m, s, 1.0)
    rec = c_rec == 0
    x = sense(p, s, x, dt, c_upd == upd - 1 or rec)
    if rec:
        c = (k + 1) // tr_every - 1
        if c < tr.shape[1]:
            _, tgt1, _ = schedule(p, ((c_day + 1) % spd) * h_step)
            record(tr[j, c], p, s, (k + 1) * dt, tgt1, t_out, e, p_hvac, p_lamp)
    return x


def _lane_loop(  # type: ignore[no-untyped-def]
    P, PN, S, M, LG, BUF, RNG, DEL, WX, FAC, EV, KIND, POL, GAINS, TR,
    k0, n, kc0, dt, grid_dt, upd, warm, tr_every, os_window, ledger,
):  # fmt: skip
    """Numba path: lanes one after the other, each over steps k0 .. k0 + n - 1."""
    nl = P.shape[0]
    spd = round(86400.0 / dt)
    arrays = (KIND, POL, GAINS, TR)
    consts = (
        kc0,
        dt,
        dt / grid_dt,
        spd,
        upd,
        warm,
        os_window,
        ledger,
        max(tr_every, 1),
        dt / 3600.0,
    )
    for j in range(nl):
        pj = _TO_TUPLE(P[j], _N_PARAM)  # parameters as a tuple: no reloads after stores
        pnj = _TO_TUPLE(PN[j], _N_PARAM)
        views = (pj, pnj, S[j], M[j], LG[j], BUF[j], DEL[j], WX[FAC[j]], EV[j])
        x = RNG[j]
        c_day = k0 % spd  # counters instead of integer modulo in the hot loop
        c_upd = k0 % upd
        c_slow = k0 % SLOW_EVERY
        c_rec = (k0 + 1) % tr_every if tr_every > 0 else 1
        for k in range(k0, k0 + n):
            x = _LANE_STEP(j, k, x, c_day, c_upd, c_rec, c_slow, views, arrays, consts)
            c_day = c_day + 1 if c_day + 1 < spd else 0
            c_upd = c_upd + 1 if c_upd + 1 < upd else 0
            c_slow = c_slow + 1 if c_slow + 1 < SLOW_EVERY else 0
            if tr_every > 0:
                c_rec = c_rec + 1 if c_rec + 1 < tr_every else 0
        RNG[j] = x


@functools.cache
def get_numba_runner() -> Any:
    """The compiled numba driver (compiled on first call, then loaded from the disk cache).

    Compiled with ``error_model="numpy"`` (no zero-division checks) and ``fastmath=True``;
    results match the numpy path to ~1e-10 relative (round-off, tested).
    """
    import numba  # imported lazily: importing the package never compiles anything

    opts: dict[str, Any] = {"error_model": "numpy", "fastmath": True, "_nrt": False}
    globals()["_LANE_STEP"] = numba.njit(inline="always", **opts)(_lane_step)
    return njit_cached(_lane_loop, nogil=True, **opts)


def lane_features(P: Arr, S: Arr, k: int, dt: float) -> NDArray[np.float64]:
    """Features (n_lanes, 7) the policies see at step ``k`` (for Python-side callables)."""
    _, target, _ = schedule(P.T, (k % round(86400.0 / dt)) * (dt / 3600.0))
    return np.stack([np.asarray(v, dtype=np.float64) for v in features(S.T, target)], axis=1)


def _gains_numpy(
    kind: Arr, pol: Arr, pn: Arr, gains_in: Arr, xs: Any, ki_now: Arr, dt: float
) -> Arr:
    """(3, n) gains of every lane from its policy kind (the numpy path's dispatch)."""
    out = np.zeros((3, kind.size))
    for k_ in (KIND_FIXED, KIND_MLP, KIND_ORACLE, 3, KIND_MLP_IA):
        mask = kind == k_
        if not mask.any():
            continue
        sub = [np.asarray(v)[mask] for v in xs]
        g: Any
        if k_ == KIND_FIXED:
            g = pol[mask, 0:3].T
        elif k_ == KIND_MLP:
            g = mlp_gains(pol[mask].T, sub[0], sub[1], sub[2], sub[3], sub[4], sub[5], sub[6])
        elif k_ == KIND_ORACLE:
            g = oracle_gains(
                pn[:, mask], sub[0], sub[1], sub[2], sub[3], sub[4], sub[5], sub[6], dt
            )
        elif k_ == KIND_MLP_IA:
            ia = np.asarray(ki_now)[mask] * sub[6]
            g = mlp_gains(pol[mask].T, sub[0], sub[1], sub[2], sub[3], sub[4], sub[5], ia)
        else:
            g = gains_in[mask].T
        out[:, mask] = np.asarray(g)
    return out * pol[:, 36:39].T


def run_numpy(
    P: Arr, PN: Arr, S: Arr, M: Arr, LG: Arr, BUF: Arr, RNG: Arr, DEL: Arr, WX: Arr,
    FAC: Arr, EV: Arr, KIND: Arr, POL: Arr, GAINS: Arr, TR: Arr, k0: int, n: int, kc0: int,
    dt: float, grid_dt: float, upd: int, warm: int, tr_every: int, os_window: float,
    ledger: bool,
) -> None:  # fmt: skip
    """Reference path: the same step functions on arrays over lanes, time loop in Python."""
    p, pn, s, m, lg = P.T, PN.T, S.T, M.T, LG.T
    lanes = np.arange(P.shape[0])
    wx = WX[FAC]
    x = RNG.copy()
    spd = round(86400.0 / dt)
    for k in range(k0, k0 + n):
        g = (k - kc0) * (dt / grid_dt)  # the same rounding as the numba path
        i = int(g)
        f = g - i
        t_out, w_out, ghi = (wx[:, i, c] + f * (wx[:, i + 1, c] - wx[:, i, c]) for c in range(3))
        ev_m, ev_v = (EV[:, i, c] + f * (EV[:, i + 1, c] - EV[:, i, c]) for c in range(2))
        day, target, t_sp = schedule(p, (k % spd) * (dt / 3600.0))
        lamp = day * (ghi < p[L.P_LAMP_OFF])
        if k % upd == 0:
            gains = _gains_numpy(KIND, POL, pn, GAINS, features(s, target), s[L.S_KI], dt)
            set_gains(s, gains[0], gains[1], gains[2], k == 0)
        u, *cmds = control_step(p, s, target, t_sp, lamp, ghi, t_out, dt)
        slot = k & BUF_MASK
        for c in range(4):
            BUF[:, c, slot] = cmds[c]
        actuate(p, s, *(BUF[lanes, c, (k - DEL[:, c]) & BUF_MASK] for c in range(4)))
        count = 1.0 if k >= warm else 0.0
        if k % SLOW_EVERY == 0:
            canopy_step(p, s, t_out, ghi, lamp, day, ev_v, SLOW_EVERY * dt)
        e, p_hvac, p_lamp = plant_step(
            p, s, m, lg, t_out, w_out, ghi, ev_m, ev_v, day, lamp, target, t_sp, u, dt, count,
            ledger,
        )  # fmt: skip
        changed = 1.0 * (np.abs(target - s[L.S_TGT]) > 1e-9)
        overshoot_close(m, s, changed * (s[L.S_OS_LEFT] > 0.0))
        overshoot_open(s, target, changed, count, os_window)
        overshoot_close(m, s, overshoot_track(s, target))
        rec = tr_every > 0 and (k + 1) % tr_every == 0
        x = sense(p, s, x, dt, (k + 1) % upd == 0 or rec)
        if rec and (k + 1) // tr_every - 1 < TR.shape[1]:
            _, tgt1, _ = schedule(p, ((k + 1) % spd) * (dt / 3600.0))
            row = TR[:, (k + 1) // tr_every - 1, :].T
            record(row, p, s, (k + 1) * dt, tgt1, t_out, e, p_hvac, p_lamp)
    RNG[:] = x
