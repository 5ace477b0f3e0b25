"""Simulator backend: the core's plant (speed loop, steering actuator, kinematic bicycle) stepped
in real time by the vehicle loop, driving on a track (docs/course.md): the car's pose is
integrated from its measurement (:func:`teleop_core.world.pose_euler_row`, the same Euler as
the bench) and projected on the track for its progress and off-track state."""

from __future__ import annotations

import numpy as np

from teleop_core.law import entry_for, plant_steps, vehicle_rows
from teleop_core.track import Track, load_track, project, start_pose
from teleop_core.vehicle import VehicleBatch, VehicleParams, yaw_rate
from teleop_core.world import pose_euler_row
from vehicle_agent.backends.base import Measurement, WorldState

OFF_TRACK_MARGIN_M = 0.15
"""The car's half width for the off-track test, m (as the course bench)."""
PROJECT_AT_LEAST_S = 0.2
"""The pose is projected on the track at least this often while driving, s."""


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
        """The car's pose: x, y (m) and heading (rad, unwrapped, counter-clockwise); read it,
        move it with :meth:`reset_pose`."""
        self._progress_m = 0.0
        self._lateral_m = 0.0
        self._off_track = False
        self._unprojected_s = 0.0
        """Time driven since the pose was last projected on the track, s."""
        self._pose = np.zeros((1, 3))
        """``pose`` as the row [x, y, heading] :func:`pose_euler_row` advances in place."""
        # the plant's and the pose's compiled steps for these arrays, called every tick with
        # the setpoints refilled in place (:func:`entry_for`: no dispatch, no allocation)
        self._speed_sp = np.zeros(1)
        self._steer_sp = np.zeros(1)
        self._plant = entry_for(
            plant_steps, self.speed, self.steer, self._speed_sp, self._steer_sp, self._rows, 0.0
        )
        self._pose_row = entry_for(pose_euler_row, self._pose, 0, 0.0, 0.0, 0.0)
        self._measured = self.measurement()
        """The measurement after the last step: the start of the next one (only :meth:`apply`
        moves the car)."""
        self.reset_pose()

    def reset_pose(self) -> None:
        """Put the car back on the track's start (heading along it); speed and steering are
        not touched (call it at rest)."""
        x, y, h = start_pose(self.track)
        self.pose = (float(x), float(y), float(h))
        self._pose[0] = self.pose
        self._progress_m = 0.0
        self._lateral_m = 0.0
        self._off_track = False
        self._unprojected_s = 0.0

    @property
    def progress_m(self) -> float:
        """Progress along the centreline from the start, m (unwrapped: laps add up)."""
        self._project()
        return self._progress_m

    @property
    def lateral_m(self) -> float:
        self._project()
        return self._lateral_m

    @property
    def off_track(self) -> bool:
        self._project()
        return self._off_track

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement:
        if self.closed:
            raise RuntimeError("sim backend is closed")
        self.command = (speed_setpoint_mps, steering_rad)
        before = self._measured
        self._speed_sp[0] = speed_setpoint_mps
        self._steer_sp[0] = steering_rad
        self._plant(self.speed, self.steer, self._speed_sp, self._steer_sp, self._rows, dt)
        self._move(before, dt)
        self._measured = m = self.measurement()
        return m

    def _move(self, m: Measurement, dt: float) -> None:
        """The pose over ``dt`` from the measurement before the plant stepped. Its projection
        on the track waits until someone reads it (the status, 10 times a second), or
        :data:`PROJECT_AT_LEAST_S` of driving: a projection costs more than the rest of a
        vehicle tick, and its search window (4 m around the last progress) is crossed
        in half a second at full speed."""
        p = self._pose
        self._pose_row(p, 0, m.speed_mps, m.yaw_rate_rps, dt)
        self.pose = (float(p[0, 0]), float(p[0, 1]), float(p[0, 2]))
        self._unprojected_s += dt
        if self._unprojected_s >= PROJECT_AT_LEAST_S:
            self._project()

    def _project(self) -> None:
        """Progress, lateral error and off track of the current pose (searched near the last
        progress, so crossings do not jump branches)."""
        if self._unprojected_s == 0.0:
            return
        x, y, h = self.pose
        proj = project(
            self.track,
            np.array([x]),
            np.array([y]),
            np.array([h]),
            s_prev=np.array([self._progress_m]),
            margin_m=OFF_TRACK_MARGIN_M,
        )
        self._progress_m = float(proj.s[0])
        self._lateral_m = float(proj.lateral[0])
        self._off_track = bool(proj.off_track[0])
        self._unprojected_s = 0.0

    def world(self) -> WorldState:
        return WorldState(
            pose=self.pose,
            progress_m=self.progress_m,
            off_track=self.off_track,
            track=self.track.name,
        )

    def world_track(self) -> Track:
        return self.track

    def measurement(self) -> Measurement:
        yaw = yaw_rate(self.speed, self.steer, self._p.wheelbase_m)
        return Measurement(float(self.speed[0]), float(yaw[0]), float(self.steer[0]))

    def stop(self) -> None:
        self.command = (0.0, 0.0)
        self.stops += 1

    def close(self) -> None:
        self.closed = True
