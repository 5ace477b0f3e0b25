"""The car's planar pose in the world, integrated from its speed and yaw rate (docs/course.md).

The vehicle model (:mod:`teleop_core.vehicle`) gives the speed ``v`` (m/s) and, through the
kinematic bicycle, the yaw rate ``ω = v tan(δ)/L`` (rad/s) of the rear-axle reference point.
The pose follows the same explicit Euler over the same ``dt``:

    x' = x + v cos(ψ) dt,   y' = y + v sin(ψ) dt,   ψ' = ψ + ω dt

with ``v``, ``ω`` and ``ψ`` all taken at the start of the step, i.e. from the car's measurement
*before* the plant steps (speed, and :func:`teleop_core.vehicle.yaw_rate`). The heading is not
wrapped (it counts turns), so a lap's net rotation is readable from it.

The same integration applied to delayed feedback ``(speed, yaw rate)`` gives the pose an
operator *sees*: :func:`integrate_path` does it for a whole series at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.jit import jit

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Pose:
    """Poses of ``B`` cars: ``x``, ``y`` (m) and ``heading`` (rad, unwrapped, 0 along +x,
    counter-clockwise positive), each ``(B,)``."""

    x: Array
    y: Array
    heading: Array

    @staticmethod
    def of(x: ArrayLike, y: ArrayLike, heading: ArrayLike, batch: int | None = None) -> Pose:
        """Poses from scalars or ``(B,)`` arrays, broadcast to ``batch`` if given."""
        arrs = [np.atleast_1d(np.asarray(v, dtype=np.float64)) for v in (x, y, heading)]
        b = batch if batch is not None else max(a.shape[0] for a in arrs)
        x_, y_, h_ = (np.broadcast_to(a, (b,)).copy() for a in arrs)
        return Pose(x_, y_, h_)

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def as_array(self) -> Array:
        """``(B, 3)`` = [x, y, heading]."""
        return np.stack([self.x, self.y, self.heading], axis=-1)


@jit
def pose_euler_row(p: Array, i: int, v: float, w: float, dt: float) -> None:  # pragma: no cover
    """Pose ``p[i]`` = [x, y, heading] advanced over ``dt`` at speed ``v`` and yaw rate ``w``,
    explicit Euler from the start of the step: the one pose integration of the core (the
    bench's car, the operator's view, :func:`pose_step`)."""
    h = p[i, 2]
    p[i, 0] += v * math.cos(h) * dt
    p[i, 1] += v * math.sin(h) * dt
    p[i, 2] = h + w * dt


@jit
def _pose_steps(p: Array, v: Array, w: Array, dt: float) -> None:  # pragma: no cover
    for i in range(p.shape[0]):
        pose_euler_row(p, i, v[i], w[i], dt)


def pose_step(pose: Pose, speed: ArrayLike, yaw_rate: ArrayLike, dt: float) -> Pose:
    """Advance ``B`` poses by ``dt`` (s) at ``speed`` (m/s) and ``yaw_rate`` (rad/s), each
    ``(B,)`` (:func:`pose_euler_row`)."""
    p = np.ascontiguousarray(pose.as_array())
    b = p.shape[0]
    v = np.broadcast_to(np.asarray(speed, dtype=np.float64), (b,)).copy()
    w = np.broadcast_to(np.asarray(yaw_rate, dtype=np.float64), (b,)).copy()
    _pose_steps(p, v, w, dt)
    return Pose(p[:, 0].copy(), p[:, 1].copy(), p[:, 2].copy())


def integrate_path(pose0: Pose, speed: ArrayLike, yaw_rate: ArrayLike, dt: float) -> Array:
    """The poses after each of ``T`` steps of :func:`pose_step`, all at once.

    ``speed`` and ``yaw_rate`` are ``(T, B)`` (m/s, rad/s); returns ``(T + 1, B, 3)`` =
    [x, y, heading] with row 0 the start ``pose0``. Equal to looping :func:`pose_step` (up to
    the summation order of floating point).
    """
    v = np.asarray(speed, dtype=np.float64)
    w = np.asarray(yaw_rate, dtype=np.float64)
    if v.ndim != 2 or v.shape != w.shape or v.shape[1] != len(pose0):
        raise ValueError(f"require speed and yaw_rate of shape (T, {len(pose0)})")
    zeros = np.zeros((1, v.shape[1]))
    heading = pose0.heading + np.concatenate([zeros, np.cumsum(w * dt, axis=0)])
    x = pose0.x + np.concatenate([zeros, np.cumsum(v * np.cos(heading[:-1]) * dt, axis=0)])
    y = pose0.y + np.concatenate([zeros, np.cumsum(v * np.sin(heading[:-1]) * dt, axis=0)])
    return np.stack([x, y, heading], axis=-1)


def pose_between(a: Pose, b: Pose) -> Pose:
    """The motion from ``a`` to ``b`` in ``a``'s frame, ``a⁻¹ ⊕ b`` in SE(2): forward and left
    offsets (m) and heading change (rad), each ``(B,)``."""
    dx, dy = b.x - a.x, b.y - a.y
    c, s = np.cos(a.heading), np.sin(a.heading)
    return Pose(c * dx + s * dy, -s * dx + c * dy, b.heading - a.heading)


def pose_compose(a: Pose, motion: Pose) -> Pose:
    """``a ⊕ motion`` in SE(2): the pose reached from ``a`` by ``motion`` given in ``a``'s frame
    (the inverse of :func:`pose_between`: ``pose_compose(a, pose_between(a, b)) == b``).

    The Smith predictor's correction applied to poses: the pose seen at the operator is the last
    measured pose composed with the model's motion over the round trip,
    ``pose_compose(p(t - τ_b), pose_between(ĝ(t - rtt), ĝ(t)))``, so a model error does not
    accumulate in the seen pose beyond one round trip.
    """
    c, s = np.cos(a.heading), np.sin(a.heading)
    return Pose(
        a.x + c * motion.x - s * motion.y,
        a.y + s * motion.x + c * motion.y,
        a.heading + motion.heading,
    )
