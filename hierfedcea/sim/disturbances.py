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
    done: dict[tuple[object, int], int] = {}  # (facility, seed) -> a facility index drawn
    for fi, (fac, fseed) in enumerate(zip(facs, seeds, strict=True)):
        rows = np.flatnonzero(lanes.facility == fi)
        first = done.setdefault((fac, fseed), fi)
        if first != fi:  # the same facility under the same seed: the same draws
            twin = np.flatnonzero(lanes.facility == first)
            if np.array_equal(lanes.params[rows], lanes.params[twin]):
                out[rows] = out[twin]
                continue
        p, day0 = lanes.params[rows], start_day + first_day
        _facility_events(out, rows, p, (fseed, fac.seed), day0, n_days, n_grid, grid_dt)
    return out


def _facility_events(
    out: NDArray[np.float64],
    rows: NDArray[np.intp],
    p: NDArray[np.float64],
    seeds: tuple[int, int],
    day0: int,
    n_days: int,
    n_grid: int,
    grid_dt: float,
) -> None:
    """Add one facility's events (its zone ``rows``, parameters ``p``) to ``out``.

    Days ``-1 .. n_days - 1`` from absolute day ``day0``: the random draws day by day (each
    day's own generator, in a fixed order), the arithmetic and the accumulation of all days
    at once, in day order (the same sums, term by term, as day by day).
    """
    nz = rows.size
    on = p[:, L.P_LON_H] * 3600.0
    photo = p[:, L.P_PHOTO_H] * 3600.0
    lam_day = DOOR_RATE_DAY_H * photo / 3600.0
    lam_night = DOOR_RATE_NIGHT_H * (86400.0 - photo) / 3600.0
    days = np.arange(-1, n_days)
    jitter, amp_u, door_z, door_u, door_d, door_night = [], [], [], [], [], []
    for d in days:
        rng = np.random.default_rng(np.random.SeedSequence([*seeds, 2, day0 + int(d) + 10**6]))
        jitter.append(rng.normal(0.0, 600.0, (nz, 3)))
        amp_u.append(rng.uniform(0.1, 0.3, (nz, 3)))
        z_day = np.repeat(np.arange(nz), rng.poisson(lam_day))
        z_night = np.repeat(np.arange(nz), rng.poisson(lam_night))
        door_z += [z_day, z_night]
        door_u += [rng.uniform(0.0, 1.0, z_day.size), rng.uniform(0.0, 1.0, z_night.size)]
        door_d.append(np.full(z_day.size + z_night.size, float(d)))
        door_night += [np.zeros(z_day.size, dtype=bool), np.ones(z_night.size, dtype=bool)]
    # irrigation pulses: (day, zone, event, grid offset)
    t_ev = (
        (days * 86400.0)[:, None, None]
        + on[:, None]
        + _IRR_FRACTIONS * photo[:, None]
        + np.stack(jitter)
    )
    amp = np.stack(amp_u) * p[:, L.P_E_DESIGN, None]
    offsets = np.arange(int(np.ceil(_IRR_LEN_S / grid_dt)) + 1)
    gi = np.ceil(t_ev / grid_dt).astype(np.int64)[..., None] + offsets
    lag = gi * grid_dt - t_ev[..., None]
    ok = (lag < _IRR_LEN_S) & (gi >= 0) & (gi < n_grid)
    lane = np.broadcast_to(rows[:, None, None], gi.shape)
    vals = np.broadcast_to(amp[..., None], gi.shape) * np.exp(-lag / _IRR_TAU_S)
    np.add.at(out[:, :, 0], (lane[ok].astype(np.intp), gi[ok].astype(np.intp)), vals[ok])
    # door openings, day by day: the lights-on ones, then the lights-off ones
    z = np.concatenate(door_z)
    u = np.concatenate(door_u)
    dd = np.concatenate(door_d) * 86400.0
    night = np.concatenate(door_night)
    t_door = np.where(
        night,
        dd + on[z] + photo[z] + u * (86400.0 - photo[z]),
        dd + on[z] + u * photo[z],
    )
    idx = np.rint(t_door / grid_dt).astype(np.int64)
    keep = (idx >= 0) & (idx < n_grid)
    np.add.at(
        out[:, :, 1], (rows[z[keep]].astype(np.intp), idx[keep].astype(np.intp)), DOOR_VENT_M_S
    )
