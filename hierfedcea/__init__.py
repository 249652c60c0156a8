"""hierfedcea: hierarchical, privacy-preserving federated PID auto-tuning for CEA facilities.

A Flower plugin: the :class:`~hierfedcea.strategies.HierFedCEA` strategy, a simulated-facility
ClientApp, a physics-based CEA fleet simulator (:mod:`hierfedcea.sim`) and tiered DP-SGD with
honest accounting (:mod:`hierfedcea.privacy`).
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__"]
