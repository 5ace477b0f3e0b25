"""The pose the operator sees, per mode (docs/course.md, "What the driver sees").

The car's pose ``(x, y, heading)`` travels back with the feedback (the simulator's back link;
``Status`` live). What the operator is shown:

- **Without the Smith predictor** (raw, plain waves, the comparators): the newest pose
  received, ``p(t - τ_b)``; or, with ``integrated``, the pose integrated from the start pose
  with the feedback ``y_o = (speed, yaw rate)`` the operator port presents (the same explicit
  Euler as the car, :func:`teleop_core.world.pose_step`), which is all an operator without a
  pose stream could know.
- **With the Smith predictor**: the Smith correction applied to poses, the newest pose
  received composed with the model's ("ghost's") motion over the measured round trip,
  ``p_seen(t) = p(t - τ_b) ⊕ (ĝ(t - rtt)⁻¹ ⊕ ĝ(t))`` in SE(2). ``ĝ`` is the pose integrated
  from the Smith model's response ``ŷ`` (the law's ``OperatorOut.yhat``). A model error
  enters the seen pose only over one round trip; integrating eq. 10's corrected ``y_o`` instead
  would keep every past error (its correction is a rate). (Where the vehicle's predictor
  bridges the forward delay, the car at ``t - τ_b`` already acts on a prediction of later
  commands; the ghost's motion over ``τ_b`` only does worse in the course bench, since the
  minimum-jerk fit does not predict a driver's continuous steering: docs/course.md.)

Before the first pose arrives the received pose is the start pose (the car waits there). One
compiled row function serves the simulator's loop (every step) and the station (batch 1).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.jit import jit
from teleop_core.world import pose_euler_row

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_jit = jit


class SeenState(NamedTuple):
    """The seen-pose estimator of ``B`` elements; :func:`seen_state` allocates it."""

    start: Array
    """``(B, 3)`` the start pose (the received pose until the first arrives)."""
    ghost: Array
    """``(B, 3)`` the Smith model's pose now, ``ĝ(t)``."""
    ring: Array
    """``(B, H, 3)`` the ghost's pose at each step (a ring indexed by ``step``)."""
    step: IntArray
    """``(B,)`` steps since the start."""
    integrated: Array
    """``(B, 3)`` the pose integrated from ``y_o``."""
    seen: Array
    """``(B, 3)`` the pose the operator is shown (output)."""
    use_integrated: BoolArray
    """``(B,)`` without Smith, show the integrated pose rather than the received one."""


def seen_state(
    start: ArrayLike, history_steps: int, use_integrated: ArrayLike = False
) -> SeenState:
    """An estimator at rest at ``start`` ``(B, 3)``; ``history_steps`` covers the longest
    round trip (as the Smith history, :func:`teleop_core.law.smith_history_steps`)."""
    p0 = np.array(start, dtype=np.float64, copy=True).reshape(-1, 3)
    b = p0.shape[0]
    st = SeenState(
        start=p0,
        ghost=p0.copy(),
        ring=np.zeros((b, history_steps + 2, 3)),
        step=np.zeros(b, dtype=np.int64),
        integrated=p0.copy(),
        seen=p0.copy(),
        use_integrated=np.broadcast_to(np.asarray(use_integrated, dtype=bool), (b,)).copy(),
    )
    reset_seen(st, p0)
    return st


def reset_seen(st: SeenState, start: ArrayLike) -> None:
    """Start every element over at rest at ``start`` ``(B, 3)``, its ghost history too."""
    p0 = np.asarray(start, dtype=np.float64).reshape(-1, 3)
    st.start[:] = p0
    st.ghost[:] = p0
    st.ring[:] = p0[:, None, :]
    st.step[:] = 0
    st.integrated[:] = p0
    st.seen[:] = p0


@_jit
def seen_row(
    st: SeenState,
    i: int,
    smith: bool,
    y_o0: float,
    y_o1: float,
    yhat0: float,
    yhat1: float,
    received: bool,
    px: float,
    py: float,
    ph: float,
    lag_s: float,
    dt: float,
) -> None:  # pragma: no cover - compiled
    """One operator tick of element ``i``, after the law's operator step: ``y_o`` and the
    model's ``ŷ`` of this tick (speed m/s, yaw rate rad/s), the newest received pose
    ``(px, py, ph)`` if ``received`` (else the start pose is used) and the measured round
    trip ``lag_s`` of that sample (the Smith correction's lag; NaN: unknown). Writes
    ``st.seen[i]``, then advances the
    integrated pose and the ghost over ``dt``."""
    size = st.ring.shape[1]
    n = st.step[i]
    k = n % size
    for j in range(3):
        st.ring[i, k, j] = st.ghost[i, j]
    if not received:
        px, py, ph = st.start[i, 0], st.start[i, 1], st.start[i, 2]
    if smith:
        # ĝ(t - rtt), linearly between steps; before the first sample: the start
        lag = lag_s / dt if lag_s == lag_s else float(n)
        lag = min(max(lag, 0.0), float(min(n, size - 2)))
        lo = int(lag)
        frac = lag - lo
        a = (n - lo) % size
        b = (n - lo - 1) % size
        gx = (1.0 - frac) * st.ring[i, a, 0] + frac * st.ring[i, b, 0]
        gy = (1.0 - frac) * st.ring[i, a, 1] + frac * st.ring[i, b, 1]
        gh = (1.0 - frac) * st.ring[i, a, 2] + frac * st.ring[i, b, 2]
        # motion from ĝ(t - rtt) to ĝ(t) in the first's frame, composed onto the received pose
        dx, dy = st.ghost[i, 0] - gx, st.ghost[i, 1] - gy
        c, s = math.cos(gh), math.sin(gh)
        mx, my, mh = c * dx + s * dy, -s * dx + c * dy, st.ghost[i, 2] - gh
        c, s = math.cos(ph), math.sin(ph)
        st.seen[i, 0] = px + c * mx - s * my
        st.seen[i, 1] = py + s * mx + c * my
        st.seen[i, 2] = ph + mh
    elif st.use_integrated[i]:
        for j in range(3):
            st.seen[i, j] = st.integrated[i, j]
    else:
        st.seen[i, 0] = px
        st.seen[i, 1] = py
        st.seen[i, 2] = ph
    pose_euler_row(st.integrated, i, y_o0, y_o1, dt)
    pose_euler_row(st.ghost, i, yhat0, yhat1, dt)
    st.step[i] = n + 1


@_jit
def seen_steps(
    st: SeenState,
    smith: BoolArray,
    y_o: Array,
    yhat: Array,
    received: BoolArray,
    pose: Array,
    lag_s: Array,
    dt: float,
) -> None:  # pragma: no cover - compiled
    """:func:`seen_row` for every element: ``y_o``, ``yhat`` ``(B, 2)``, ``received`` ``(B,)``,
    ``pose`` ``(B, 3)`` the newest received pose, ``lag_s`` ``(B,)`` the round trips."""
    for i in range(y_o.shape[0]):
        seen_row(
            st, i, smith[i], y_o[i, 0], y_o[i, 1], yhat[i, 0], yhat[i, 1], received[i],
            pose[i, 0], pose[i, 1], pose[i, 2], lag_s[i], dt,
        )  # fmt: skip
