"""Simulator backend: the core's plant (speed loop, steering actuator, kinematic bicycle) stepped
in real time by the vehicle loop."""

from __future__ import annotations

import numpy as np

from teleop_core.law import plant_steps, vehicle_rows
from teleop_core.vehicle import VehicleBatch, VehicleParams, yaw_rate
from teleop_core.world import Pose, pose_step
from vehicle_agent.backends.base import Measurement


class SimBackend:
    """One simulated car; :meth:`apply` advances it by the loop's ``dt``."""

    name = "sim"

    def __init__(
        self,
        params: VehicleParams | None = None,
        start: tuple[float, float, float] | None = None,
    ) -> None:
        self.params = params or VehicleParams()
        self._p = VehicleBatch.of([self.params])
        self._rows = vehicle_rows(self._p)
        self.speed = np.zeros(1)
        self.steer = np.zeros(1)
        self.command = (0.0, 0.0)
        """Last (speed setpoint m/s, steering rad) applied."""
        self.tracks_pose = start is not None
        """Whether :attr:`pose` is integrated (only when something looks at it: the sim
        camera), so a car without one spends no time on it per tick."""
        x0, y0, h0 = start if start is not None else (0.0, 0.0, 0.0)
        self._pose = Pose.of(x0, y0, h0)
        self.pose = (float(x0), float(y0), float(h0))
        """The car's planar pose ``(x m, y m, heading rad)`` in the world from ``start``,
        integrated from its speed and yaw rate (:func:`teleop_core.world.pose_step`); replaced
        whole each step, so another thread (the camera) reads a consistent one."""
        self.stops = 0
        self.closed = False

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement:
        if self.closed:
            raise RuntimeError("sim backend is closed")
        self.command = (speed_setpoint_mps, steering_rad)
        if self.tracks_pose:
            # the pose steps with the speed and yaw rate at the start of the step (world.py)
            yaw = yaw_rate(self.speed, self.steer, self._p.wheelbase_m)
            p = self._pose = pose_step(self._pose, self.speed, yaw, dt)
            self.pose = (float(p.x[0]), float(p.y[0]), float(p.heading[0]))
        plant_steps(
            self.speed,
            self.steer,
            np.array([speed_setpoint_mps]),
            np.array([steering_rad]),
            self._rows,
            dt,
        )
        return self.measurement()

    def measurement(self) -> Measurement:
        yaw = yaw_rate(self.speed, self.steer, self._p.wheelbase_m)
        return Measurement(float(self.speed[0]), float(yaw[0]), float(self.steer[0]))

    def stop(self) -> None:
        self.command = (0.0, 0.0)
        self.stops += 1

    def close(self) -> None:
        self.closed = True
