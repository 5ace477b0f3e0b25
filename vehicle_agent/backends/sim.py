"""Simulator backend: the core's plant (speed loop, steering actuator, kinematic bicycle) stepped
in real time by the vehicle loop."""

from __future__ import annotations

import numpy as np

from teleop_core.law import plant_steps, vehicle_rows
from teleop_core.vehicle import VehicleBatch, VehicleParams, yaw_rate
from vehicle_agent.backends.base import Measurement


class SimBackend:
    """One simulated car; :meth:`apply` advances it by the loop's ``dt``."""

    name = "sim"

    def __init__(self, params: VehicleParams | None = None) -> None:
        self.params = params or VehicleParams()
        self._p = VehicleBatch.of([self.params])
        self._rows = vehicle_rows(self._p)
        self.speed = np.zeros(1)
        self.steer = np.zeros(1)
        self.command = (0.0, 0.0)
        """Last (speed setpoint m/s, steering rad) applied."""
        self.stops = 0
        self.closed = False

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement:
        if self.closed:
            raise RuntimeError("sim backend is closed")
        self.command = (speed_setpoint_mps, steering_rad)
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
