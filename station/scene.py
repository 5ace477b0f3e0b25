"""The station's signals as Foxglove's well-known messages and as ROS 2 messages, for the
recordings and the Foxglove live server: the car's pose and the Smith ghost's for the 3D panel,
events for the log panel, the car's odometry as ``nav_msgs/msg/Odometry``.

Schemas come from the libraries, never written here: Foxglove's (``foxglove.messages``, protobuf)
from ``foxglove-sdk``, ROS 2's (``ros2msg`` definitions, CDR) from ``rosbags``' type store.

Frames: ``odom`` is the fixed frame where the car starts (x forward, y left); ``base_link`` is
the car and ``ghost`` the pose the operator's Smith prediction implies; both are children of
``odom`` on ``/tf``. Poses are integrated from speed and yaw rate, as the live view does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

from foxglove.messages import (
    CompressedImage,
    FrameTransform,
    Log,
    LogLevel,
    Pose,
    PoseInFrame,
    Quaternion,
    Timestamp,
    Vector3,
)

FIXED_FRAME: Final = "odom"
CAR_FRAME: Final = "base_link"
GHOST_FRAME: Final = "ghost"

TF_TOPIC: Final = "/tf"
LOG_TOPIC: Final = "/foxglove/log"
CAR_POSE_TOPIC: Final = "/car/pose"
GHOST_POSE_TOPIC: Final = "/ghost/pose"
ODOM_TOPIC: Final = "/odom"
CAMERA_TOPIC: Final = "/camera/image"
CAMERA_FRAME: Final = "camera"
ODOM_TYPE: Final = "nav_msgs/msg/Odometry"

WARNING_EVENTS: Final = frozenset({"estop", "watchdog", "run_end", "disconnected"})

FOXGLOVE_CHANNELS: Final[dict[str, Any]] = {
    TF_TOPIC: FrameTransform,
    LOG_TOPIC: Log,
    CAR_POSE_TOPIC: PoseInFrame,
    GHOST_POSE_TOPIC: PoseInFrame,
    CAMERA_TOPIC: CompressedImage,
}
"""Topic -> the Foxglove message class on it (``get_schema()`` gives the protobuf schema)."""


class PlanarPose:
    """Planar pose integrated from speed and yaw rate (x forward, y left, heading in rad)."""

    def __init__(self) -> None:
        self.x = self.y = self.heading = 0.0

    def step(self, speed: float, yaw_rate: float, dt: float) -> None:
        self.x += speed * math.cos(self.heading) * dt
        self.y += speed * math.sin(self.heading) * dt
        self.heading += yaw_rate * dt

    def set(self, other: PlanarPose) -> None:
        self.x, self.y, self.heading = other.x, other.y, other.heading

    def wxyz(self) -> tuple[float, float, float, float]:
        half = 0.5 * self.heading
        return (math.cos(half), 0.0, 0.0, math.sin(half))


@dataclass
class Tracker:
    """The car's and the ghost's poses, stepped once per station tick."""

    car: PlanarPose
    ghost: PlanarPose
    last_t: float | None = None

    @classmethod
    def new(cls) -> Tracker:
        return cls(PlanarPose(), PlanarPose())

    def step(self, t: float, car: tuple[float, float], ghost: tuple[float, float] | None) -> None:
        """Advance to station time ``t`` (s) with the car's measured (speed, yaw rate) and the
        Smith model's; ``ghost`` None (Smith off) puts the ghost on the car."""
        dt = 0.0 if self.last_t is None else max(t - self.last_t, 0.0)
        self.last_t = t
        self.car.step(car[0], car[1], dt)
        if ghost is None:
            self.ghost.set(self.car)
        else:
            self.ghost.step(ghost[0], ghost[1], dt)


def timestamp(epoch_ns: int) -> Timestamp:
    return Timestamp(sec=epoch_ns // 1_000_000_000, nsec=epoch_ns % 1_000_000_000)


def _pose(p: PlanarPose) -> Pose:
    w, x, y, z = p.wxyz()
    return Pose(position=Vector3(x=p.x, y=p.y, z=0.0), orientation=Quaternion(x=x, y=y, z=z, w=w))


def _transform(epoch_ns: int, child: str, p: PlanarPose) -> FrameTransform:
    w, x, y, z = p.wxyz()
    return FrameTransform(
        timestamp=timestamp(epoch_ns),
        parent_frame_id=FIXED_FRAME,
        child_frame_id=child,
        translation=Vector3(x=p.x, y=p.y, z=0.0),
        rotation=Quaternion(x=x, y=y, z=z, w=w),
    )


def pose_messages(epoch_ns: int, tracker: Tracker) -> list[tuple[str, Any]]:
    """(topic, Foxglove message) pairs for the tracker's current poses: two transforms on
    ``/tf`` (car, ghost) and a pose on each pose topic."""
    return [
        (TF_TOPIC, _transform(epoch_ns, CAR_FRAME, tracker.car)),
        (TF_TOPIC, _transform(epoch_ns, GHOST_FRAME, tracker.ghost)),
        (
            CAR_POSE_TOPIC,
            PoseInFrame(
                timestamp=timestamp(epoch_ns), frame_id=FIXED_FRAME, pose=_pose(tracker.car)
            ),
        ),
        (
            GHOST_POSE_TOPIC,
            PoseInFrame(
                timestamp=timestamp(epoch_ns), frame_id=FIXED_FRAME, pose=_pose(tracker.ghost)
            ),
        ),
    ]


def event_log(epoch_ns: int, event: str, detail: str) -> Log:
    """An event (arm, estop, run start, ...) as a Foxglove log line; stops are warnings."""
    level = LogLevel.Warning if event in WARNING_EVENTS else LogLevel.Info
    return Log(
        timestamp=timestamp(epoch_ns),
        level=level,
        message=f"{event}: {detail}" if detail else event,
        name="teleop-station",
        file="",
        line=0,
    )


DRIVE_TOPIC: Final = "/drive"


class RosDrive:
    """What the car was told (its status's setpoint) as CDR-encoded
    ``ackermann_msgs/msg/AckermannDriveStamped``, with its ``ros2msg`` schema text for MCAP."""

    def __init__(self) -> None:
        from teleop_runtime.ros2_types import DRIVE_TYPE, typestore

        self.type = DRIVE_TYPE
        self.store = typestore()
        self.schema_text, _ = self.store.generate_msgdef(DRIVE_TYPE, ros_version=2)
        t = self.store.types
        self._msg = t[DRIVE_TYPE]
        self._drive = t["ackermann_msgs/msg/AckermannDrive"]
        self._header = t["std_msgs/msg/Header"]
        self._time = t["builtin_interfaces/msg/Time"]

    def encode(self, epoch_ns: int, speed: float, steering_angle: float) -> bytes:
        msg = self._msg(
            header=self._header(
                stamp=self._time(sec=epoch_ns // 1_000_000_000, nanosec=epoch_ns % 1_000_000_000),
                frame_id=CAR_FRAME,
            ),
            drive=self._drive(
                steering_angle=steering_angle,
                steering_angle_velocity=0.0,
                speed=speed,
                acceleration=0.0,
                jerk=0.0,
            ),
        )
        return bytes(self.store.serialize_cdr(msg, self.type))


class RosOdometry:
    """The car's odometry (integrated pose, measured speed and yaw rate) as CDR-encoded
    ``nav_msgs/msg/Odometry``, with its ``ros2msg`` schema text for MCAP."""

    def __init__(self) -> None:
        import numpy as np
        from rosbags.typesys import Stores, get_typestore

        self._np = np
        self.store = get_typestore(Stores.ROS2_JAZZY)
        self.schema_text, _ = self.store.generate_msgdef(ODOM_TYPE, ros_version=2)
        t = self.store.types
        self._msg = t[ODOM_TYPE]
        self._header = t["std_msgs/msg/Header"]
        self._time = t["builtin_interfaces/msg/Time"]
        self._pwc = t["geometry_msgs/msg/PoseWithCovariance"]
        self._twc = t["geometry_msgs/msg/TwistWithCovariance"]
        self._pose = t["geometry_msgs/msg/Pose"]
        self._point = t["geometry_msgs/msg/Point"]
        self._quat = t["geometry_msgs/msg/Quaternion"]
        self._twist = t["geometry_msgs/msg/Twist"]
        self._vec = t["geometry_msgs/msg/Vector3"]

    def encode(self, epoch_ns: int, pose: PlanarPose, speed: float, yaw_rate: float) -> bytes:
        w, x, y, z = pose.wxyz()
        zeros = self._np.zeros(36)
        msg = self._msg(
            header=self._header(
                stamp=self._time(sec=epoch_ns // 1_000_000_000, nanosec=epoch_ns % 1_000_000_000),
                frame_id=FIXED_FRAME,
            ),
            child_frame_id=CAR_FRAME,
            pose=self._pwc(
                pose=self._pose(
                    position=self._point(x=pose.x, y=pose.y, z=0.0),
                    orientation=self._quat(x=x, y=y, z=z, w=w),
                ),
                covariance=zeros,
            ),
            twist=self._twc(
                twist=self._twist(
                    linear=self._vec(x=speed, y=0.0, z=0.0),
                    angular=self._vec(x=0.0, y=0.0, z=yaw_rate),
                ),
                covariance=zeros,
            ),
        )
        return bytes(self.store.serialize_cdr(msg, ODOM_TYPE))


def camera_image(epoch_ns: int, jpeg: bytes) -> CompressedImage:
    """A camera frame as ``foxglove.CompressedImage`` (JPEG), stamped with its capture time."""
    return CompressedImage(
        timestamp=timestamp(epoch_ns), frame_id=CAMERA_FRAME, data=jpeg, format="jpeg"
    )
