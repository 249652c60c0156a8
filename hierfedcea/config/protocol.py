"""The two testbed protocols, ``paper`` and ``credible``, and the parts they are made of.

A *protocol* is a named set of values for a few run-config keys (:data:`PRESETS`): how the
labels are made, which data a facility trains on, which features the model sees, the
training budget (lr, E, T; the credible one chosen by ``benchmarks/budget_sweep.py``) and
HierFedCEA's refinement rule (``docs/protocol.md`` compares them).
The top-level run-config key ``protocol`` selects one; every part stays its own key, so a
part can be switched on alone (``testbed.labels="tuned"`` under ``protocol="paper"``) or
one value of a protocol overridden (``training.lr=0.1`` under ``protocol="credible"``).

In Flower's flat ``run_config`` a governed key whose value is ``""`` takes the selected
protocol's value; :func:`sparse` writes ``""`` wherever a configuration's value equals its
protocol's, so switching ``protocol`` in a set of flat overrides switches every part that
was not set explicitly.  (A value set explicitly to exactly the protocol's own value is
indistinguishable from an inherited one: switching protocols then switches it too.)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hierfedcea.config.sections import require
from hierfedcea.sim.dataset import LABEL_MODES
from hierfedcea.sim.features import FEATURE_MODES

__all__ = [
    "DATA_MODES",
    "FEATURE_MODES",
    "GOVERNED_KEYS",
    "LABEL_MODES",
    "PRESETS",
    "PROTOCOLS",
    "TestbedConfig",
    "resolve",
    "sparse",
]

PROTOCOLS: tuple[str, ...] = ("paper", "credible")
#: ``data``: the window logged under the commissioning PI, or on-policy days (DAgger).
DATA_MODES: tuple[str, ...] = ("logged", "on-policy")

Scalar = bool | int | float | str

#: The value of every governed flat key under each protocol.
PRESETS: Mapping[str, Mapping[str, Scalar]] = {
    "paper": {
        "num-server-rounds": 100,
        "testbed.labels": "simc",
        "testbed.data": "logged",
        "testbed.features": "paper",
        "training.lr": 0.01,
        "training.local-steps": 5,
        "aggregation.refinement": "paper",
    },
    "credible": {
        "num-server-rounds": 60,
        "testbed.labels": "tuned",
        "testbed.data": "on-policy",
        "testbed.features": "integral-action",
        "training.lr": 0.2,
        "training.local-steps": 5,
        "aggregation.refinement": "smoothed",
    },
}
GOVERNED_KEYS: tuple[str, ...] = tuple(PRESETS["paper"])


@dataclass(frozen=True)
class TestbedConfig:
    """How a facility's training data are made (``docs/protocol.md``).

    Parameters
    ----------
    labels : str
        :data:`LABEL_MODES`: ``simc`` labels with the SIMC rule at the logged state (paper
        eq. 2 as the paper's reproduction does it); ``tuned`` with the oracle tuned in closed
        loop (:mod:`hierfedcea.sim.tuning`), independent of the logging controller.
    data : str
        :data:`DATA_MODES`: ``logged`` is the ``fleet.data-days`` window logged under the
        commissioning PI; ``on-policy`` adds, every round, the states of one simulated day
        under the model the facility received, relabelled by the oracle, and trains on the
        last ``window-days`` days (DAgger; the logged window fills it at the start).
    window_days : int
        Days in the on-policy sliding window (>= 1).
    features : str
        :data:`FEATURE_MODES`: ``paper`` (feature 6 the integrator I, kPa s) or
        ``integral-action`` (feature 6 ``Ki I``, the actuator load the integrator carries).
    """

    labels: str = "simc"
    data: str = "logged"
    window_days: int = 10
    features: str = "paper"

    def __post_init__(self) -> None:
        require(
            self.labels in LABEL_MODES,
            f"testbed.labels must be one of {LABEL_MODES}. Found {self.labels!r}",
        )
        require(
            self.data in DATA_MODES,
            f"testbed.data must be one of {DATA_MODES}. Found {self.data!r}",
        )
        require(
            isinstance(self.window_days, int) and self.window_days >= 1,
            f"testbed.window-days must be an int >= 1. Found {self.window_days!r}",
        )
        require(
            self.features in FEATURE_MODES,
            f"testbed.features must be one of {FEATURE_MODES}. Found {self.features!r}",
        )


def _protocol(flat: Mapping[str, Any]) -> str:
    name = flat.get("protocol", "paper")
    name = "paper" if name in ("", None) else name
    require(name in PROTOCOLS, f"protocol must be one of {PROTOCOLS}. Found {name!r}")
    return str(name)


def resolve(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``flat`` with every governed key that is ``""`` or missing set to its protocol's value."""
    preset = PRESETS[_protocol(flat)]
    out = dict(flat)
    for key in GOVERNED_KEYS:
        if out.get(key, "") == "":
            out[key] = preset[key]
    return out


def sparse(flat: Mapping[str, Any]) -> dict[str, Any]:
    """``flat`` with every governed value equal to its protocol's replaced by ``""``."""
    preset = PRESETS[_protocol(flat)]
    out = dict(flat)
    for key in GOVERNED_KEYS:
        value = out.get(key)
        if key in out and type(value) is type(preset[key]) and value == preset[key]:
            out[key] = ""
    return out
