"""The numba driver: lanes in tiles of ``TILE``, lane index innermost, vectorised by LLVM.

:func:`run_numba` takes the arrays of :mod:`hierfedcea.sim.drivers` (lane-major, one row
per lane), packs them into tiles (:mod:`hierfedcea.sim._soa`: structure of arrays, lanes
sorted by policy kind, each kind padded to whole tiles with copies of its last lane), runs the
compiled :func:`_tile_loop` and unpacks state, metrics, ledger, buffers and RNG states.

Per tile and step, the phases run as separate loops over the tile's lanes, each free of
branches that differ between lanes, so that LLVM vectorises them (4 float64 lanes per
AVX2 instruction):

====  ===================================================  ====================
loop  step functions (:mod:`hierfedcea.sim.kernel`)         runs
====  ===================================================  ====================
G     features -> policy gains -> ``set_gains``               every ``upd`` steps,
                                                            one loop per kind
A     inputs, ``schedule``, ``control_step``, ring buffer     every step
B     ``actuate`` (delayed commands: gathers)               every step
C     ``canopy_step``                                       every ``SLOW_EVERY``
L     ``ledger_step``                                       if ``ledger``
M     ``accumulate``                                        after the warm-up
O     overshoot windows of set-point steps (per lane)       if a target changed
D     ``plant_step``, ``overshoot_track``, ``sense``         every step
E     ``sense_features``                                    before gain updates only
R     ``record``                                            trace samples
====  ===================================================  ====================

The numpy reference path (``drivers.run_numpy``) calls the same functions in the same
order on arrays over all lanes.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim._jit import njit_cached
from hierfedcea.sim._soa import TILE, NoAliasCompiler, lane_view
from hierfedcea.sim.control import features, mlp_gains, set_gains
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
from hierfedcea.sim.plant import NBUF

__all__ = ["get_tile_kernel", "run_numba"]

Arr = NDArray[Any]
_NP, _NS, _NM, _NL = L.N_PARAM, L.N_STATE, L.N_METRIC, L.N_LEDGER
_NPOL = 39
_NB = 4 * NBUF
#: Scratch rows per lane: the step's inputs and schedule, set-point change, window close.
_X_TOUT, _X_WOUT, _X_GHI, _X_EVM, _X_EVV, _X_DAY, _X_LAMP, _X_TGT, _X_TSP, _X_CH, _X_CL = range(11)
_NX = 11
_NIN = 5  # input channels on the grid: T_out, w_out, GHI, moisture event, door air


def _tile_loop(  # type: ignore[no-untyped-def]
    PT, PNT, POLT, ST, MT, LGT, BUFT, XT, INT, RNGT, DELT, GAINT, BOUNDS, ORIG, TR,
    n_tiles, n_grid, g_off, k0, n, kc0, dt, grid_dt, upd, warm, tr_every, os_window, ledger,
):  # fmt: skip
    """Steps ``k0 .. k0 + n - 1`` of every tile (numba; see the module docstring)."""
    spd = round(86400.0 / dt)
    step_g = dt / grid_dt
    h_step = dt / 3600.0
    slow_dt = SLOW_EVERY * dt
    n_rec = TR.shape[1]
    for t in range(n_tiles):
        o1 = t * TILE  # offsets of tile t in each flat array: rows per lane x TILE
        op, opol, os_, om, olg = o1 * _NP, o1 * _NPOL, o1 * _NS, o1 * _NM, o1 * _NL
        ob, ox, oin, o3, o4 = o1 * _NB, o1 * _NX, o1 * n_grid * _NIN, 3 * o1, 4 * o1
        lo_m, lo_o, lo_c, hi = BOUNDS[t, 1], BOUNDS[t, 2], BOUNDS[t, 3], BOUNDS[t, 4]
        ia_hi = BOUNDS[t, 5]
        c_day = k0 % spd  # counters instead of integer modulo in the hot loop
        c_upd = k0 % upd
        c_slow = k0 % SLOW_EVERY
        c_rec = (k0 + 1) % tr_every if tr_every > 0 else 1
        for k in range(k0, k0 + n):
            g = (k - kc0) * step_g
            i = int(g)
            f = g - i
            i0 = oin + (i - g_off) * _NIN * TILE
            hour = c_day * h_step
            count = 1.0 if k >= warm else 0.0
            first = k == 0
            if c_upd == 0:  # loop G: new gains, one loop per policy kind
                for j in range(BOUNDS[t, 0], lo_m):
                    s, pol = lane_view(ST, os_ + j), lane_view(POLT, opol + j)
                    set_gains(s, pol[0] * pol[36], pol[1] * pol[37], pol[2] * pol[38], first)
                for j in range(lo_m, lo_o):
                    s, pol, p = (
                        lane_view(ST, os_ + j),
                        lane_view(POLT, opol + j),
                        lane_view(PT, op + j),
                    )
                    _, target, _ = schedule(p, hour)
                    x0, x1, x2, x3, x4, x5, x6 = features(s, target)
                    kp, ki, kd = mlp_gains(pol, x0, x1, x2, x3, x4, x5, x6)
                    set_gains(s, kp * pol[36], ki * pol[37], kd * pol[38], first)
                for j in range(lo_o, lo_c):
                    s, pol, pn = (
                        lane_view(ST, os_ + j),
                        lane_view(POLT, opol + j),
                        lane_view(PNT, op + j),
                    )
                    p = lane_view(PT, op + j)
                    _, target, _ = schedule(p, hour)
                    x0, x1, x2, x3, x4, x5, x6 = features(s, target)
                    kp, ki, kd = oracle_gains(pn, x0, x1, x2, x3, x4, x5, x6, dt)
                    set_gains(s, kp * pol[36], ki * pol[37], kd * pol[38], first)
                for j in range(lo_c, hi):
                    s, pol, gi = (
                        lane_view(ST, os_ + j),
                        lane_view(POLT, opol + j),
                        lane_view(GAINT, o3 + j),
                    )
                    set_gains(s, gi[0] * pol[36], gi[1] * pol[37], gi[2] * pol[38], first)
                for j in range(hi, ia_hi):  # the MLP on the integral action Ki I
                    s, pol, p = (
                        lane_view(ST, os_ + j),
                        lane_view(POLT, opol + j),
                        lane_view(PT, op + j),
                    )
                    _, target, _ = schedule(p, hour)
                    x0, x1, x2, x3, x4, x5, x6 = features(s, target)
                    kp, ki, kd = mlp_gains(pol, x0, x1, x2, x3, x4, x5, s[L.S_KI] * x6)
                    set_gains(s, kp * pol[36], ki * pol[37], kd * pol[38], first)
            slot = k & BUF_MASK
            changed = 0  # integer OR reductions vectorise; float max ones do not
            for j in range(TILE):  # loop A: inputs, schedule, control, ring buffers
                p, s, x = lane_view(PT, op + j), lane_view(ST, os_ + j), lane_view(XT, ox + j)
                w0, w1 = lane_view(INT, i0 + j), lane_view(INT, i0 + _NIN * TILE + j)
                t_out = w0[0] + f * (w1[0] - w0[0])
                ghi = w0[2] + f * (w1[2] - w0[2])
                day, target, t_sp = schedule(p, hour)
                lamp = day * (ghi < p[L.P_LAMP_OFF])
                x[_X_TOUT] = t_out
                x[_X_WOUT] = w0[1] + f * (w1[1] - w0[1])
                x[_X_GHI] = ghi
                x[_X_EVM] = w0[3] + f * (w1[3] - w0[3])
                x[_X_EVV] = w0[4] + f * (w1[4] - w0[4])
                x[_X_DAY] = day
                x[_X_LAMP] = lamp
                x[_X_TGT] = target
                x[_X_TSP] = t_sp
                _, cq, cd, cv, ch = control_step(p, s, target, t_sp, lamp, ghi, t_out, dt)
                b = lane_view(BUFT, ob + j)
                b[slot] = cq
                b[NBUF + slot] = cd
                b[2 * NBUF + slot] = cv
                b[3 * NBUF + slot] = ch
                c = target_changed(s, target)
                x[_X_CH] = c
                changed |= c > 0.0
            for j in range(TILE):  # loop B: the actuators follow their delayed commands
                p, s = lane_view(PT, op + j), lane_view(ST, os_ + j)
                b, dl = lane_view(BUFT, ob + j), lane_view(DELT, o4 + j)
                actuate(
                    p,
                    s,
                    b[(k - dl[0]) & BUF_MASK],
                    b[NBUF + ((k - dl[1]) & BUF_MASK)],
                    b[2 * NBUF + ((k - dl[2]) & BUF_MASK)],
                    b[3 * NBUF + ((k - dl[3]) & BUF_MASK)],
                )
            if c_slow == 0:  # loop C
                for j in range(TILE):
                    p, s, x = lane_view(PT, op + j), lane_view(ST, os_ + j), lane_view(XT, ox + j)
                    canopy_step(
                        p, s, x[_X_TOUT], x[_X_GHI], x[_X_LAMP], x[_X_DAY], x[_X_EVV], slow_dt
                    )
            if ledger:  # loop L
                for j in range(TILE):
                    p, s, x = lane_view(PT, op + j), lane_view(ST, os_ + j), lane_view(XT, ox + j)
                    lg = lane_view(LGT, olg + j)
                    ledger_step(
                        p, s, lg, x[_X_TOUT], x[_X_WOUT], x[_X_GHI], x[_X_EVM], x[_X_EVV],
                        x[_X_LAMP], dt,
                    )  # fmt: skip
            if count > 0.0:  # loop M
                for j in range(TILE):
                    p, s, x = lane_view(PT, op + j), lane_view(ST, os_ + j), lane_view(XT, ox + j)
                    m = lane_view(MT, om + j)
                    accumulate(p, s, m, x[_X_LAMP], x[_X_TGT], x[_X_TSP], dt)
            if changed:  # loop O: rare, lane by lane
                for j in range(TILE):
                    s, x, m = lane_view(ST, os_ + j), lane_view(XT, ox + j), lane_view(MT, om + j)
                    if x[_X_CH] > 0.0:
                        overshoot_close(m, s, 1.0 * (s[L.S_OS_LEFT] > 0.0))
                        overshoot_open(s, x[_X_TGT], 1.0, count, os_window)
            closing = 0
            for j in range(TILE):  # loop D: plant, overshoot tracking, T and RH sensors
                p, s, x = lane_view(PT, op + j), lane_view(ST, os_ + j), lane_view(XT, ox + j)
                plant_step(
                    p, s, x[_X_TOUT], x[_X_WOUT], x[_X_GHI], x[_X_EVM], x[_X_EVV], x[_X_LAMP], dt
                )
                cl = overshoot_track(s, x[_X_TGT])
                x[_X_CL] = cl
                closing |= cl > 0.0
                r = lane_view(RNGT, o1 + j)
                r[0] = sense(p, s, r[0], dt)
            if closing:
                for j in range(TILE):
                    s, x, m = lane_view(ST, os_ + j), lane_view(XT, ox + j), lane_view(MT, om + j)
                    overshoot_close(m, s, x[_X_CL])
            rec = c_rec == 0
            if c_upd == upd - 1:  # loop E (not on trace samples: tracing only observes)
                for j in range(TILE):
                    p, s, r = lane_view(PT, op + j), lane_view(ST, os_ + j), lane_view(RNGT, o1 + j)
                    r[0] = sense_features(p, s, r[0])
            if rec:  # loop R
                row_i = (k + 1) // tr_every - 1
                if row_i < n_rec:
                    hour1 = ((c_day + 1) % spd) * h_step
                    for j in range(TILE):
                        lane = ORIG[o1 + j]
                        if lane >= 0:
                            p, s = lane_view(PT, op + j), lane_view(ST, os_ + j)
                            x = lane_view(XT, ox + j)
                            _, tgt1, _ = schedule(p, hour1)
                            record(
                                TR[lane, row_i], p, s, (k + 1) * dt, tgt1, x[_X_TOUT], x[_X_LAMP]
                            )
            c_day = c_day + 1 if c_day + 1 < spd else 0
            c_upd = c_upd + 1 if c_upd + 1 < upd else 0
            c_slow = c_slow + 1 if c_slow + 1 < SLOW_EVERY else 0
            if tr_every > 0:
                c_rec = c_rec + 1 if c_rec + 1 < tr_every else 0


#: numba options of the driver: numpy error model (no zero-division checks), fast-math
#: flags without reassociation (the exp's range reduction relies on evaluation order), no
#: reference counting, and the noalias pipeline.
_FASTMATH = {"nnan", "ninf", "nsz", "arcp", "contract", "afn"}


@functools.cache
def get_tile_kernel() -> Any:
    """The compiled tile driver (compiled on first call, then loaded from the disk cache)."""
    return njit_cached(
        _tile_loop,
        nogil=True,
        error_model="numpy",
        fastmath=_FASTMATH,
        _nrt=False,
        pipeline_class=NoAliasCompiler,
    )


def _tiled(a: Arr, idx: Arr, n_tiles: int) -> Arr:
    """Lane-major (n, ...) -> flat tiles (n_tiles, rows, TILE) of the lanes ``idx``."""
    rows = a[idx].reshape(n_tiles, TILE, -1)
    return np.ascontiguousarray(rows.transpose(0, 2, 1)).ravel()


def _untiled(flat: Arr, n_tiles: int, n_lanes: int) -> Arr:
    """Flat tiles -> (n_tiles * TILE, rows), the inverse of :func:`_tiled` (padded)."""
    t = flat.reshape(n_tiles, -1, TILE).transpose(0, 2, 1)
    return t.reshape(n_tiles * TILE, -1)


def _tile_order(kind: Arr) -> tuple[Arr, Arr]:
    """(lane of each tile slot, original lane of each slot or -1 for padding).

    Lanes are sorted by policy kind (stable) and each kind is padded to whole tiles with
    copies of its last lane, so that every tile holds one kind: a tile's gain loop then
    always runs over all ``TILE`` lanes, the same code whatever other lanes share the call,
    and a lane's results do not depend on them (bit for bit).
    """
    order = np.argsort(kind, kind="stable")
    groups = np.split(order, np.flatnonzero(np.diff(kind[order])) + 1)
    idx, orig = [], []
    for g in groups:
        pad = -g.size % TILE
        idx += [g, np.full(pad, g[-1])]
        orig += [g, np.full(pad, -1)]
    return np.concatenate(idx), np.concatenate(orig).astype(np.int64)


def run_numba(
    P: Arr, PN: Arr, S: Arr, M: Arr, LG: Arr, BUF: Arr, RNG: Arr, DEL: Arr, WX: Arr,
    FAC: Arr, EV: Arr, KIND: Arr, POL: Arr, GAINS: Arr, TR: Arr, k0: int, n: int, kc0: int,
    dt: float, grid_dt: float, upd: int, warm: int, tr_every: int, os_window: float,
    ledger: bool,
) -> None:  # fmt: skip
    """Numba path (same arguments and in-place results as ``drivers.run_numpy``)."""
    n_l = P.shape[0]
    idx, orig = _tile_order(KIND)
    n_tiles = idx.size // TILE
    kinds = KIND[idx].reshape(n_tiles, TILE)
    bounds = np.stack([np.searchsorted(row, np.arange(6), side="left") for row in kinds]).astype(
        np.int64
    )
    step_g = dt / grid_dt
    g_lo = int((k0 - kc0) * step_g)
    g_hi = int((k0 + n - 1 - kc0) * step_g) + 2
    wx, ev = WX[FAC[idx], g_lo:g_hi], EV[idx, g_lo:g_hi]  # the window only, in tile order
    n_grid = wx.shape[1]
    grid = np.empty((n_tiles, n_grid, _NIN, TILE))  # (n_grid * 5) rows per lane, tiled
    grid[:, :, :3] = wx.reshape(n_tiles, TILE, n_grid, 3).transpose(0, 2, 3, 1)
    grid[:, :, 3:] = ev.reshape(n_tiles, TILE, n_grid, 2).transpose(0, 2, 3, 1)
    inp = grid.ravel()
    tiles = [
        _tiled(a, idx, n_tiles)
        for a in (P, PN, POL, S, M, LG, BUF.reshape(n_l, -1), np.zeros((n_l, _NX)))
    ]
    rng = np.ascontiguousarray(RNG[idx])
    dl = _tiled(DEL, idx, n_tiles)
    gains = _tiled(GAINS, idx, n_tiles)
    kernel = get_tile_kernel()
    kernel(
        *tiles, inp, rng, dl, gains, bounds, orig, TR,
        n_tiles, n_grid, g_lo, k0, n, kc0, dt, grid_dt, upd, warm, tr_every, os_window,
        bool(ledger),
    )  # fmt: skip
    _, _, _, st, mt, lgt, buft, _ = tiles
    real = orig >= 0
    lanes = orig[real]
    for out, flat in ((S, st), (M, mt), (LG, lgt), (BUF.reshape(n_l, -1), buft)):
        out[lanes] = _untiled(flat, n_tiles, n_l)[real]
    RNG[lanes] = rng[real]
