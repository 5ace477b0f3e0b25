"""The course driver live: the bench's driver model (:mod:`teleop_core.driver`) driving the car
through the real link on the track it reports (docs/course.md, "A live course run").

What it sees is what the station knows, as in the bench: the pose integrated from the delayed
feedback ``y_r`` (speed, yaw rate) as the back link releases it, from the car's pose at the run's
start (it stands still then, so its status pose is exact), and in the Smith modes that pose
composed with the Smith model's motion over the measured round trip (:mod:`teleop_core.seen`).
Each station tick, after the law's step, :meth:`CourseInput.observe_tick` updates what it sees
and decides; :meth:`read` returns that decision at the next tick (a tick later, as the bench's
operator acts on the previous tick's feedback).
"""

from __future__ import annotations

import math

import numpy as np

from station.inputs.base import OperatorInput
from station.operator import Snapshot
from teleop_core.driver import Driver, DriverBatch, DriverParams
from teleop_core.seen import seen_state, seen_steps
from teleop_core.track import Track
from teleop_core.world import Pose, pose_euler_row


class CourseInput:
    """Plays the driver model for ``duration_s`` from its first :meth:`read`, then neutral and
    :attr:`done`."""

    name = "script"

    def __init__(
        self,
        track: Track,
        driver: DriverParams,
        duration_s: float,
        period_s: float,
        start: tuple[float, float, float],
        history_steps: int,
    ) -> None:
        self.track = track
        self.params = driver
        self.duration_s = duration_s
        self.period_s = period_s
        self.t0: float | None = None
        self.done = False
        self._driver = Driver(DriverBatch.of([driver]), track, period_s)
        self._received = np.array([start], dtype=np.float64)
        self._seen = seen_state(self._received, history_steps)
        p = self._seen.seen
        self._driver.reset(Pose(p[:, 0], p[:, 1], p[:, 2]))
        self._next = (0.0, 0.0)
        self._last_t: float | None = None

    @property
    def seen(self) -> tuple[float, float, float]:
        """The pose the driver saw last (m, m, rad)."""
        p = self._seen.seen[0]
        return (float(p[0]), float(p[1]), float(p[2]))

    def observe(self, y_o_speed: float) -> None:
        """The operator loop's hook: the course driver uses :meth:`observe_tick` instead."""

    def observe_tick(
        self, s: Snapshot, smith_on: bool, steering_is_yaw_rate: bool, b_steering: float
    ) -> None:
        """After a station tick: integrate the delayed feedback, update the seen pose and decide
        the next command. Nothing before the run started (the first :meth:`read`)."""
        if self.t0 is None or self.done:
            return
        dt = self.period_s if self._last_t is None else max(s.t - self._last_t, 0.0)
        self._last_t = s.t
        rtt = math.nan if s.measured.round_trip_s is None else s.measured.round_trip_s
        seen_steps(
            self._seen,
            np.array([smith_on]),
            np.array([s.y_o], dtype=np.float64),
            np.array([s.yhat], dtype=np.float64),
            np.ones(1, dtype=bool),
            self._received,
            np.array([rtt]),
            dt,
        )
        pose_euler_row(self._received, 0, s.y_r[0], s.y_r[1], dt)
        p = self._seen.seen
        x = self._driver.step(Pose(p[:, 0], p[:, 1], p[:, 2]), np.array([s.y_o[0]]))[0]
        steer = float(x[1])
        if steering_is_yaw_rate:  # the pure-pursuit arc's yaw rate (teleop_core.course)
            curvature = math.tan(steer * self.params.max_steer_rad) / self.params.wheelbase_m
            steer = min(max(s.y_o[0] * curvature / b_steering, -1.0), 1.0)
        self._next = (float(x[0]), steer)

    def elapsed(self, now_s: float) -> float:
        return 0.0 if self.t0 is None else now_s - self.t0

    def read(self, now_s: float) -> OperatorInput:
        if self.t0 is None:
            self.t0 = now_s
        if now_s - self.t0 >= self.duration_s:
            self.done = True
            return OperatorInput(0.0, 0.0, connected=True)
        return OperatorInput(self._next[0], self._next[1], connected=True)

    def feedback(self, torque: float) -> None:
        """A model driver feels nothing."""

    def close(self) -> None:
        self.done = True
