"""Operator models for the bench and the scripted live runs (BENCH.md, MATH.md).

* step: ``x_o = step`` from t = 0 (the paper's simulation);
* tracking: a PI speed tracker on the speed the operator sees, with conditional integration;
* maneuver: a random sequence of minimum-jerk movements with rests in between, sampled and held
  like an input device.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.jit import jit
from teleop_core.predictors import min_jerk

Array = NDArray[np.float64]


@jit
def pi_row(
    integral: Array, i: int, kp: float, ki: float, e: float, ff: float, dt: float
) -> float:  # pragma: no cover - compiled
    """``clip(ff + Kp e + Ki ∫e, -1, 1)`` for element ``i`` of the operator models' speed PI,
    its ``integral[i]`` advanced by ``e dt`` unless the output is saturated and ``e`` pushes it
    further (conditional integration); ``ff`` a feed-forward (0: none). The bench's tracker,
    the scripted live runs' tracker and the course driver's throttle all run this."""
    trial = integral[i] + e * dt
    x = ff + kp * e + ki * trial
    if not ((x > 1.0 and e > 0) or (x < -1.0 and e < 0)):
        integral[i] = trial
    out: float = min(max(ff + kp * e + ki * integral[i], -1.0), 1.0)
    return out


@jit
def pi_steps(
    integral: Array, kp: Array, ki: Array, e: Array, ff: Array, dt: float, out: Array
) -> None:  # pragma: no cover - compiled
    """:func:`pi_row` for every element."""
    for i in range(out.shape[0]):
        out[i] = pi_row(integral, i, kp[i], ki[i], e[i], ff[i], dt)


class PITracker:
    """PI speed tracker ``x_o = clip(Kp e + Ki ∫e, -1, 1)``, ``e = v* - y_seen``, for ``B``
    operators. While the output is saturated and ``e`` pushes it further, it does not integrate.
    """

    def __init__(self, kp: ArrayLike, ki: ArrayLike, target: ArrayLike, batch: int) -> None:
        self.kp = np.broadcast_to(np.asarray(kp, dtype=np.float64), (batch,)).copy()
        self.ki = np.broadcast_to(np.asarray(ki, dtype=np.float64), (batch,)).copy()
        self.target = np.broadcast_to(np.asarray(target, dtype=np.float64), (batch,)).copy()
        self.integral = np.zeros(batch)

    def reset(self) -> None:
        self.integral[:] = 0.0

    def command(self, y_seen: ArrayLike, dt: float) -> Array:
        e = self.target - np.asarray(y_seen, dtype=np.float64)
        out = np.empty_like(self.integral)
        pi_steps(self.integral, self.kp, self.ki, e, np.zeros_like(e), dt, out)
        return out


@dataclass(frozen=True)
class ManeuverParams:
    """Random minimum-jerk maneuvers: durations, amplitudes (normalized), rests, sampling, s."""

    min_duration_s: float = 0.4
    max_duration_s: float = 1.2
    max_amplitude: float = 0.8
    min_rest_s: float = 0.2
    max_rest_s: float = 1.0
    sample_s: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"require {f.name} > 0 and finite, got {v!r}")
        if self.min_duration_s > self.max_duration_s:
            raise ValueError("require min_duration_s <= max_duration_s")
        if self.min_rest_s > self.max_rest_s:
            raise ValueError("require min_rest_s <= max_rest_s")
        if self.max_amplitude > 1.0:
            raise ValueError("require max_amplitude <= 1")


def maneuver_command(
    duration_s: float, dt: float, p: ManeuverParams, rng: np.random.Generator
) -> Array:
    """A maneuver sampled every ``dt`` for ``duration_s``: ``(n,)`` normalized commands.

    Starts at rest at 0; each movement goes from the current value to a target drawn uniformly in
    ``±max_amplitude`` along a minimum-jerk profile; the input device samples it every
    ``sample_s`` and holds the value in between.
    """
    n = round(duration_s / dt)
    t = np.arange(n) * dt
    held = np.floor(t / p.sample_s + 1e-9) * p.sample_s
    x = np.zeros(n)
    start, value = 0.0, 0.0
    while start < duration_s:
        start += rng.uniform(p.min_rest_s, p.max_rest_s)
        length = rng.uniform(p.min_duration_s, p.max_duration_s)
        target = rng.uniform(-p.max_amplitude, p.max_amplitude)
        after = held >= start
        x[after] = min_jerk(value, target, start, start + length, held[after])
        start, value = start + length, target
    return x
