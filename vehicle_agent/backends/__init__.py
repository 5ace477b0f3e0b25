"""Drive backends: the vehicle agent's only contact with motors and sensors.

``sim`` (:mod:`vehicle_agent.backends.sim`) is imported eagerly; ``vesc``
(:mod:`vehicle_agent.backends.vesc`) and ``ros2`` (:mod:`vehicle_agent.backends.ros2`) only when
asked for, so the simulator runs without serial hardware, ``rosbags`` or their libraries.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, cast

from teleop_core.track import load_track
from vehicle_agent.backends.base import (
    DriveBackend,
    Measurement,
    ReportsHealth,
    ReportsWorld,
    WorldState,
)
from vehicle_agent.backends.sim import SimBackend

if TYPE_CHECKING:
    from vehicle_agent.settings import VehicleSettings

__all__ = [
    "DriveBackend",
    "Measurement",
    "ReportsHealth",
    "ReportsWorld",
    "SimBackend",
    "WorldState",
    "make_backend",
    "ros2_config",
    "vesc_config",
]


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
        erpm_limit=settings.vesc_erpm_limit,
    )


def ros2_config(settings: VehicleSettings) -> Any:
    """The ``Ros2Config`` the settings describe (``VEHICLE_ROS_*``)."""
    ros2 = importlib.import_module("vehicle_agent.backends.ros2")
    return ros2.Ros2Config(
        router=settings.ros_router,
        domain_id=settings.ros_domain_id,
        distro=settings.ros_distro,
        drive_topic=settings.ros_drive_topic,
        odom_topic=settings.ros_odom_topic,
        odom_timeout_s=settings.ros_odom_timeout_s,
    )


def steering_range_rad(settings: VehicleSettings) -> tuple[float, float] | None:
    """The steering angles the backend can command, if it restricts them (the VESC's servo
    calibration); the agent's steering limits are intersected with it, never widened."""
    if settings.backend != "vesc":
        return None
    low, high = vesc_config(settings).steering_range_rad()
    return (float(low), float(high))


def max_speed_mps(settings: VehicleSettings) -> float | None:
    """The speed the backend can command, if it restricts it (the VESC's ERPM limit)."""
    if settings.backend != "vesc":
        return None
    limit: float | None = vesc_config(settings).max_speed_mps()
    return limit


def make_backend(settings: VehicleSettings) -> DriveBackend:
    """Open the backend the settings name."""
    if settings.backend == "sim":
        return SimBackend(settings.vehicle_params(), load_track(settings.track))
    if settings.backend == "ros2":
        ros2 = importlib.import_module("vehicle_agent.backends.ros2")
        return cast(DriveBackend, ros2.Ros2Backend(ros2_config(settings)))
    vesc = importlib.import_module("vehicle_agent.backends.vesc")
    return cast(DriveBackend, vesc.VescBackend(vesc_config(settings)))
