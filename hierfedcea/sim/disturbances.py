"""Random disturbances of the zones: irrigation moisture pulses and door openings.

* Irrigation: three events per lights-on period, at 10 %, 45 % and 80 % of the photoperiod
  (+- 10 min normal jitter); each adds an evaporation pulse from wet substrate and drain
  water ``A exp(-t / 20 min)`` for one hour, ``A ~ U(0.1, 0.3)`` times the zone's design
  transpiration (kg m-2 s-1).
* Doors: a Poisson process of 0.4 openings per hour with lights on (staff at work) and
  0.05 per hour with lights off; each opening adds 0.002 m3 m-2 s-1 of air exchange
  (about 2 air changes per hour in a 4-m room) for one 5-min grid interval.

Both are drawn per (evaluation seed, facility seed, day), so a day's disturbances do not
depend on the length of the window that contains it (nor on the other facilities of the
run: a facility that appears twice with the same seed gets the same events, drawn once).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim.plant import Lanes

__all__ = ["DOOR_RATE_DAY_H", "DOOR_RATE_NIGHT_H", "DOOR_VENT_M_S", "events"]

DOOR_RATE_DAY_H = 0.4
DOOR_RATE_NIGHT_H = 0.05
DOOR_VENT_M_S = 0.002
_IRR_FRACTIONS = np.array([0.10, 0.45, 0.80])
_IRR_TAU_S = 1200.0
_IRR_LEN_S = 3600.0


def events(
    lanes: Lanes,
    seed: int | Sequence[int],
    start_day: int,
    first_day: int,
    n_grid: int,
    grid_dt: float,
) -> NDArray[np.float64]:
    """Disturbance inputs (n_lanes, n_grid, 2): moisture source (kg m-2 s-1), door air (m s-1).

    The grid starts at 00:00 of day ``first_day`` counted from ``start_day`` (so absolute day
    ``start_day + first_day``) with step ``grid_dt`` (s).  ``seed`` is the evaluation seed of
    every facility, or one per facility of ``lanes``.
    """
    facs = lanes.facilities
    seeds = [int(seed)] * len(facs) if isinstance(seed, int | np.integer) else list(seed)
    out = np.zeros((lanes.n, n_grid, 2))
    n_days = int(np.ceil(n_grid * grid_dt / 86400.0)) + 1
    offsets = np.arange(int(np.ceil(_IRR_LEN_S / grid_dt)) + 1)
    done: dict[tuple[object, int], int] = {}  # (facility, seed) -> a facility index drawn
    for fi, (fac, fseed) in enumerate(zip(facs, seeds, strict=True)):
        rows = np.flatnonzero(lanes.facility == fi)
        first = done.setdefault((fac, fseed), fi)
        if first != fi:  # the same facility under the same seed: the same draws
            twin = np.flatnonzero(lanes.facility == first)
            if np.array_equal(lanes.params[rows], lanes.params[twin]):
                out[rows] = out[twin]
                continue
        p = lanes.params[rows]
        on = p[:, L.P_LON_H] * 3600.0
        photo = p[:, L.P_PHOTO_H] * 3600.0
        for d in range(-1, n_days):
            day_abs = start_day + first_day + d
            rng = np.random.default_rng(
                np.random.SeedSequence([fseed, fac.seed, 2, day_abs + 10**6])
            )
            t_ev = (
                d * 86400.0
                + on[:, None]
                + _IRR_FRACTIONS * photo[:, None]
                + rng.normal(0.0, 600.0, (rows.size, 3))
            )
            amp = rng.uniform(0.1, 0.3, (rows.size, 3)) * p[:, L.P_E_DESIGN, None]
            gi = np.ceil(t_ev / grid_dt).astype(np.int64)[:, :, None] + offsets
            lag = gi * grid_dt - t_ev[:, :, None]
            ok = (lag < _IRR_LEN_S) & (gi >= 0) & (gi < n_grid)
            lane = np.broadcast_to(rows[:, None, None], gi.shape)
            vals = np.broadcast_to(amp[:, :, None], gi.shape) * np.exp(-lag / _IRR_TAU_S)
            np.add.at(out[:, :, 0], (lane[ok].astype(np.intp), gi[ok].astype(np.intp)), vals[ok])
            n_day = rng.poisson(DOOR_RATE_DAY_H * photo / 3600.0)
            n_night = rng.poisson(DOOR_RATE_NIGHT_H * (86400.0 - photo) / 3600.0)
            z_day = np.repeat(np.arange(rows.size), n_day)
            z_night = np.repeat(np.arange(rows.size), n_night)
            t_door = np.concatenate(
                [
                    d * 86400.0 + on[z_day] + rng.uniform(0.0, 1.0, z_day.size) * photo[z_day],
                    d * 86400.0
                    + on[z_night]
                    + photo[z_night]
                    + rng.uniform(0.0, 1.0, z_night.size) * (86400.0 - photo[z_night]),
                ]
            )
            idx = np.rint(t_door / grid_dt).astype(np.int64)
            zz = np.concatenate([z_day, z_night])
            keep = (idx >= 0) & (idx < n_grid)
            np.add.at(
                out[:, :, 1],
                (rows[zz[keep]].astype(np.intp), idx[keep].astype(np.intp)),
                DOOR_VENT_M_S,
            )
    return out
