"""Simulator backend: the core's plant (speed loop, steering actuator, kinematic bicycle) stepped
in real time by the vehicle loop, driving on a track (docs/course.md): the car's pose is
integrated from its measurement (:func:`teleop_core.world.pose_step`, the same Euler as the
bench) and projected on the track for its progress and off-track state."""

from __future__ import annotations

import numpy as np

from teleop_core.law import plant_steps, vehicle_rows
from teleop_core.track import Track, load_track, project, start_pose
from teleop_core.vehicle import VehicleBatch, VehicleParams, yaw_rate
from teleop_core.world import Pose, pose_step
from vehicle_agent.backends.base import Measurement, WorldState

OFF_TRACK_MARGIN_M = 0.15
"""The car's half width for the off-track test, m (as the course bench)."""


class SimBackend:
    """One simulated car on ``track`` (default: the oval); :meth:`apply` advances it by the
    loop's ``dt``. ``pose`` (x m, y m, heading rad) and ``track`` are plain attributes for
    renderers (the synthetic camera, the views)."""

    name = "sim"

    def __init__(self, params: VehicleParams | None = None, track: Track | None = None) -> None:
        self.params = params or VehicleParams()
        self._p = VehicleBatch.of([self.params])
        self._rows = vehicle_rows(self._p)
        self.speed = np.zeros(1)
        self.steer = np.zeros(1)
        self.command = (0.0, 0.0)
        """Last (speed setpoint m/s, steering rad) applied."""
        self.stops = 0
        self.closed = False
        self.track: Track = track if track is not None else load_track("oval")
        self.pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
        """The car's pose: x, y (m) and heading (rad, unwrapped, counter-clockwise)."""
        self.progress_m = 0.0
        """Progress along the centreline from the start, m (unwrapped: laps add up)."""
        self.lateral_m = 0.0
        self.off_track = False
        self.reset_pose()

    def reset_pose(self) -> None:
        """Put the car back on the track's start (heading along it); speed and steering are
        not touched (call it at rest)."""
        x, y, h = start_pose(self.track)
        self.pose = (float(x), float(y), float(h))
        self.progress_m = 0.0
        self.lateral_m = 0.0
        self.off_track = False

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement:
        if self.closed:
            raise RuntimeError("sim backend is closed")
        self.command = (speed_setpoint_mps, steering_rad)
        before = self.measurement()
        plant_steps(
            self.speed,
            self.steer,
            np.array([speed_setpoint_mps]),
            np.array([steering_rad]),
            self._rows,
            dt,
        )
        self._move(before, dt)
        return self.measurement()

    def _move(self, m: Measurement, dt: float) -> None:
        """The pose over ``dt`` from the measurement before the plant stepped, and its
        projection (searched near the last progress, so crossings do not jump branches)."""
        p = pose_step(Pose.of(*self.pose), m.speed_mps, m.yaw_rate_rps, dt)
        self.pose = (float(p.x[0]), float(p.y[0]), float(p.heading[0]))
        proj = project(
            self.track,
            p.x,
            p.y,
            p.heading,
            s_prev=np.array([self.progress_m]),
            margin_m=OFF_TRACK_MARGIN_M,
        )
        self.progress_m = float(proj.s[0])
        self.lateral_m = float(proj.lateral[0])
        self.off_track = bool(proj.off_track[0])

    def world(self) -> WorldState:
        return WorldState(
            pose=self.pose,
            progress_m=self.progress_m,
            off_track=self.off_track,
            track=self.track.name,
        )

    def measurement(self) -> Measurement:
        yaw = yaw_rate(self.speed, self.steer, self._p.wheelbase_m)
        return Measurement(float(self.speed[0]), float(yaw[0]), float(self.steer[0]))

    def stop(self) -> None:
        self.command = (0.0, 0.0)
        self.stops += 1

    def close(self) -> None:
        self.closed = True
