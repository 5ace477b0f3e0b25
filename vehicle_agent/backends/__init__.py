"""Drive backends: the vehicle agent's only contact with motors and sensors.

``sim`` (:mod:`vehicle_agent.backends.sim`) is imported eagerly; ``vesc``
(:mod:`vehicle_agent.backends.vesc`) only when asked for, so the simulator runs without serial
hardware or its libraries.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, cast

from vehicle_agent.backends.base import DriveBackend, Measurement
from vehicle_agent.backends.sim import SimBackend

if TYPE_CHECKING:
    from vehicle_agent.settings import VehicleSettings

__all__ = ["DriveBackend", "Measurement", "SimBackend", "make_backend", "vesc_config"]


def vesc_config(settings: VehicleSettings) -> Any:
    """The ``VescConfig`` the settings describe (``VEHICLE_SERIAL`` and ``VEHICLE_VESC_*``)."""
    vesc = importlib.import_module("vehicle_agent.backends.vesc")
    return vesc.VescConfig(
        port=settings.serial,
        baudrate=settings.vesc_baudrate,
        speed_to_erpm_gain=settings.vesc_speed_to_erpm_gain,
        speed_to_erpm_offset=settings.vesc_speed_to_erpm_offset,
        steering_to_servo_gain=settings.vesc_steering_to_servo_gain,
        steering_to_servo_offset=settings.vesc_steering_to_servo_offset,
        servo_min=settings.vesc_servo_min,
        servo_max=settings.vesc_servo_max,
        wheelbase_m=settings.wheelbase_m,
    )


def steering_range_rad(settings: VehicleSettings) -> tuple[float, float] | None:
    """The steering angles the backend can command, if it restricts them (the VESC's servo
    calibration); the agent's steering limits are intersected with it, never widened."""
    if settings.backend != "vesc":
        return None
    low, high = vesc_config(settings).steering_range_rad()
    return (float(low), float(high))


def make_backend(settings: VehicleSettings) -> DriveBackend:
    """Open the backend the settings name."""
    if settings.backend == "sim":
        return SimBackend(settings.vehicle_params())
    vesc = importlib.import_module("vehicle_agent.backends.vesc")
    return cast(DriveBackend, vesc.VescBackend(vesc_config(settings)))
