"""The 7 features of the PID auto-tuning MLP, the 3 gains, and their fixed affine scaling.

Features, in this order (paper eq. 1; ``e_VPD = VPD_target - VPD_measured``):

=====  ===============  =================  ======  =====
index  name             unit               centre  scale
=====  ===============  =================  ======  =====
0      ``t_air``        degC               22      5
1      ``rh``           % (0-100)          65      15
2      ``t_leaf``       degC               22      5
3      ``co2``          ppm                800     400
4      ``ppfd``         umol m-2 s-1       300     300
5      ``e_vpd``        kPa                0       0.15
6      ``int_e_vpd``    kPa s              1000    1500
=====  ===============  =================  ======  =====

Gains of the VPD loop ``u = Kp e + Ki int(e) dt - Kd d(VPD_meas)/dt``, with ``u`` the
moisture-actuator command in [-1, 1] (+1 full dehumidification, -1 full humidification):

=====  ======  ============  ======  =====
index  name    unit          centre  scale
=====  ======  ============  ======  =====
0      ``kp``  kPa-1         7       7
1      ``ki``  kPa-1 s-1     0.009   0.013
2      ``kd``  s kPa-1       900     700
=====  ======  ============  ======  =====

Feature modes (:data:`FEATURE_MODES`): ``"paper"`` is the table above.  ``"integral-action"``
replaces feature 6 by the integral action ``Ki I`` of the VPD loop (dimensionless, the part
of the actuator command the integrator carries, ``|Ki I| <= 1``), centre
:data:`INTEGRAL_ACTION_CENTER`, scale :data:`INTEGRAL_ACTION_SCALE`.  At steady state
``Ki I`` is the load the actuator must carry whatever the gains, so it does not depend on
the controller that logged the data, where the integrator ``I`` itself scales with ``1 / Ki``
(measured in ``docs/simulator.md``).  The compiled kernel keeps the paper's scaling;
:func:`kernel_first_layer` folds a mode's scaling of feature 6 into the first layer.

Scaled value = (value - centre) / scale.  The centres and scales are the rounded mean and
standard deviation of the features and of the oracle gains over the default 30-facility
full-heterogeneity fleet run by its incumbent (commissioning-default) controllers on days
0, 100, 200 and 300 (measured: Kp 6.9 +- 6.6, Ki 0.0094 +- 0.0128, Kd 908 +- 705; the tails
are long, the 95th percentiles are 17.6, 0.028 and 2000), so scaled features and gains are
O(1).  The scaling is fixed: it never depends on the data seen in training.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hierfedcea.errors import ConfigError

__all__ = [
    "FEATURE_CENTER",
    "FEATURE_MODES",
    "FEATURE_NAMES",
    "FEATURE_SCALE",
    "FEATURE_UNITS",
    "GAIN_CENTER",
    "GAIN_MAX",
    "GAIN_NAMES",
    "GAIN_SCALE",
    "GAIN_UNITS",
    "INTEGRAL_ACTION_CENTER",
    "INTEGRAL_ACTION_SCALE",
    "check_feature_mode",
    "check_features",
    "feature_center",
    "feature_scale",
    "kernel_first_layer",
    "scale_features",
    "scale_gains",
    "unscale_gains",
]

FEATURE_NAMES: tuple[str, ...] = ("t_air", "rh", "t_leaf", "co2", "ppfd", "e_vpd", "int_e_vpd")
FEATURE_UNITS: tuple[str, ...] = ("degC", "%", "degC", "ppm", "umol m-2 s-1", "kPa", "kPa s")
FEATURE_CENTER = np.array([22.0, 65.0, 22.0, 800.0, 300.0, 0.0, 1000.0])
FEATURE_SCALE = np.array([5.0, 15.0, 5.0, 400.0, 300.0, 0.15, 1500.0])

#: Feature modes: the paper's 7 features, or feature 6 replaced by the integral action.
FEATURE_MODES: tuple[str, ...] = ("paper", "integral-action")
#: Centre and scale of the integral action Ki I (dimensionless): the rounded mean and standard
#: deviation over the default fleet's operating points (days 0, 100, 200, 300, under the
#: commissioning default and the SIMC oracle: 0.46 +- 0.33, 5th-95th percentile -0.01-0.92).
INTEGRAL_ACTION_CENTER = 0.45
INTEGRAL_ACTION_SCALE = 0.33

GAIN_NAMES: tuple[str, ...] = ("kp", "ki", "kd")
GAIN_UNITS: tuple[str, ...] = ("kPa-1", "kPa-1 s-1", "s kPa-1")
GAIN_CENTER = np.array([7.0, 9.0e-3, 900.0])
GAIN_SCALE = np.array([7.0, 1.3e-2, 700.0])
#: Gains applied in closed loop are clipped to [0, GAIN_MAX] (negative gains make no sense).
GAIN_MAX = np.array([200.0, 1.0, 50000.0])

FloatArray = NDArray[np.float64]


def _check_matrix(x: ArrayLike, names: tuple[str, ...], what: str) -> FloatArray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise ConfigError(f"{what} must have shape (n, {len(names)}). Found shape {arr.shape}")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise ConfigError(
            f"{what[:-1]} {names[col]!r} (column {col}) must be finite. "
            f"Found {float(arr[row, col])!r} in row {row}"
        )
    return arr


def check_features(x: ArrayLike) -> FloatArray:
    """Return ``x`` as a float64 (n, 7) array; raise ConfigError on bad shape or NaN/Inf.

    The error names the offending feature and the first bad value.
    """
    return _check_matrix(x, FEATURE_NAMES, "features")


def check_feature_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`FEATURE_MODES`, else raise ConfigError."""
    if mode not in FEATURE_MODES:
        raise ConfigError(f"feature mode must be one of {FEATURE_MODES}. Found {mode!r}")
    return mode


def feature_center(mode: str = "paper") -> FloatArray:
    """The (7,) centres of the features of ``mode``."""
    out = FEATURE_CENTER.copy()
    if check_feature_mode(mode) == "integral-action":
        out[6] = INTEGRAL_ACTION_CENTER
    return out


def feature_scale(mode: str = "paper") -> FloatArray:
    """The (7,) scales of the features of ``mode``."""
    out = FEATURE_SCALE.copy()
    if check_feature_mode(mode) == "integral-action":
        out[6] = INTEGRAL_ACTION_SCALE
    return out


def scale_features(x: ArrayLike, mode: str = "paper") -> FloatArray:
    """Scaled features (x - centre) / scale of a physical (n, 7) array of feature ``mode``."""
    return np.asarray(
        (check_features(x) - feature_center(mode)) / feature_scale(mode), dtype=np.float64
    )


def kernel_first_layer(
    W1: ArrayLike, b1: ArrayLike, mode: str = "paper"
) -> tuple[FloatArray, FloatArray]:
    """First layer (W1 (3, 7), b1 (3,)) of a ``mode`` model rewritten for the paper's scaling.

    The compiled kernel scales every feature with :data:`FEATURE_CENTER` and
    :data:`FEATURE_SCALE`; a model trained on ``mode``'s scaling of feature 6 gives the same
    hidden pre-activations with ``W1'[:, 6] = W1[:, 6] S / s`` and
    ``b1' = b1 + W1[:, 6] (C - c) / s`` (``C, S`` the paper's, ``c, s`` the mode's centre and
    scale of feature 6).  Identity for ``"paper"``.
    """
    w = np.array(W1, dtype=np.float64)
    b = np.array(b1, dtype=np.float64)
    c, sc = feature_center(mode)[6], feature_scale(mode)[6]
    b = b + w[:, 6] * (FEATURE_CENTER[6] - c) / sc
    w[:, 6] = w[:, 6] * FEATURE_SCALE[6] / sc
    return w, b


def scale_gains(y: ArrayLike) -> FloatArray:
    """Scaled gains (y - GAIN_CENTER) / GAIN_SCALE of physical (n, 3) gains [Kp, Ki, Kd]."""
    return np.asarray(
        (_check_matrix(y, GAIN_NAMES, "gains") - GAIN_CENTER) / GAIN_SCALE, dtype=np.float64
    )


def unscale_gains(ys: ArrayLike) -> FloatArray:
    """Physical gains ys * GAIN_SCALE + GAIN_CENTER of scaled (n, 3) gains (no clipping)."""
    return np.asarray(
        _check_matrix(ys, GAIN_NAMES, "scaled gains") * GAIN_SCALE + GAIN_CENTER, dtype=np.float64
    )
