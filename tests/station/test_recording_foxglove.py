"""Recordings that Foxglove and ROS tools read: log times in Unix epoch ns, events as
``foxglove.Log``, the car's and the ghost's poses as ``foxglove.FrameTransform`` and
``foxglove.PoseInFrame``, the car's odometry as ROS 2 ``nav_msgs/msg/Odometry``; read back with
independent readers (mcap's protobuf and ROS 2 decoders, rosbags)."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoders
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from rosbags.typesys import Stores, get_typestore

from station.recording import Recorder, read_recording, recording_metadata


def _record(path: Path, ros2: bool) -> tuple[float, float]:
    """Two seconds of a car driving a left arc at 2 m/s, 0.5 rad/s, the ghost 10% faster; an
    arm and an estop event. Returns the wall-clock window around the recording, s."""
    wall0 = time.time()
    t0 = time.monotonic()
    with Recorder(path, {"vehicle_id": "car0"}, ros2=ros2) as rec:
        rec.log("/events", {"t_station_s": t0, "event": "arm", "detail": "dashboard"})
        for k in range(401):
            rec.log_poses(t0 + k * 0.005, (2.0, 0.5), (2.2, 0.55))
        rec.log("/events", {"t_station_s": t0 + 2.0, "event": "estop", "detail": "key"})
    return wall0, time.time() + 2.0


def _messages(path: Path) -> list[tuple[str, str, int, Any]]:
    out = []
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[ProtobufDecoders(), Ros2Decoders()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(
            topics=["/foxglove/log", "/tf", "/car/pose", "/ghost/pose", "/odom"],
            log_time_order=True,
        ):
            assert schema is not None
            out.append((channel.topic, schema.name, message.log_time, decoded))
    return out


def test_schema_names_epoch_times_and_poses(tmp_path: Path) -> None:
    path = tmp_path / "fox.mcap"
    wall0, wall1 = _record(path, ros2=False)
    meta = recording_metadata(path)["teleop"]
    assert meta["time_base"] == "unix_epoch_ns"
    offset = int(meta["epoch_offset_ns"])
    assert abs(offset - (time.time_ns() - time.monotonic_ns())) < 60e9

    got = _messages(path)
    schemas = {topic: name for topic, name, _, _ in got}
    assert schemas == {
        "/foxglove/log": "foxglove.Log",
        "/tf": "foxglove.FrameTransform",
        "/car/pose": "foxglove.PoseInFrame",
        "/ghost/pose": "foxglove.PoseInFrame",
    }
    for _, _, log_time, _ in got:
        assert wall0 - 60 < log_time / 1e9 < wall1 + 60  # within a minute of the wall clock

    logs = [d for topic, _, _, d in got if topic == "/foxglove/log"]
    assert [m.message for m in logs] == ["arm: dashboard", "estop: key"]
    assert logs[1].level > logs[0].level  # an estop is a warning

    # 2 s on a circle of radius 4 m (2 m/s / 0.5 rad/s): heading 1 rad
    last_car = [d for topic, _, _, d in got if topic == "/car/pose"][-1]
    heading = 2.0 * math.atan2(last_car.pose.orientation.z, last_car.pose.orientation.w)
    assert abs(heading - 1.0) < 0.01
    r = 4.0
    assert abs(last_car.pose.position.x - r * math.sin(1.0)) < 0.05
    assert abs(last_car.pose.position.y - r * (1 - math.cos(1.0))) < 0.05
    assert last_car.frame_id == "odom"
    last_ghost = [d for topic, _, _, d in got if topic == "/ghost/pose"][-1]
    assert last_ghost.pose.position.x > last_car.pose.position.x

    frames = {d.child_frame_id for topic, _, _, d in got if topic == "/tf"}
    assert frames == {"base_link", "ghost"}
    poses = [t for topic, _, t, _ in got if topic == "/car/pose"]
    assert 90 <= len(poses) <= 102  # at most 50 Hz over 2 s, though logged at 200 Hz
    # the JSON channels keep their station clock in the message and share the time base
    events = list(read_recording(path))
    assert [m["event"] for _, m, _ in events] == ["arm", "estop"]
    assert events[0][2] == round(events[0][1]["t_station_s"] * 1e9) + offset


def test_ros2_odometry_channel_reads_with_rosbags_and_mcap_ros2(tmp_path: Path) -> None:
    path = tmp_path / "ros.mcap"
    _record(path, ros2=True)
    odoms = [d for topic, _, _, d in _messages(path) if topic == "/odom"]
    assert len(odoms) > 90
    last = odoms[-1]
    assert last.header.frame_id == "odom"
    assert last.child_frame_id == "base_link"
    assert last.twist.twist.linear.x == 2.0
    assert last.twist.twist.angular.z == 0.5

    store = get_typestore(Stores.ROS2_HUMBLE)
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        odom_channel = next(c for c in summary.channels.values() if c.topic == "/odom")
        schema = summary.schemas[odom_channel.schema_id]
        assert (schema.name, schema.encoding, odom_channel.message_encoding) == (
            "nav_msgs/msg/Odometry",
            "ros2msg",
            "cdr",
        )
        raw = [m for _, c, m in reader.iter_messages(topics=["/odom"])]
    msg: Any = store.deserialize_cdr(raw[-1].data, "nav_msgs/msg/Odometry")
    assert msg.pose.pose.position.x == last.pose.pose.position.x
    stamp_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    assert stamp_ns == raw[-1].log_time


def test_ros2_drive_channel_carries_the_cars_setpoint(tmp_path: Path) -> None:
    """``/drive`` is what the car was told (its status's setpoint), as ackermann_msgs, readable
    by mcap's ROS 2 decoder (which parses the recorded schema text) and by rosbags."""
    path = tmp_path / "drive.mcap"
    t0 = time.monotonic()
    with Recorder(path, {"vehicle_id": "car0"}, ros2=True) as rec:
        for k in range(10):
            rec.log_drive(t0 + 0.1 * k, 0.25 * k, -0.01 * k)
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[Ros2Decoders()])
        got = [
            (schema.name if schema else None, m.log_time, d)
            for schema, _, m, d in reader.iter_decoded_messages(topics=["/drive"])
        ]
    assert [g[0] for g in got] == ["ackermann_msgs/msg/AckermannDriveStamped"] * 10
    assert got[-1][2].drive.speed == 2.25
    assert abs(got[-1][2].drive.steering_angle + 0.09) < 1e-6  # float32 on the wire
    stamp = got[-1][2].header.stamp
    assert stamp.sec * 1_000_000_000 + stamp.nanosec == got[-1][1]
    with Recorder(tmp_path / "plain.mcap") as rec:  # without ROS 2 channels: nothing, no error
        rec.log_drive(t0, 1.0, 0.0)


def test_bad_pose_time_is_refused(tmp_path: Path) -> None:
    import pytest

    with Recorder(tmp_path / "bad.mcap") as rec, pytest.raises(ValueError, match="finite"):
        rec.log_poses(math.nan, (0.0, 0.0), None)
    assert rec.messages_written == 0
