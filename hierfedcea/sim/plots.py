"""Figures of the simulator: one facility's simulated day, and tracking vs gain scale.

Both draw with matplotlib's object API on an Agg canvas (no pyplot state, no global
backend switch) and write a PNG.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim.closed_loop import evaluate, simulate
from hierfedcea.sim.fleet import Facility
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.policies import ScaledPolicy, default_policy

__all__ = ["plot_facility_day", "plot_gain_sensitivity"]

FloatArray = NDArray[np.float64]
Policy = Callable[[ArrayLike], FloatArray]
DEFAULT_SCALES = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0)


def _save(fig: Figure, path: str | Path) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    fig.savefig(out, dpi=fig.dpi)
    return out


def plot_facility_day(
    facility: Facility,
    policy: Policy,
    path: str | Path,
    *,
    day: int = 0,
    seed: int = 0,
    zone: int = 0,
    days: float = 1.0,
) -> Path:
    """Render ``days`` of ``facility`` under ``policy`` to a PNG at ``path``.

    Panels: air VPD of every zone with the target and tolerance band (zone ``zone`` in
    bold); air temperature, set point and RH; actuator outputs; HVAC and lamp power with
    the day's energy.  Returns the written path.
    """
    if not 0 <= zone < facility.num_zones:
        raise ConfigError(f"zone must be in [0, {facility.num_zones}). Found {zone!r}")
    res = simulate([facility], [policy], days=days, seed=seed, start_day=day, trace_every_s=60.0)
    assert res.traces is not None
    tr = res.traces
    rec = res.records[0]
    hours = tr.channel("t_s")[zone] / 3600.0
    crop = facility.crop_params
    fig = Figure(figsize=(10, 9.5), dpi=90, layout="constrained")
    ax_vpd, ax_t, ax_act, ax_pow = fig.subplots(4, 1, sharex=True)

    target = tr.channel("target")[zone]
    ax_vpd.fill_between(hours, target - crop.vpd_tol_kpa, target + crop.vpd_tol_kpa,
                        color="tab:green", alpha=0.15, label="target +- tolerance")  # fmt: skip
    ax_vpd.plot(hours, target, color="tab:green", lw=1.2, label="target")
    vpd = tr.channel("vpd")
    for z in range(facility.num_zones):
        if z != zone:
            ax_vpd.plot(hours, vpd[z], color="0.6", lw=0.5, alpha=0.6)
    ax_vpd.plot(hours, vpd[zone], color="tab:blue", lw=1.3, label=f"air VPD, zone {zone}")
    ax_vpd.set_ylabel("VPD (kPa)")
    ax_vpd.legend(loc="upper right", fontsize=8, ncol=3)
    ax_vpd.set_title(
        f"{facility.facility_id}: {facility.crop} ({facility.crop_family}), zone "
        f"{facility.climate_zone}, {facility.equipment} - RMSE {rec.rmse_vpd_kpa:.3f} kPa, "
        f"in band {rec.time_in_band_pct:.0f} %, HVAC {rec.energy_kwh_m2_day:.2f} kWh/m2/day",
        fontsize=9,
    )

    ax_t.plot(hours, tr.channel("t_air")[zone], color="tab:red", lw=1.1, label="air T")
    ax_t.plot(hours, tr.channel("t_leaf")[zone], color="tab:orange", lw=0.8, label="leaf T")
    ax_t.plot(hours, tr.channel("t_out")[zone], color="tab:purple", lw=0.8, label="outdoor T")
    ax_t.set_ylabel("T (degC)")
    ax_rh = ax_t.twinx()
    ax_rh.plot(hours, tr.channel("rh")[zone], color="tab:cyan", lw=0.9, label="RH")
    ax_rh.set_ylabel("RH (%)")
    lines = ax_t.get_lines() + ax_rh.get_lines()
    ax_t.legend(lines, [ln.get_label() for ln in lines], loc="upper right", fontsize=8, ncol=4)

    ax_act.plot(hours, tr.channel("u")[zone], color="k", lw=0.8, label="VPD-loop output u")
    ax_act.plot(hours, tr.channel("y_dehum")[zone], lw=1.0, label="dehumidifier")
    ax_act.plot(hours, tr.channel("y_vent")[zone], lw=1.0, label="vents")
    ax_act.plot(hours, tr.channel("y_humid")[zone], lw=1.0, label="humidifier / fog")
    ax_act.set_ylabel("output (-)")
    ax_act.set_ylim(-1.05, 1.05)
    ax_act.legend(loc="upper right", fontsize=8, ncol=4)

    p_hvac = tr.channel("p_hvac")[zone]
    ax_pow.plot(hours, p_hvac, color="tab:brown", lw=1.0, label="HVAC electricity / fuel")
    ax_pow.plot(hours, tr.channel("p_light")[zone], color="gold", lw=1.0, label="lamps")
    ax_pow.plot(hours, tr.channel("q_sens")[zone], color="tab:gray", lw=0.8, label="sensible heat")
    ax_pow.set_ylabel("W m-2")
    ax_pow.set_xlabel(f"hour (solar time) from day {day}")
    ax_pow.legend(loc="upper right", fontsize=8, ncol=3)
    return _save(fig, path)


def plot_gain_sensitivity(
    facilities: Sequence[Facility],
    path: str | Path,
    *,
    scales: Sequence[float] = DEFAULT_SCALES,
    days: float = 1.0,
    seed: int = 0,
    start_day: int = 100,
) -> Path:
    """Closed-loop VPD RMSE vs a uniform scale of the oracle's gains, to a PNG at ``path``.

    One thin line per facility (greenhouses dashed), the fleet median in bold, and each
    facility's commissioning default as a reference level.  Returns the written path.
    """
    facs = list(facilities)
    if not facs:
        raise ConfigError("plot_gain_sensitivity needs at least one facility")
    sc = np.asarray(scales, dtype=np.float64)
    if sc.ndim != 1 or sc.size < 2 or np.any(sc <= 0):
        raise ConfigError(f"scales must be >= 2 positive factors. Found {scales!r}")
    rmse = np.array([
        [r.rmse_vpd_kpa for r in evaluate(
            facs, [ScaledPolicy.uniform(oracle_policy(f), float(s)) for f in facs],
            days=days, seed=seed, start_day=start_day)]
        for s in sc
    ])  # fmt: skip
    base = evaluate(facs, [default_policy(f) for f in facs], days=days, seed=seed,
                    start_day=start_day)  # fmt: skip
    default = np.array([r.rmse_vpd_kpa for r in base])
    fig = Figure(figsize=(7.5, 5), dpi=100, layout="constrained")
    ax = fig.subplots()
    for i, f in enumerate(facs):
        ax.plot(sc, rmse[:, i], lw=0.7, alpha=0.55,
                ls="--" if f.facility_type == "greenhouse" else "-")  # fmt: skip
    ax.plot(sc, np.median(rmse, axis=1), color="k", lw=2.5, label="fleet median (oracle x scale)")
    ax.axhline(float(np.median(default)), color="tab:red", ls=":", lw=2,
               label="fleet median, commissioning default")  # fmt: skip
    ax.axvline(1.0, color="0.4", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.minorticks_off()
    ax.set_xticks(sc, [f"{s:g}" for s in sc])
    yt = [t for t in (0.01, 0.02, 0.03, 0.05, 0.07, 0.1, 0.15, 0.2, 0.3, 0.5, 1.0, 2.0)
          if rmse.min() / 1.2 <= t <= rmse.max() * 1.2]  # fmt: skip
    ax.set_yticks(yt, [f"{t:g}" for t in yt])
    ax.set_xlabel("gain scale (x oracle: Kp, Ki, Kd)")
    ax.set_ylabel("VPD RMSE (kPa)")
    ax.set_title(f"{len(facs)} facilities, {days:g} day(s) from day {start_day}; "
                 "dashed: greenhouses", fontsize=10)  # fmt: skip
    ax.legend(fontsize=9)
    return _save(fig, path)
