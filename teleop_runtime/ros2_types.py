"""The ROS 2 message types both processes write (the car's backend, the station's recordings):
``rosbags``' Jazzy store plus ``ackermann_msgs``, which the store does not have."""

from __future__ import annotations

from typing import Any, Final

from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

DRIVE_TYPE: Final = "ackermann_msgs/msg/AckermannDriveStamped"
ODOM_TYPE: Final = "nav_msgs/msg/Odometry"

# ackermann_msgs is not in rosbags' stores; these are its two message definitions.
ACKERMANN_MSGS: Final[dict[str, str]] = {
    "ackermann_msgs/msg/AckermannDrive": (
        "float32 steering_angle\n"
        "float32 steering_angle_velocity\n"
        "float32 speed\n"
        "float32 acceleration\n"
        "float32 jerk\n"
    ),
    "ackermann_msgs/msg/AckermannDriveStamped": (
        "std_msgs/Header header\nackermann_msgs/AckermannDrive drive\n"
    ),
}


def typestore() -> Typestore:
    """``rosbags``' Jazzy store (``std_msgs``, ``geometry_msgs``, ``nav_msgs``) plus
    ``ackermann_msgs``."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, text in ACKERMANN_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store
