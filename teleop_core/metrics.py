"""Response metrics exactly as BENCH.md defines them."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class ResponseMetrics:
    """Metrics of one response ``y(t)`` against its target."""

    final: float
    """Mean over the last 1 s."""
    settled: bool
    """Peak-to-peak over the last 2 s is at most 4% of ``|final|``."""
    settling_time_s: float | None
    """Earliest t after which ``|y - final| <= 2%·|final|`` for the rest of the run; None when
    not settled."""
    overshoot_pct: float
    """How far the response went past ``final`` in the target's direction, % of ``|final|``."""
    steady_state_error_pct: float
    iae: float
    """∫|y - target| dt."""

    def as_dict(self) -> dict[str, float | bool | None]:
        return asdict(self)


def response_metrics(y: ArrayLike, dt: float, target: float) -> ResponseMetrics:
    """Metrics of ``y`` sampled every ``dt`` from t = 0 (the step) for the whole run."""
    y = np.asarray(y, dtype=np.float64)
    if y.ndim != 1 or y.size == 0:
        raise ValueError("require a non-empty 1-D response")
    if dt <= 0:
        raise ValueError("require dt > 0")
    if target == 0:
        raise ValueError("require target != 0")
    n1 = max(1, min(y.size, round(1.0 / dt)))
    n2 = max(1, min(y.size, round(2.0 / dt)))
    final = float(np.mean(y[-n1:]))
    tail = y[-n2:]
    mag = abs(final)
    settled = bool(mag > 0 and float(np.ptp(tail)) <= 0.04 * mag)
    settling: float | None = None
    if settled:
        outside = np.flatnonzero(np.abs(y - final) > 0.02 * mag)
        settling = 0.0 if outside.size == 0 else float((outside[-1] + 1) * dt)
    # past the final value in the target's direction: for a positive target BENCH.md's
    # (max y - final)/|final|, for a negative one (a reverse step) its mirror image
    sign = 1.0 if target > 0 else -1.0
    overshoot = (float(np.max(sign * y)) - sign * final) / mag * 100.0 if mag > 0 else math.inf
    sse = abs(final - target) / abs(target) * 100.0
    iae = float(np.sum(np.abs(y - target)) * dt)
    return ResponseMetrics(final, settled, settling, overshoot, sse, iae)
