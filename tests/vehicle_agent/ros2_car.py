"""The car's ROS 2 side for the ROS 2 backend's tests, written with ``zenoh-ros2-sdk`` (an
rmw_zenoh implementation independent of this project's): it subscribes the drive topic
(``ackermann_msgs/msg/AckermannDriveStamped``), runs a first-order speed plant on the commanded
speed, and publishes ``nav_msgs/msg/Odometry`` at a fixed rate.

    python ros2_car.py --router-port PORT [--distro humble|jazzy] [--tau 0.5] [--rate 100]

Prints ``ready`` once its entities are declared. Commands on stdin, one reply line (JSON) each:
``state`` (the last drive command and counts), ``topics`` (the graph as ``ros2 topic list -t``
sees it, from the liveliness tokens), ``pause`` / ``resume`` (odometry publishing), ``quit``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber
from zenoh_ros2_sdk.discovery import get_topic_info, get_topic_names_and_types
from zenoh_ros2_sdk.message_registry import get_registry

MSGS = Path(__file__).resolve().parent / "ros2_msgs"
DRIVE = "ackermann_msgs/msg/AckermannDriveStamped"
ODOM = "nav_msgs/msg/Odometry"


class Car:
    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.lock = threading.Lock()
        self.speed = 0.0
        self.command: tuple[float, float] = (0.0, 0.0)
        self.drive_count = 0
        self.paused = threading.Event()
        self.stop = threading.Event()
        hash_ = "TypeHashNotSupported" if args.distro == "humble" else None
        common: dict[str, Any] = {
            "router_ip": "127.0.0.1",
            "router_port": args.router_port,
            "domain_id": args.domain_id,
            "type_hash": hash_,
        }
        self.sub = ROS2Subscriber(
            args.drive_topic, DRIVE, self.on_drive, node_name="car_mux", **common
        )
        self.pub = ROS2Publisher(args.odom_topic, ODOM, node_name="car_odom", **common)
        self.types = self.pub.session_mgr.store.types

    def on_drive(self, msg: Any) -> None:
        with self.lock:
            self.command = (float(msg.drive.speed), float(msg.drive.steering_angle))
            self.drive_count += 1

    def run(self) -> None:
        dt = 1.0 / self.args.rate
        t = self.types
        next_t = time.monotonic()
        while not self.stop.is_set():
            with self.lock:
                v_set, steer = self.command
                self.speed += dt / self.args.tau * (v_set - self.speed)
                v = self.speed
            if not self.paused.is_set():
                now = time.time_ns()
                self.pub.publish(
                    header=t["std_msgs/msg/Header"](
                        stamp=t["builtin_interfaces/msg/Time"](
                            sec=now // 1_000_000_000, nanosec=now % 1_000_000_000
                        ),
                        frame_id="odom",
                    ),
                    child_frame_id="base_link",
                    pose=t["geometry_msgs/msg/PoseWithCovariance"](
                        pose=t["geometry_msgs/msg/Pose"](
                            position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                            orientation=t["geometry_msgs/msg/Quaternion"](
                                x=0.0, y=0.0, z=0.0, w=1.0
                            ),
                        ),
                        covariance=np.zeros(36),
                    ),
                    twist=t["geometry_msgs/msg/TwistWithCovariance"](
                        twist=t["geometry_msgs/msg/Twist"](
                            linear=t["geometry_msgs/msg/Vector3"](x=v, y=0.0, z=0.0),
                            angular=t["geometry_msgs/msg/Vector3"](
                                x=0.0, y=0.0, z=v * math.tan(steer) / 0.33
                            ),
                        ),
                        covariance=np.zeros(36),
                    ),
                )
            next_t += dt
            time.sleep(max(0.0, next_t - time.monotonic()))

    def reply(self, line: str) -> dict[str, Any]:
        if line == "state":
            with self.lock:
                return {
                    "speed": self.speed,
                    "command": list(self.command),
                    "drive_count": self.drive_count,
                }
        if line == "topics":
            port = self.args.router_port
            topics = get_topic_names_and_types(
                domain_id=self.args.domain_id, router_port=port, timeout=1.0
            )
            info = get_topic_info(
                self.args.drive_topic,
                domain_id=self.args.domain_id,
                router_port=port,
                timeout=1.0,
                verbose=True,
            )
            return {
                "topics": {name: types for name, types in topics},
                "drive_publishers": []
                if info is None
                else [
                    {"node": p.node_name, "type_hash": p.type_hash, "qos": p.qos}
                    for p in info.publishers
                ],
            }
        if line == "pause":
            self.paused.set()
            return {"paused": True}
        if line == "resume":
            self.paused.clear()
            return {"paused": False}
        return {"error": f"unknown command {line!r}"}


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--router-port", type=int, required=True)
    p.add_argument("--domain-id", type=int, default=0)
    p.add_argument("--distro", choices=["humble", "jazzy"], default="jazzy")
    p.add_argument("--tau", type=float, default=0.5)
    p.add_argument("--rate", type=float, default=100.0)
    p.add_argument("--drive-topic", default="/drive")
    p.add_argument("--odom-topic", default="/odom")
    args = p.parse_args()
    get_registry(str(MSGS))  # before any entity: the definitions come from here, never fetched
    car = Car(args)
    thread = threading.Thread(target=car.run, daemon=True)
    thread.start()
    print("ready", flush=True)
    for raw in sys.stdin:
        line = raw.strip()
        if line == "quit":
            break
        print(json.dumps(car.reply(line)), flush=True)
    car.stop.set()
    thread.join(1.0)
    car.sub.close()
    car.pub.close()


if __name__ == "__main__":
    main()
