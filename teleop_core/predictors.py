"""The minimum-jerk profile (MATH.md, "Minimum-jerk predictor"): the model behind the vehicle's
bounded minimum-jerk predictor (:mod:`teleop_core.law` compiles :func:`profile`) and the bench's
random maneuvers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def profile(g: Any) -> Any:
    """``s(γ) = 10γ³ - 15γ⁴ + 6γ⁵`` (Flash & Hogan 1985; the paper's eq. mj), unclamped, of a
    float or an array: the one definition, which the law compiles for its predictor
    (``law._profile``) and :func:`min_jerk_profile` evaluates with numpy."""
    return g * g * g * (10.0 + g * (-15.0 + 6.0 * g))


def min_jerk_profile(gamma: ArrayLike) -> Array:
    """:func:`profile` of ``gamma`` as a float array."""
    out: Array = profile(np.asarray(gamma, dtype=np.float64))
    return out


def min_jerk(x1: ArrayLike, x2: ArrayLike, t1: ArrayLike, t2: ArrayLike, t: ArrayLike) -> Array:
    """The minimum-jerk movement from ``x1`` at ``t1`` to ``x2`` at ``t2``, evaluated at ``t``
    with ``γ`` clamped to [0, 1] (the paper's literal extrapolation past ``t2`` diverges)."""
    a, b = np.asarray(x1, dtype=np.float64), np.asarray(x2, dtype=np.float64)
    start, end = np.asarray(t1, dtype=np.float64), np.asarray(t2, dtype=np.float64)
    g = (np.asarray(t, dtype=np.float64) - start) / (end - start)
    out: Array = a + (b - a) * min_jerk_profile(np.minimum(np.maximum(g, 0.0), 1.0))
    return out
