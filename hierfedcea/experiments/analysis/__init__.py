"""One analysis per experiment: run outputs in, a :class:`Summary` of tables and curves out.

The analyses only read outputs (:class:`hierfedcea.experiments.collect.Outputs`) and do the
statistics (:mod:`hierfedcea.experiments.stats`); the report draws and compares with the
paper (:mod:`hierfedcea.experiments.report`).
"""

from __future__ import annotations

from collections.abc import Callable

from hierfedcea.experiments.analysis.coldstart import analyze_coldstart
from hierfedcea.experiments.analysis.common import Summary
from hierfedcea.experiments.analysis.robustness import (
    analyze_ablations,
    analyze_byzantine,
    analyze_communication,
)
from hierfedcea.experiments.analysis.sweeps import analyze_heterogeneity, analyze_privacy
from hierfedcea.experiments.analysis.table2 import analyze_table2
from hierfedcea.experiments.collect import Outputs

__all__ = ["ANALYSES", "Summary"]

#: The analysis of each experiment, by experiment name.
ANALYSES: dict[str, Callable[[Outputs, str], Summary]] = {
    "table2": analyze_table2,
    "heterogeneity": analyze_heterogeneity,
    "privacy": analyze_privacy,
    "coldstart": analyze_coldstart,
    "communication": analyze_communication,
    "byzantine": analyze_byzantine,
    "ablations": analyze_ablations,
}
