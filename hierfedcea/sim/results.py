"""Closed-loop results: per-facility metric records, time-series traces, the whole run.

Metrics (after a warm-up of ``min(warmup_s, days / 4)`` that lets integrators settle) are
pooled over the zones of a facility:

* ``rmse_vpd_kpa``: root mean square of VPD_true - VPD_target over all 10-s samples;
* ``std_vpd_kpa``: standard deviation of that error (the VPD stability sigma_VPD);
* ``overshoot_pct``: at every step of the VPD target (lights on/off), the peak excursion of
  the true VPD beyond the new target, in the direction of the step, over the following
  2 h (or until the next step), as % of the step size, averaged over steps and zones;
* ``energy_kwh_m2_day``: HVAC energy (cooling and heating electricity or fuel,
  dehumidifier, humidifier, fans) per m2 floor per day; lamps are reported apart.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hierfedcea.errors import ConfigError
from hierfedcea.sim import layout as L  # noqa: N812  (L.P_..., L.S_...: the layout's names)
from hierfedcea.sim.fleet import Facility
from hierfedcea.sim.plant import DT_S, Lanes

__all__ = ["FacilityMetrics", "SimulationResult", "Traces", "facility_records"]

FloatArray = NDArray[np.float64]
_J_PER_KWH = 3.6e6


@dataclasses.dataclass(frozen=True)
class FacilityMetrics:
    """Closed-loop metrics of one facility (pooled over its zones; see module docstring)."""

    facility_id: str
    crop: str
    crop_family: str
    climate_zone: str
    equipment: str
    days: float
    rmse_vpd_kpa: float
    std_vpd_kpa: float
    mae_vpd_kpa: float
    bias_vpd_kpa: float
    overshoot_pct: float
    time_in_band_pct: float
    energy_kwh_m2_day: float
    cooling_kwh_m2_day: float
    heating_kwh_m2_day: float
    dehum_kwh_m2_day: float
    humid_kwh_m2_day: float
    fan_kwh_m2_day: float
    lights_kwh_m2_day: float
    transpiration_l_m2_day: float
    mean_leaf_vpd_kpa: float
    saturated_pct: float
    rmse_t_c: float
    n_setpoint_steps: int

    def as_dict(self) -> dict[str, Any]:
        """The record as a plain dict."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Traces:
    """Time series of every lane: ``data[lane, sample, channel]`` (``layout.TRACE_NAMES``)."""

    data: FloatArray
    facility: NDArray[np.int64]
    zone: NDArray[np.int64]
    names: tuple[str, ...] = L.TRACE_NAMES

    def channel(self, name: str) -> FloatArray:
        """(n_lanes, n_samples) of one channel."""
        if name not in self.names:
            raise ConfigError(f"unknown trace channel {name!r}; known: {self.names}")
        return np.asarray(self.data[:, :, self.names.index(name)])

    def for_facility(self, index: int) -> FloatArray:
        """(n_zones, n_samples, n_channels) of facility ``index``."""
        return np.asarray(self.data[self.facility == index])


@dataclasses.dataclass(frozen=True)
class SimulationResult:
    """Everything a run produced: records, optional traces, per-lane ledger and states."""

    records: tuple[FacilityMetrics, ...]
    traces: Traces | None
    ledger: FloatArray  # (n_lanes, N_LEDGER), J m-2 over the whole run
    state0: FloatArray  # (n_lanes, N_STATE)
    state: FloatArray  # (n_lanes, N_STATE) at the end
    lanes: Lanes


def facility_records(
    facs: tuple[Facility, ...], lanes: Lanes, M: FloatArray, days: float
) -> list[FacilityMetrics]:
    """One record per facility from the per-lane metric accumulators ``M`` (n_lanes, N_METRIC)."""
    out = []
    for i, f in enumerate(facs):
        m = M[lanes.facility == i].sum(axis=0)
        nz = int((lanes.facility == i).sum())
        n = max(m[L.M_N], 1.0)
        mean = m[L.M_SE] / n
        per_day = (
            1.0 / (nz * (m[L.M_N] / nz) * DT_S / 86400.0) / _J_PER_KWH if m[L.M_N] > 0 else 0.0
        )
        e = {
            key: m[col] * per_day
            for key, col in (
                ("cool", L.M_E_COOL),
                ("heat", L.M_E_HEAT),
                ("dehum", L.M_E_DEH),
                ("humid", L.M_E_HUM),
                ("fan", L.M_E_FAN),
                ("light", L.M_E_LIGHT),
            )
        }
        out.append(
            FacilityMetrics(
                facility_id=f.facility_id,
                crop=f.crop,
                crop_family=f.crop_family,
                climate_zone=f.climate_zone,
                equipment=f.equipment,
                days=float(days),
                rmse_vpd_kpa=float(np.sqrt(m[L.M_SE2] / n)),
                std_vpd_kpa=float(np.sqrt(max(m[L.M_SE2] / n - mean * mean, 0.0))),
                mae_vpd_kpa=float(m[L.M_SAE] / n),
                bias_vpd_kpa=float(mean),
                overshoot_pct=float(m[L.M_OS_SUM] / m[L.M_OS_N])
                if m[L.M_OS_N] > 0
                else float("nan"),
                time_in_band_pct=float(100.0 * m[L.M_INB] / n),
                energy_kwh_m2_day=float(e["cool"] + e["heat"] + e["dehum"] + e["humid"] + e["fan"]),
                cooling_kwh_m2_day=float(e["cool"]),
                heating_kwh_m2_day=float(e["heat"]),
                dehum_kwh_m2_day=float(e["dehum"]),
                humid_kwh_m2_day=float(e["humid"]),
                fan_kwh_m2_day=float(e["fan"]),
                lights_kwh_m2_day=float(e["light"]),
                transpiration_l_m2_day=float(m[L.M_TRANSP] * per_day * _J_PER_KWH),
                mean_leaf_vpd_kpa=float(m[L.M_LVPD] / n),
                saturated_pct=float(100.0 * m[L.M_SAT] / n),
                rmse_t_c=float(np.sqrt(m[L.M_TERR2] / n)),
                n_setpoint_steps=int(m[L.M_OS_N]),
            )
        )
    return out
