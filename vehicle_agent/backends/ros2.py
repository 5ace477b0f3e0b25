"""ROS 2 drive backend: the car's own ROS 2 stack (``f1tenth_system``: ``ackermann_mux``,
``vesc_driver``, the safety node) drives the motors; this backend is one more ROS 2 node on it,
speaking ``rmw_zenoh`` (ROS 2's zenoh middleware) directly, so no ROS installation is needed.

It publishes ``ackermann_msgs/msg/AckermannDriveStamped`` (speed, steering angle) on a topic
(``/drive``, or an ``ackermann_mux`` input such as ``/teleop``) and reads speed and yaw rate from
``nav_msgs/msg/Odometry`` (``twist.twist.linear.x``, ``twist.twist.angular.z``) on ``/odom``.

What ``rmw_zenoh`` puts on the wire (its ``docs/design.md`` and ``liveliness_utils.cpp``):

- data key expression ``<domain>/<topic without leading slash>/<DDS type>/<type hash>``, the DDS
  type being ``ackermann_msgs::msg::dds_::AckermannDriveStamped_``; the type hash is
  ``RIHS01_<sha256>`` (Iron and later: computed here by ``rosbags``' ``hash_rihs01``) or the
  literal ``TypeHashNotSupported`` (Humble);
- payload: CDR, little-endian, with its 4-byte encapsulation header (``rosbags``'
  ``serialize_cdr``);
- attachment: zenoh-ext serialization of ``(int64 sequence number, int64 source timestamp ns,
  source GID)``; the GID is ``RMW_GID_STORAGE_SIZE`` bytes (16 from Iron on, 24 on Humble),
  length-prefixed as zenoh-ext serializes a byte sequence;
- graph discovery: liveliness tokens
  ``@ros2_lv/<domain>/<zid>/<node id>/<node id>/NN/<enclave>/<namespace>/<node>`` for the node
  and ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node>/
  <mangled topic>/<DDS type>/<type hash>/<qos>`` for the publisher and the subscription, names
  mangled with ``/`` -> ``%``; ``ros2 topic list`` on the car then shows both topics.

The odometry subscription matches any type hash (``.../nav_msgs::msg::dds_::Odometry_/*``), so a
Humble and a Jazzy car both feed it; samples that do not decode as ``Odometry`` are dropped and
counted (``odom_malformed``). Odometry older than ``odom_timeout_s`` (or none yet) is stale: the
measurement then keeps the last values and :meth:`Ros2Backend.health` says so (the agent puts it
in its status). ``stop`` publishes a zero command (speed and steering 0).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Final, Literal

import zenoh
from rosbags.typesys.store import Typestore
from zenoh.ext import Int64, z_deserialize, z_serialize

from teleop_runtime.closing import ClosesOnExit
from teleop_runtime.ros2_types import DRIVE_TYPE, ODOM_TYPE, typestore
from teleop_runtime.zenoh_io import zenoh_config
from vehicle_agent.backends.base import Measurement
from vehicle_agent.backends.topics import validate_topic

log = logging.getLogger(__name__)

Distro = Literal["humble", "jazzy"]

TYPE_HASH_NOT_SUPPORTED: Final = "TypeHashNotSupported"
ADMIN_SPACE: Final = "@ros2_lv"
DEFAULT_QOS: Final = "::,10:,:,:,,"
"""rmw_zenoh's QoS token for the default profile: reliable, volatile, keep last 10."""
GID_SIZE: Final[dict[str, int]] = {"humble": 24, "jazzy": 16}


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``, the type segment of rmw_zenoh's keys."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(store: Typestore, ros_type: str, distro: Distro) -> str:
    """The type hash segment: ``RIHS01_…`` from Iron on, ``TypeHashNotSupported`` on Humble."""
    if distro == "humble":
        return TYPE_HASH_NOT_SUPPORTED
    return str(store.hash_rihs01(ros_type))


def mangle(name: str) -> str:
    """rmw_zenoh's name mangling in liveliness tokens: ``/`` -> ``%``; the root is ``%``."""
    return "%" if name in ("", "/") else name.replace("/", "%")


def topic_key(domain_id: int, topic: str, ros_type: str, hash_: str) -> str:
    return f"{domain_id}/{topic.lstrip('/')}/{dds_type_name(ros_type)}/{hash_}"


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's attachment: zenoh-ext serialized ``(int64, int64, bytes)``."""
    return bytes(z_serialize((Int64(seq), Int64(stamp_ns), gid)).to_bytes())


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """Inverse of :func:`encode_attachment`; raises ``zenoh.ext.ZDeserializeError``."""
    seq, stamp, gid = z_deserialize(tuple[Int64, Int64, bytes], zenoh.ZBytes(data))
    return int(seq), int(stamp), bytes(gid)


@dataclass(frozen=True)
class Ros2Config:
    """Where the car's ROS 2 graph is and which topics to use."""

    router: str = "tcp/127.0.0.1:7447"
    """The zenoh router rmw_zenoh's sessions connect to (``ros2 run rmw_zenoh_cpp rmw_zenohd``)."""
    domain_id: int = 0
    """``ROS_DOMAIN_ID`` of the car's graph, 0..232."""
    distro: Distro = "jazzy"
    """Type hashes: ``humble`` (TypeHashNotSupported, 24-byte GIDs) or ``jazzy`` (RIHS01,
    16-byte GIDs; also Iron, Kilted, Rolling)."""
    drive_topic: str = "/drive"
    odom_topic: str = "/odom"
    odom_timeout_s: float = 0.2
    """Odometry older than this is stale, s."""
    node_name: str = "teleop_vehicle_agent"
    frame_id: str = "base_link"
    """``header.frame_id`` of the drive commands."""

    def __post_init__(self) -> None:
        proto, sep, addr = self.router.partition("/")
        if not sep or not proto or not addr:
            raise ValueError(
                f"router: require an endpoint like tcp/127.0.0.1:7447, got {self.router!r}"
            )
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id: require 0..232, got {self.domain_id}")
        if self.distro not in GID_SIZE:
            raise ValueError(f"distro: require humble or jazzy, got {self.distro!r}")
        for name in ("drive_topic", "odom_topic"):
            try:
                validate_topic(getattr(self, name))
            except ValueError as e:
                raise ValueError(f"{name}: {e}") from None
        if not (math.isfinite(self.odom_timeout_s) and self.odom_timeout_s > 0):
            raise ValueError(f"odom_timeout_s: require > 0, got {self.odom_timeout_s}")


class Ros2Backend(ClosesOnExit):
    """Drive backend for a ROS 2 car over rmw_zenoh; opens its own zenoh session at construction.

    Counters: ``drive_published`` drive commands sent, ``odom_received`` odometry samples
    decoded, ``odom_malformed`` samples dropped because they did not decode.
    """

    name = "ros2"

    def __init__(self, config: Ros2Config) -> None:
        self.config = config
        self.store = typestore()
        self._drive_cls = self.store.types[DRIVE_TYPE]
        self._drive_inner = self.store.types["ackermann_msgs/msg/AckermannDrive"]
        self._header = self.store.types["std_msgs/msg/Header"]
        self._time = self.store.types["builtin_interfaces/msg/Time"]
        self.drive_hash = type_hash(self.store, DRIVE_TYPE, config.distro)
        self.odom_hash = type_hash(self.store, ODOM_TYPE, config.distro)
        self.drive_key = topic_key(
            config.domain_id, config.drive_topic, DRIVE_TYPE, self.drive_hash
        )
        self.odom_key = topic_key(config.domain_id, config.odom_topic, ODOM_TYPE, "*")
        self.gid = os.urandom(GID_SIZE[config.distro])
        self.drive_published = 0
        self.odom_received = 0
        self.odom_malformed = 0
        self._lock = threading.Lock()
        self._seq = 0
        self._odom: tuple[float, float, float] | None = None
        """(monotonic receive time, speed m/s, yaw rate rad/s) of the latest odometry."""
        self._closed = False
        conf = zenoh_config("peer", listen=["tcp/127.0.0.1:0"], connect=[config.router])
        self._session = zenoh.open(conf)
        zid = str(self._session.info.zid())
        self.tokens = liveliness_keys(config, zid, self.drive_hash, self.odom_hash)
        self._publisher = self._session.declare_publisher(
            self.drive_key, congestion_control=zenoh.CongestionControl.DROP, express=True
        )
        self._subscriber = self._session.declare_subscriber(self.odom_key, self._on_odom)
        self._tokens = [self._session.liveliness().declare_token(k) for k in self.tokens]
        log.info(
            "ros2 backend: %s on %s, odometry from %s (router %s, domain %d, %s)",
            DRIVE_TYPE,
            config.drive_topic,
            config.odom_topic,
            config.router,
            config.domain_id,
            config.distro,
        )

    @property
    def closed(self) -> bool:
        return self._closed

    def odom_age_s(self, now_s: float | None = None) -> float | None:
        """Seconds since the latest odometry arrived (monotonic), None before the first."""
        odom = self._odom
        if odom is None:
            return None
        return (time.monotonic() if now_s is None else now_s) - odom[0]

    def odom_stale(self) -> bool:
        age = self.odom_age_s()
        return age is None or age > self.config.odom_timeout_s

    def health(self) -> dict[str, Any]:
        """What the agent's status reports about the ROS side."""
        age = self.odom_age_s()
        return {
            "odom_stale": self.odom_stale(),
            "odom_age_s": None if age is None else round(age, 4),
            "odom_received": self.odom_received,
            "odom_malformed": self.odom_malformed,
            "drive_published": self.drive_published,
        }

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement:
        """Publish the setpoints as one drive command; return the latest odometry.

        ``dt`` is unused: the car's own stack closes the speed loop. Raises ValueError for a
        non-finite setpoint before anything is sent.
        """
        if not (math.isfinite(speed_setpoint_mps) and math.isfinite(steering_rad)):
            raise ValueError(
                f"require finite setpoints, got speed {speed_setpoint_mps}, steering {steering_rad}"
            )
        self._publish(speed_setpoint_mps, steering_rad)
        odom = self._odom
        speed, yaw = (0.0, 0.0) if odom is None else (odom[1], odom[2])
        return Measurement(speed_mps=speed, yaw_rate_rps=yaw, steering_rad=steering_rad)

    def stop(self) -> None:
        """Publish a zero command (speed 0, steering 0); safe to repeat, nothing once closed."""
        self._publish(0.0, 0.0)

    def close(self) -> None:
        """Stop, then undeclare the tokens, subscription and publisher and close the session."""
        try:
            self.stop()
        finally:
            self._release()

    def _release(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        declared: list[zenoh.LivelinessToken | zenoh.Subscriber[None] | zenoh.Publisher] = [
            *reversed(self._tokens),
            self._subscriber,
            self._publisher,
        ]
        for d in declared:
            try:
                d.undeclare()  # type: ignore[no-untyped-call]
            except zenoh.ZError as e:
                log.warning("undeclare failed: %s", e)
        self._session.close()  # type: ignore[no-untyped-call]

    def _publish(self, speed_mps: float, steering_rad: float) -> None:
        stamp_ns = time.time_ns()
        msg = self._drive_cls(
            header=self._header(
                stamp=self._time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                frame_id=self.config.frame_id,
            ),
            drive=self._drive_inner(
                steering_angle=steering_rad,
                steering_angle_velocity=0.0,
                speed=speed_mps,
                acceleration=0.0,
                jerk=0.0,
            ),
        )
        payload = bytes(self.store.serialize_cdr(msg, DRIVE_TYPE))
        with self._lock:
            if self._closed:
                return
            self._seq += 1
            attachment = encode_attachment(self._seq, stamp_ns, self.gid)
            self._publisher.put(payload, attachment=attachment)
            self.drive_published += 1

    def _on_odom(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        try:
            msg: Any = self.store.deserialize_cdr(sample.payload.to_bytes(), ODOM_TYPE)
            speed = float(msg.twist.twist.linear.x)
            yaw = float(msg.twist.twist.angular.z)
        except Exception:
            # rosbags raises assorted errors (struct, index, value) on a payload that is not an
            # Odometry: whatever it raises, the sample is dropped and counted
            self.odom_malformed += 1
            return
        if not (math.isfinite(speed) and math.isfinite(yaw)):
            self.odom_malformed += 1
            return
        self._odom = (t, speed, yaw)
        self.odom_received += 1


def liveliness_keys(config: Ros2Config, zid: str, drive_hash: str, odom_hash: str) -> list[str]:
    """The node's, the drive publisher's and the odometry subscription's liveliness tokens.

    The subscription advertises the hash of the configured distro (it accepts any).
    """
    node_id = 0
    prefix = f"{ADMIN_SPACE}/{config.domain_id}/{zid}/{node_id}"
    node = f"%/%/{mangle(config.node_name)}"
    return [
        f"{prefix}/{node_id}/NN/{node}",
        f"{prefix}/1/MP/{node}/{mangle(config.drive_topic)}/{dds_type_name(DRIVE_TYPE)}/"
        f"{drive_hash}/{DEFAULT_QOS}",
        f"{prefix}/2/MS/{node}/{mangle(config.odom_topic)}/{dds_type_name(ODOM_TYPE)}/"
        f"{odom_hash}/{DEFAULT_QOS}",
    ]
