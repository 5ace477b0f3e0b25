"""Steering driver model: the operator model for driving a course (docs/course.md).

The driver acts on the pose and speed it *sees* (the delayed feedback integrated, or the Smith
ghost in predictor modes) and produces the normalized command ``x_o = [throttle, steering]`` in
[-1, 1] of MATH.md's two channels.

Steering: pure pursuit (Coulter 1992, "Implementation of the pure pursuit path tracking
algorithm", CMU-RI-TR-92-01). The goal point is on the centreline a look-ahead ``L_d`` ahead of
the seen pose's progress, ``L_d = lookahead_min_m + lookahead_time_s · v``: growing with speed;
longer is smoother and tolerates more delay, shorter follows the path more tightly. The arc
through the pose, tangent to its heading, and through the goal has curvature ``γ = 2 y_g / d²``
(``y_g`` the goal's lateral offset in the car's frame, ``d`` its distance), and the kinematic
bicycle turns on it with ``δ = atan(L γ)``. The command is ``δ / δ_max``.
:func:`delay_margin_s` is the loop delay at which this loop goes unstable.

Speed: the target is the fastest speed from which the driver can still slow, at ``decel_mps2``,
to the lateral-acceleration limit ``v = sqrt(a_lat / |κ|)`` of every point of the centreline
ahead that it previews (a point-mass speed profile, as in minimum-lap-time planners, e.g.
Heilmeier et al. 2019), clipped to ``[min_speed_mps, max_speed_mps]``; braking starts
``brake_lead_s · v`` early, the distance the car covers before a new target shows in its speed.
Throttle is a feed-forward from the target (the driver's internal map of pedal to speed: with the
proportional servo ``s = v_max x``, ``throttle_per_mps = 1 / v_max`` is exact) plus a PI on the
seen speed error with conditional integration, like :class:`teleop_core.operators.PITracker`.

Human limits: the command computed from what the driver sees is applied ``reaction_s`` later (a
ring buffer of its own decisions: for this time-invariant law that equals acting on what it saw
``reaction_s`` ago), then the steering moves at most ``steer_rate_per_s`` (normalized units per
second). Default 0.2 s: the effective time delay of the human operator in compensatory tracking
is about 0.1–0.3 s (McRuer & Jex 1967, the crossover model); a surprised driver's reaction is
much longer (about 1.5 s to brake for an unexpected obstacle, Green 2000) and can be set per case.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core import params
from teleop_core.operators import pi_steps
from teleop_core.track import Track, project
from teleop_core.world import Pose

Array = NDArray[np.float64]

PREVIEW_SAMPLES = 24
"""Points of the centreline the speed target previews, evenly spread over the preview."""


def _bounded(default: float, lo: float, hi: float, lo_open: bool = False) -> float:
    return field(default=default, metadata={"bounds": (lo, hi, lo_open)})


@dataclass(frozen=True)
class DriverParams:
    """One driver's parameters. Units in the names; bounds are checked (``ValueError``)."""

    lookahead_min_m: float = _bounded(1.5, 0.0, 20.0, lo_open=True)
    """Look-ahead at standstill, m."""
    lookahead_time_s: float = _bounded(0.8, 0.0, 5.0)
    """Look-ahead growth with the seen speed, s (``L_d = min + time · v``)."""
    lateral_accel_mps2: float = _bounded(3.0, 0.0, 20.0, lo_open=True)
    """Lateral acceleration the driver accepts in turns, m/s²."""
    decel_mps2: float = _bounded(2.0, 0.0, 20.0, lo_open=True)
    """Deceleration the driver plans with before a turn, m/s²."""
    brake_lead_s: float = _bounded(0.7, 0.0, 5.0)
    """How long before the planned braking point the driver lowers its target, s: its reaction
    plus the car's speed response (``T_v``), which it has learnt."""
    max_speed_mps: float = _bounded(5.0, 0.0, 30.0, lo_open=True)
    """Speed on straights, m/s."""
    min_speed_mps: float = _bounded(0.8, 0.0, 30.0)
    """Lowest speed target, m/s (the driver keeps moving in the tightest turn)."""
    reaction_s: float = _bounded(0.2, 0.0, 3.0)
    """Time from seeing to acting, s."""
    steer_rate_per_s: float = _bounded(2.5, 0.0, 100.0, lo_open=True)
    """Fastest steering movement, normalized command per second (2.5: centre to full lock in
    0.4 s)."""
    speed_kp: float = _bounded(0.1, 0.0, 10.0)
    """PI proportional gain, normalized throttle per m/s of speed error."""
    speed_ki: float = _bounded(0.02, 0.0, 10.0)
    """PI integral gain, normalized throttle per m of integrated speed error."""
    throttle_per_mps: float = _bounded(1 / params.V_MAX.default, 0.0, 10.0)
    """Feed-forward: normalized throttle per m/s of target speed (``1 / v_max``)."""
    wheelbase_m: float = _bounded(params.WHEELBASE_M.default, 0.0, 10.0, lo_open=True)
    """The driver's idea of the car's wheelbase, m."""
    max_steer_rad: float = _bounded(params.MAX_STEER_RAD.default, 0.0, 1.5, lo_open=True)
    """The road-wheel angle at full steering command, rad."""

    def __post_init__(self) -> None:
        for f in fields(self):
            lo, hi, lo_open = f.metadata["bounds"]
            v = getattr(self, f.name)
            ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
            if not ok:
                op = "<" if lo_open else "<="
                raise ValueError(f"require {lo} {op} {f.name} <= {hi}, got {v!r}")
        if self.min_speed_mps > self.max_speed_mps:
            raise ValueError("require min_speed_mps <= max_speed_mps")


@dataclass(frozen=True)
class DriverBatch:
    """:class:`DriverParams` of ``B`` drivers as ``(B,)`` arrays (same field names)."""

    lookahead_min_m: Array
    lookahead_time_s: Array
    lateral_accel_mps2: Array
    decel_mps2: Array
    brake_lead_s: Array
    max_speed_mps: Array
    min_speed_mps: Array
    reaction_s: Array
    steer_rate_per_s: Array
    speed_kp: Array
    speed_ki: Array
    throttle_per_mps: Array
    wheelbase_m: Array
    max_steer_rad: Array

    @staticmethod
    def of(params: Sequence[DriverParams]) -> DriverBatch:
        if not params:
            raise ValueError("require at least one driver")
        cols = {
            f.name: np.array([getattr(p, f.name) for p in params], dtype=np.float64)
            for f in fields(DriverParams)
        }
        return DriverBatch(**cols)

    def __len__(self) -> int:
        return int(self.reaction_s.shape[0])


def lookahead_m(p: DriverBatch, speed: ArrayLike) -> Array:
    """Pure-pursuit look-ahead ``L_d = lookahead_min_m + lookahead_time_s · max(v, 0)``, m."""
    out: Array = p.lookahead_min_m + p.lookahead_time_s * np.maximum(
        np.asarray(speed, dtype=np.float64), 0.0
    )
    return out


def pure_pursuit_steer(p: DriverBatch, pose: Pose, goal: ArrayLike) -> Array:
    """Road-wheel angle (rad, ``(B,)``, clipped to ``±max_steer_rad``) that puts the car on the
    arc through the goal point ``goal`` ``(B, 2)`` (m): ``δ = atan(L · 2 y_g / d²)`` (Coulter
    1992, eq. 1 with the bicycle's ``tan δ = L γ``)."""
    g = np.asarray(goal, dtype=np.float64)
    dx, dy = g[:, 0] - pose.x, g[:, 1] - pose.y
    c, s = np.cos(pose.heading), np.sin(pose.heading)
    y_local = -s * dx + c * dy
    d2 = np.maximum(dx * dx + dy * dy, 1e-9)
    delta = np.arctan(p.wheelbase_m * 2.0 * y_local / d2)
    out: Array = np.clip(delta, -p.max_steer_rad, p.max_steer_rad)
    return out


def delay_margin_s(p: DriverBatch, speed: ArrayLike) -> Array:
    """Delay margin (s, ``(B,)``) of pure pursuit's lateral loop at ``speed`` (m/s, > 0).

    Linearized about a straight (lateral error ``e``, heading error ``ψ``, goal offset
    ``y_g ≈ -e - L_d ψ``): ``ë = -(2v²/L_d²) e - (2v/L_d) ė``, a second-order loop with
    ``ω_n = √2 v / L_d`` and ``ζ = 1/√2``. With a delay ``τ`` in the loop, the open loop
    ``(ω_n² + 2ζω_n s) e^{-sτ} / s²`` crosses unit gain at ``ω_c = ω_n sqrt(1 + √2)`` with a phase
    margin of ``atan(√2 sqrt(1 + √2)) = 1.1437`` rad, so the loop is unstable once the total
    delay (network, reaction, steering lag) exceeds ``1.1437 / ω_c ≈ 0.52 L_d / v``.
    """
    v = np.asarray(speed, dtype=np.float64)
    wn = math.sqrt(2.0) * v / lookahead_m(p, v)
    wc = wn * math.sqrt(1 + math.sqrt(2.0))
    pm = math.atan(math.sqrt(2.0) * math.sqrt(1 + math.sqrt(2.0)))
    out: Array = pm / wc
    return out


def speed_target(
    p: DriverBatch, track: Track, s: ArrayLike, lookahead: ArrayLike, speed: ArrayLike
) -> Array:
    """Speed target (m/s, ``(B,)``) at progress ``s`` (m, ``(B,)``) and seen ``speed`` (m/s).

    Previews the centreline from ``s`` over ``lookahead + lead + max_speed² / (2 decel)`` (the
    look-ahead, the lead and the braking distance from full speed) and takes
    ``min_j sqrt(a_lat / |κ_j| + 2 decel max(d_j - lead, 0))`` over the previewed points at
    distance ``d_j``, clipped to ``[min_speed, max_speed]``. The lead ``brake_lead_s · v`` is how
    far the car goes before a change of target shows in its speed, so braking starts that much
    earlier.
    """
    s_arr = np.asarray(s, dtype=np.float64)
    lead = p.brake_lead_s * np.maximum(np.asarray(speed, dtype=np.float64), 0.0)
    horizon = (
        np.asarray(lookahead, dtype=np.float64) + lead + p.max_speed_mps**2 / (2 * p.decel_mps2)
    )
    d = horizon[:, None] * np.linspace(0.0, 1.0, PREVIEW_SAMPLES)[None, :]
    kappa = np.abs(track.curvature_at(s_arr[:, None] + d))
    brake = 2 * p.decel_mps2[:, None] * np.maximum(d - lead[:, None], 0.0)
    v2 = p.lateral_accel_mps2[:, None] / np.maximum(kappa, 1e-9) + brake
    out: Array = np.clip(np.sqrt(v2.min(axis=1)), p.min_speed_mps, p.max_speed_mps)
    return out


class Driver:
    """``B`` drivers on one track, stepping every ``dt`` seconds: explicit state and
    :meth:`reset`, one :meth:`step` per tick.

    State: ``s_seen`` ``(B,)`` progress of the seen pose (m, unwrapped: the projection's search
    hint, so the figure-eight's crossing does not make it jump branches), ``integral`` ``(B,)``
    the speed PI's integral (m), ``steer`` ``(B,)`` the last steering command (normalized), and
    the ring buffer of pending decisions ``(B, n + 1, 2)`` with ``n = round(reaction_s / dt)``
    per driver.
    """

    def __init__(self, params: DriverBatch, track: Track, dt: float, window_m: float = 4.0) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"require dt > 0, got {dt!r}")
        self.params = params
        self.track = track
        self.dt = dt
        self.window_m = window_m
        self.delay_steps = np.rint(params.reaction_s / dt).astype(np.int64)
        b = len(params)
        self._rows = np.arange(b)
        self._buffer = np.zeros((b, int(self.delay_steps.max()) + 1, 2))
        self._head = 0
        self.s_seen = np.zeros(b)
        self.integral = np.zeros(b)
        self.steer = np.zeros(b)

    def reset(self, seen: Pose, s0: ArrayLike | None = None) -> None:
        """Start over from the seen pose ``seen``: no pending decisions (commands 0 for the
        reaction time), PI and steering at 0. Progress from ``s0`` ``(B,)`` (m) if given, else
        from a global projection (give it when the start may be near a crossing)."""
        self._buffer[:] = 0.0
        self._head = 0
        self.integral = np.zeros(len(self.params))
        self.steer = np.zeros(len(self.params))
        if s0 is None:
            self.s_seen = project(self.track, seen.x, seen.y, seen.heading).s
        else:
            self.s_seen = np.broadcast_to(np.asarray(s0, dtype=np.float64), (len(self.params),))
            self.s_seen = project(
                self.track, seen.x, seen.y, seen.heading, s_prev=self.s_seen, window_m=self.window_m
            ).s

    def decide(self, seen: Pose, seen_speed: ArrayLike) -> Array:
        """What the driver would command now from what it sees, ``(B, 2)`` [throttle, steering]
        normalized, before the reaction delay and the steering-rate limit. Updates the progress
        hint and the PI integral."""
        p, dt = self.params, self.dt
        v = np.asarray(seen_speed, dtype=np.float64)
        proj = project(
            self.track, seen.x, seen.y, seen.heading, s_prev=self.s_seen, window_m=self.window_m
        )
        self.s_seen = proj.s
        ld = lookahead_m(p, v)
        steer = pure_pursuit_steer(p, seen, self.track.point_at(proj.s + ld)) / p.max_steer_rad
        target = speed_target(p, self.track, proj.s, ld, v)
        e = target - v
        ff = p.throttle_per_mps * target
        throttle = np.empty_like(self.integral)
        pi_steps(self.integral, p.speed_kp, p.speed_ki, e, ff, dt, throttle)
        return np.stack([throttle, np.clip(steer, -1.0, 1.0)], axis=-1)

    def step(self, seen: Pose, seen_speed: ArrayLike) -> Array:
        """One tick: decide from the seen pose (m, rad) and speed (m/s), act on the decision of
        ``reaction_s`` ago with the steering-rate limit. Returns ``x_o`` ``(B, 2)`` in [-1, 1]."""
        size = self._buffer.shape[1]
        self._buffer[:, self._head] = self.decide(seen, seen_speed)
        acted = self._buffer[self._rows, (self._head - self.delay_steps) % size]
        self._head = (self._head + 1) % size
        max_move = self.params.steer_rate_per_s * self.dt
        self.steer = np.clip(
            self.steer + np.clip(acted[:, 1] - self.steer, -max_move, max_move), -1.0, 1.0
        )
        return np.stack([acted[:, 0], self.steer], axis=-1)
