"""The two drivers of the step kernel: compiled over tiles of lanes (numba) and numpy.

Both run steps ``k0 .. k0 + n - 1`` (global step numbers) of every lane with the same
``@jitable`` functions of :mod:`hierfedcea.sim.kernel`, called in the same order, and
differ only in plumbing: the numba path (:mod:`hierfedcea.sim.tiles`) packs lanes into
tiles, lane index innermost, and runs each phase of a step as a loop over a tile's lanes
that LLVM vectorises; the numpy path loops over time in Python and evaluates every
function on arrays over all lanes (branch-free, masks for the policy kinds).  The test
suite checks that they agree to rtol 1e-9 in metrics, traces and state.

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

from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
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
    accumulate,
    actuate,
    canopy_step,
    control_step,
    ledger_step,
    overshoot_close,
    overshoot_open,
    overshoot_track,
    plant_step,
    record,
    sense,
    sense_features,
    target_changed,
)
from hierfedcea.sim.oracle import oracle_gains
from hierfedcea.sim.physics import schedule

__all__ = ["get_numba_runner", "lane_features", "run_numpy"]

Arr = NDArray[Any]


def get_numba_runner() -> Any:
    """The numba path, :func:`hierfedcea.sim.tiles.run_numba` (same arguments as numpy's).

    Its compiled kernel is :func:`hierfedcea.sim.tiles.get_tile_kernel`: compiled on the
    first call, then loaded from the on-disk cache (:mod:`hierfedcea.sim._jit`).
    """
    from hierfedcea.sim.tiles import run_numba  # imports numba lazily

    return run_numba


def lane_features(P: Arr, S: Arr, k: int, dt: float) -> NDArray[np.float64]:
    """Features (n_lanes, 7) the policies see at step ``k`` (for Python-side callables)."""
    _, target, _ = schedule(P.T, (k % round(86400.0 / dt)) * (dt / 3600.0))
    return np.stack([np.asarray(v, dtype=np.float64) for v in features(S.T, target)], axis=1)


def _gains_numpy(
    kind: Arr, pol: Arr, pn: Arr, gains_in: Arr, xs: Any, ki_now: Arr, dt: float
) -> Arr:
    """(3, n) gains of every lane from its policy kind (the numpy path's dispatch)."""
    out = np.zeros((3, kind.size)).view(type(pol))
    for k_ in (KIND_FIXED, KIND_MLP, KIND_ORACLE, 3, KIND_MLP_IA):
        mask = kind == k_
        if not mask.any():
            continue
        sub = [np.asanyarray(v)[mask] for v in xs]  # asanyarray: flops.CountingArray
        g: Any
        if k_ == KIND_FIXED:
            g = pol[mask, 0:3].T
        elif k_ == KIND_MLP:
            g = mlp_gains(pol[mask].T, sub[0], sub[1], sub[2], sub[3], sub[4], sub[5], sub[6])
        elif k_ == KIND_ORACLE:
            g = oracle_gains(
                pn[:, mask], sub[0], sub[1], sub[2], sub[3], sub[4], sub[5], sub[6], dt
            )
        elif k_ == KIND_MLP_IA:  # the MLP on the integral action Ki I instead of I
            ia = np.asanyarray(ki_now)[mask] * sub[6]
            g = mlp_gains(pol[mask].T, sub[0], sub[1], sub[2], sub[3], sub[4], sub[5], ia)
        else:
            g = gains_in[mask].T
        out[:, mask] = np.asanyarray(g)
    return out * pol[:, 36:39].T


def run_numpy(
    P: Arr, PN: Arr, S: Arr, M: Arr, LG: Arr, BUF: Arr, RNG: Arr, DEL: Arr, WX: Arr,
    FAC: Arr, EV: Arr, KIND: Arr, POL: Arr, GAINS: Arr, TR: Arr, k0: int, n: int, kc0: int,
    dt: float, grid_dt: float, upd: int, warm: int, tr_every: int, os_window: float,
    ledger: bool,
) -> None:  # fmt: skip
    """Reference path: the same step functions on arrays over lanes, time loop in Python.

    The order of the step functions is the numba driver's (:mod:`hierfedcea.sim.tiles`).
    """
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
        _, *cmds = control_step(p, s, target, t_sp, lamp, ghi, t_out, dt)
        slot = k & BUF_MASK
        for c in range(4):
            BUF[:, c, slot] = cmds[c]
        actuate(p, s, *(BUF[lanes, c, (k - DEL[:, c]) & BUF_MASK] for c in range(4)))
        count = 1.0 if k >= warm else 0.0
        if k % SLOW_EVERY == 0:
            canopy_step(p, s, t_out, ghi, lamp, day, ev_v, SLOW_EVERY * dt)
        if ledger:
            ledger_step(p, s, lg, t_out, w_out, ghi, ev_m, ev_v, lamp, dt)
        if count > 0.0:
            accumulate(p, s, m, lamp, target, t_sp, dt)
        changed = target_changed(s, target)
        overshoot_close(m, s, changed * (s[L.S_OS_LEFT] > 0.0))
        overshoot_open(s, target, changed, count, os_window)
        plant_step(p, s, t_out, w_out, ghi, ev_m, ev_v, lamp, dt)
        overshoot_close(m, s, overshoot_track(s, target))
        x = sense(p, s, x, dt)
        rec = tr_every > 0 and (k + 1) % tr_every == 0
        if (k + 1) % upd == 0 or rec:
            x = sense_features(p, s, x)
        if rec and (k + 1) // tr_every - 1 < TR.shape[1]:
            _, tgt1, _ = schedule(p, ((k + 1) % spd) * (dt / 3600.0))
            row = TR[:, (k + 1) // tr_every - 1, :].T
            record(row, p, s, (k + 1) * dt, tgt1, t_out, lamp)
    RNG[:] = x
