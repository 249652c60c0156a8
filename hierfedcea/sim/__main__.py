"""Demo: ``python -m hierfedcea.sim --out day.png``.

Builds the default fleet, evaluates the commissioning-default and the oracle controllers
over a day, prints a fleet metrics table and writes one facility's simulated day to the
``--out`` PNG (and, with ``--sensitivity-out``, the RMSE vs gain-scale figure).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence

import numpy as np
from rich.console import Console
from rich.table import Table

from hierfedcea.sim.closed_loop import evaluate
from hierfedcea.sim.fleet import HETEROGENEITY_LEVELS, make_fleet
from hierfedcea.sim.oracle import oracle_policy
from hierfedcea.sim.plots import plot_facility_day, plot_gain_sensitivity
from hierfedcea.sim.policies import default_policy


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo; returns the process exit code."""
    parser = argparse.ArgumentParser(prog="python -m hierfedcea.sim", description=__doc__)
    parser.add_argument("--out", required=True, help="PNG path of the simulated-day figure")
    parser.add_argument("--sensitivity-out", default=None, help="PNG of RMSE vs gain scale")
    parser.add_argument("--num-facilities", type=int, default=30)
    parser.add_argument("--heterogeneity", default="full", choices=list(HETEROGENEITY_LEVELS))
    parser.add_argument("--days", type=float, default=1.0)
    parser.add_argument("--start-day", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--facility", type=int, default=0, help="index of the plotted facility")
    args = parser.parse_args(argv)

    console = Console(width=150)
    fleet = make_fleet(args.num_facilities, args.heterogeneity, seed=args.seed)
    t0 = time.perf_counter()
    kw = {"days": args.days, "seed": args.seed, "start_day": args.start_day}
    base = evaluate(fleet, [default_policy(f) for f in fleet], **kw)
    best = evaluate(fleet, [oracle_policy(f) for f in fleet], **kw)
    wall = time.perf_counter() - t0

    table = Table(title=f"{len(fleet)} facilities, {args.days:g} day(s) from day "
                        f"{args.start_day}: commissioning default | oracle")  # fmt: skip
    for col in ("id", "crop", "zone", "equipment"):
        table.add_column(col)
    for col in ("RMSE kPa", "in band %", "overshoot %", "HVAC kWh/m2/d"):
        table.add_column(f"{col}\ndefault", justify="right")
        table.add_column(f"{col}\noracle", justify="right")
    for f, a, b in zip(fleet, base, best, strict=True):
        table.add_row(
            f.facility_id, f.crop, f.climate_zone, f.equipment.split("_")[0],
            f"{a.rmse_vpd_kpa:.3f}", f"{b.rmse_vpd_kpa:.3f}",
            f"{a.time_in_band_pct:.0f}", f"{b.time_in_band_pct:.0f}",
            f"{a.overshoot_pct:.0f}", f"{b.overshoot_pct:.0f}",
            f"{a.energy_kwh_m2_day:.2f}", f"{b.energy_kwh_m2_day:.2f}",
        )  # fmt: skip
    console.print(table)
    for name, recs in (("commissioning default", base), ("oracle", best)):
        rmse = np.array([r.rmse_vpd_kpa for r in recs])
        energy = np.array([r.energy_kwh_m2_day for r in recs])
        console.print(f"{name:>22}: fleet RMSE mean {rmse.mean():.3f} kPa, median "
                      f"{np.median(rmse):.3f}, worst {rmse.max():.3f}; HVAC {energy.mean():.2f} "
                      "kWh/m2/day")  # fmt: skip
    console.print(f"simulated {2 * len(fleet) * args.days:g} facility-days in {wall:.1f} s")
    fac = fleet[args.facility]
    out = plot_facility_day(fac, oracle_policy(fac), args.out, day=args.start_day, seed=args.seed)
    console.print(f"wrote {out}")
    if args.sensitivity_out:
        out = plot_gain_sensitivity(fleet, args.sensitivity_out, seed=args.seed,
                                    start_day=args.start_day)  # fmt: skip
        console.print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
