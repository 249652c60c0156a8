"""The physics-based CEA fleet simulator of hierfedcea (paper section VII-A).

A fleet of facilities (:func:`make_fleet`: crops, climate zones, equipment, greenhouse or
indoor), each with 10 climate zones whose thermal and humidity balances, transpiration,
leaf temperature, CO2, lamps, weather and disturbances are simulated every 10 s under a
VPD cascade PID whose gains come from a *policy* (features (n, 7) -> gains (n, 3)).

Main entry points:

* :func:`make_fleet`, :func:`make_facility` - the facilities;
* :func:`evaluate` / :func:`simulate` - closed-loop metrics (and traces) of many
  facilities at once, numba-accelerated;
* :func:`oracle_policy`, :func:`default_policy`, :class:`FixedGainPolicy`,
  :class:`MLPPolicy`, :class:`ScaledPolicy` - policies;
* :func:`tuned_oracle` - the SIMC oracle with per-facility multipliers tuned in closed loop
  (:mod:`hierfedcea.sim.tuning`, cached on disk);
* :func:`make_dataset`, :func:`reference_dataset` - training data and the server's
  physics reference set;
* :mod:`hierfedcea.sim.features` - the 7 features, 3 gains and their scaling;
* :func:`saturation_vapor_pressure_kpa`, :func:`vpd_kpa` and :mod:`hierfedcea.sim.psychro`.

See docs/simulator.md for the equations, parameters and verification.
"""

from __future__ import annotations

from hierfedcea.sim.closed_loop import evaluate, simulate
from hierfedcea.sim.crops import CROP_FAMILIES, CROPS, Crop
from hierfedcea.sim.dataset import Dataset, make_dataset, reference_dataset
from hierfedcea.sim.equipment import EQUIPMENT, FACILITY_TYPES, Equipment
from hierfedcea.sim.features import (
    FEATURE_NAMES,
    FEATURE_UNITS,
    GAIN_NAMES,
    GAIN_UNITS,
    scale_features,
    scale_gains,
    unscale_gains,
)
from hierfedcea.sim.fleet import HETEROGENEITY_LEVELS, Facility, make_facility, make_fleet
from hierfedcea.sim.oracle import OraclePolicy, oracle_policy
from hierfedcea.sim.policies import (
    FixedGainPolicy,
    MLPPolicy,
    Policy,
    ScaledPolicy,
    default_policy,
)
from hierfedcea.sim.psychro import (
    dew_point_c,
    humidity_ratio_from_vapor_pressure,
    leaf_vpd_kpa,
    saturation_vapor_pressure_kpa,
    vapor_pressure_kpa,
    vpd_kpa,
)
from hierfedcea.sim.results import FacilityMetrics, SimulationResult, Traces
from hierfedcea.sim.tuning import oracle_labels, tuned_oracle
from hierfedcea.sim.weather import CLIMATE_ZONES, ClimateZone, weather_series

__all__ = [
    "CLIMATE_ZONES",
    "CROPS",
    "CROP_FAMILIES",
    "EQUIPMENT",
    "FACILITY_TYPES",
    "FEATURE_NAMES",
    "FEATURE_UNITS",
    "GAIN_NAMES",
    "GAIN_UNITS",
    "HETEROGENEITY_LEVELS",
    "ClimateZone",
    "Crop",
    "Dataset",
    "Equipment",
    "Facility",
    "FacilityMetrics",
    "FixedGainPolicy",
    "MLPPolicy",
    "OraclePolicy",
    "Policy",
    "ScaledPolicy",
    "SimulationResult",
    "Traces",
    "default_policy",
    "dew_point_c",
    "evaluate",
    "humidity_ratio_from_vapor_pressure",
    "leaf_vpd_kpa",
    "make_dataset",
    "make_facility",
    "make_fleet",
    "oracle_labels",
    "oracle_policy",
    "reference_dataset",
    "saturation_vapor_pressure_kpa",
    "scale_features",
    "scale_gains",
    "simulate",
    "tuned_oracle",
    "unscale_gains",
    "vapor_pressure_kpa",
    "vpd_kpa",
    "weather_series",
]
