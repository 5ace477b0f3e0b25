"""The station's recorder: runs and sessions as MCAP files, and their CSV export.

One channel per signal group (:data:`SIGNAL_GROUPS`), each with a JSON schema (schema encoding
``jsonschema``) and JSON-encoded messages (message encoding ``json``), the pairing that Foxglove
Studio and PlotJuggler both read. Beside them, Foxglove's well-known messages (protobuf, schemas
from ``foxglove-sdk``, see :mod:`station.scene`): each event also as a ``foxglove.Log`` on
``/foxglove/log``, the car's and the Smith ghost's poses as ``foxglove.FrameTransform`` on
``/tf`` and ``foxglove.PoseInFrame`` on ``/car/pose`` and ``/ghost/pose``; optionally the car's
odometry as ROS 2 ``nav_msgs/msg/Odometry`` (CDR) on ``/odom``.

Every JSON message carries ``t_station_s``, the station's monotonic clock in seconds. MCAP log
times are Unix epoch nanoseconds, so that Foxglove shows the wall-clock date and a car-side
rosbag lines up: ``log_time = round(t_station_s * 1e9) + epoch_offset_ns``, the offset
(wall clock minus monotonic clock) taken once when the file is opened and stored in the
metadata (``epoch_offset_ns``) so the station's clock can be recovered. Vehicle
feedback keeps the vehicle's own stamp too (``t_vehicle_s``); its ``t_station_s`` is that stamp
mapped with the measured offset (offset = vehicle clock - station clock, so
``t_station_s = t_vehicle_s - clock_offset_s``).

:meth:`Recorder.log` validates and JSON-encodes the message in the caller's thread and appends
the bytes to a bounded queue; a writer thread adds them to the file every 20 ms. Writing directly
costs about 10 µs a message, but whoever fills a chunk also indexes, compresses and writes it, a
5-15 ms stall, longer than a 200 Hz tick; hence the thread. A full queue drops the message (the
caller never blocks) and counts it in :attr:`Recorder.messages_dropped`. docs/recording.md gives
the measured costs.

The MCAP format: https://mcap.dev/spec. Foxglove's JSON-schema reader needs ``"type"`` to be one
string, ``"properties"`` on every object and ``"items"`` on every array; the schemas keep to that.
"""

from __future__ import annotations

import csv
import json
import math
import numbers
import threading
import time
from collections import deque
from collections.abc import Iterator
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import IO, Any, Final

from mcap.reader import make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from station import scene
from teleop_runtime.closing import ClosesOnExit

JSON_SCHEMA_DIALECT: Final = "https://json-schema.org/draft/2020-12/schema"
METADATA_NAME: Final = "teleop"
PAIR_FIELDS: Final = ("speed", "steering")
QUEUE_SIZE: Final = 65536
CHUNK_SIZE: Final = 256 * 1024
DRAIN_PERIOD_S: Final = 0.02
POSE_PERIOD_S: Final = 0.02
"""Poses are written at most this often (50 Hz), s; they are integrated every tick."""
TIME_BASE: Final = "unix_epoch_ns"


def _pair(description: str) -> dict[str, Any]:
    return {
        "type": "array",
        "description": f"{description}; [speed, steering] (channel 0 longitudinal, 1 steering)",
        "items": {"type": "number"},
        "minItems": 2,
        "maxItems": 2,
    }


def _number(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _string(description: str) -> dict[str, Any]:
    return {"type": "string", "description": description}


def _group(title: str, description: str, properties: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": {
            "t_station_s": _number("station monotonic clock, s"),
            **properties,
        },
        "required": ["t_station_s", *properties],
    }


SIGNAL_GROUPS: Final[dict[str, dict[str, Any]]] = {
    "/operator": _group(
        "teleop.Operator",
        "operator wave port (eq. 8), one sample per station loop tick",
        {
            "x_o": _pair("operator command, normalized [-1, 1]"),
            "y_o": _pair("response shown to the operator (m/s, rad/s)"),
            "u_o": _pair("forward wave variable sent to the vehicle"),
            "v_o": _pair("backward wave variable entering the operator port"),
        },
    ),
    "/vehicle": _group(
        "teleop.Vehicle",
        "vehicle feedback as received; t_station_s = t_vehicle_s - clock_offset_s",
        {
            "t_vehicle_s": _number("the vehicle's own stamp, vehicle clock, s"),
            "x_r": _pair("command at the vehicle port"),
            "y_r": _pair("vehicle response (m/s, rad/s)"),
            "u_r": _pair("backward wave variable sent by the vehicle"),
            "v_r": _pair("forward wave variable the vehicle received"),
            "seq": {"type": "integer", "description": "the vehicle's sequence number"},
        },
    ),
    "/energy": _group(
        "teleop.Energy",
        "cumulative energies per channel",
        {
            "channel": _pair("energy stored in the channel"),
            "terminal": _pair("energy exchanged at the port terminals"),
            "dissipation_operator": _pair("cumulative dissipation of the operator port"),
            "dissipation_vehicle": _pair("cumulative dissipation of the vehicle port"),
            "vehicle_termination": _pair(
                "energy into the vehicle termination, integral x_r y_r dt"
            ),
            "vehicle_port": _pair("wave energy the vehicle port took from the channel"),
        },
    ),
    "/link": _group(
        "teleop.Link",
        "measured link: one-way delays, round trip and clock offset",
        {
            "delay_forward_s": _number("measured delay station -> vehicle, s"),
            "delay_back_s": _number("measured delay vehicle -> station, s"),
            "round_trip_s": _number("measured round trip, s"),
            "clock_offset_s": _number("estimated vehicle clock - station clock, s"),
        },
    ),
    "/config": _group(
        "teleop.Config",
        "the whole configuration after a change",
        {
            "config": {
                "type": "object",
                "description": "the whole configuration, free-form",
                "properties": {},
                "additionalProperties": True,
            },
            "source": _string("who changed it (rest, viser, dashboard, startup, ...)"),
        },
    ),
    "/events": _group(
        "teleop.Event",
        "discrete events: arm, estop, watchdog, input changes, run start/end",
        {
            "event": _string("event name"),
            "detail": _string("free text"),
        },
    ),
    "/audit": _group(
        "teleop.Audit",
        "safety actions (arm, disarm, e-stop, config, faults, runs, latches) and who asked",
        {
            "action": _string("what was done"),
            "source": _string("rest, websocket, viser, wheel, vehicle, station or run"),
            "client": _string("host:port of the client that asked; empty if not a network one"),
            "detail": _string("free text"),
        },
    ),
}

_REQUIRED: Final[dict[str, frozenset[str]]] = {
    topic: frozenset(schema["required"]) for topic, schema in SIGNAL_GROUPS.items()
}


def _software_version() -> str:
    try:
        return version("teleop-wave")
    except PackageNotFoundError:
        return "unknown"


def _plain(value: Any) -> Any:
    """numpy arrays and scalars (anything with ``tolist``) as lists and Python numbers."""
    tolist = getattr(value, "tolist", None)
    if tolist is None:
        raise TypeError(f"{type(value).__name__} is not JSON serializable")
    return tolist()


def _finite_or_none(value: Any) -> Any:
    """JSON has no NaN or infinity (Foxglove's parser rejects them): write them as null."""
    if hasattr(value, "tolist"):
        value = value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: _finite_or_none(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [_finite_or_none(item) for item in value]
    return value


def encode_json(topic: str, message: dict[str, Any]) -> bytes:
    """``message`` as compact JSON (numpy as lists, NaN and infinities as null); ValueError
    naming ``topic`` when JSON cannot hold it."""
    try:
        try:
            text = json.dumps(message, allow_nan=False, separators=(",", ":"), default=_plain)
        except ValueError:
            text = json.dumps(
                _finite_or_none(message), allow_nan=False, separators=(",", ":"), default=_plain
            )
    except (TypeError, ValueError, RecursionError) as error:
        raise ValueError(f"{topic}: cannot encode message as JSON: {error}") from error
    return text.encode()


class RecorderClosedError(RuntimeError):
    """A message offered to a recorder that was closed: nothing was written."""


class Recorder(ClosesOnExit):
    """Writes one MCAP file: a channel per :data:`SIGNAL_GROUPS` topic, zstd-compressed chunks.

    ``metadata`` (string values) goes into the file's ``teleop`` metadata record, next to
    ``software_version``, e.g. ``vehicle_id`` and ``config`` (the starting config as JSON).
    :meth:`log` is safe from any thread and never blocks; :meth:`close` (idempotent) drains the
    queue and writes the summary and indexes, so readers can seek.
    """

    def __init__(
        self, path: Path, metadata: dict[str, str] | None = None, ros2: bool = False
    ) -> None:
        self.epoch_offset_ns = time.time_ns() - time.monotonic_ns()
        """Wall clock minus monotonic clock when the file was opened, ns."""
        entries = {
            "software_version": _software_version(),
            "time_base": TIME_BASE,
            "epoch_offset_ns": str(self.epoch_offset_ns),
            **(metadata or {}),
        }
        for key, value in entries.items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ValueError(f"metadata {key!r}: keys and values must be strings")
        self._path = Path(path)
        self._stream = self._path.open("wb")
        try:
            self._writer = Writer(
                self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD
            )
            self._writer.start(
                library=f"teleop-wave {entries['software_version']}; {LIBRARY_IDENTIFIER}"
            )
            self._channels: dict[str, int] = {}
            for topic, schema in SIGNAL_GROUPS.items():
                self._register(
                    topic, schema["title"], SchemaEncoding.JSONSchema, json.dumps(schema).encode(),
                    MessageEncoding.JSON,
                )  # fmt: skip
            for topic, cls in scene.FOXGLOVE_CHANNELS.items():
                fox = cls.get_schema()
                self._register(topic, fox.name, fox.encoding, fox.data, fox.encoding)
            self._odometry: scene.RosOdometry | None = None
            self._drive: scene.RosDrive | None = None
            if ros2:
                self._drive = scene.RosDrive()
                self._register(
                    scene.DRIVE_TOPIC, self._drive.type, SchemaEncoding.ROS2,
                    self._drive.schema_text.encode(), MessageEncoding.CDR,
                )  # fmt: skip
                self._odometry = scene.RosOdometry()
                self._register(
                    scene.ODOM_TOPIC, scene.ODOM_TYPE, SchemaEncoding.ROS2,
                    self._odometry.schema_text.encode(), MessageEncoding.CDR,
                )  # fmt: skip
            self._writer.add_metadata(METADATA_NAME, entries)
        except BaseException:
            self._stream.close()
            raise
        self._queue: deque[tuple[int, int, bytes]] = deque()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._closed = False
        self._written = 0
        self._dropped = 0
        self._error: BaseException | None = None
        self._tracker = scene.Tracker.new()
        self._next_pose_s = -math.inf
        self._thread = threading.Thread(
            target=self._drain, name=f"recorder:{self._path.name}", daemon=True
        )
        self._thread.start()

    def _register(
        self, topic: str, name: str, encoding: str, schema: bytes, message_encoding: str
    ) -> None:
        """One channel of the recording and its schema."""
        schema_id = self._writer.register_schema(name=name, encoding=encoding, data=schema)
        self._channels[topic] = self._writer.register_channel(
            topic=topic, message_encoding=message_encoding, schema_id=schema_id
        )

    @property
    def path(self) -> Path:
        return self._path

    @property
    def messages_written(self) -> int:
        """Messages in the file so far (all accepted ones once :meth:`close` returned)."""
        return self._written

    @property
    def messages_dropped(self) -> int:
        """Messages lost to a full queue or a failed writer."""
        return self._dropped

    def epoch_ns(self, t_station_s: float) -> int:
        """A station monotonic time, s, as this file's log time: Unix epoch ns."""
        return round(t_station_s * 1e9) + self.epoch_offset_ns

    def log(self, topic: str, message: dict[str, Any], log_time_ns: int | None = None) -> None:
        """Record ``message`` on ``topic`` at ``t_station_s`` (or at ``log_time_ns``, station
        monotonic ns, when given); the file's log time is that instant in Unix epoch ns.
        An ``/events`` message is also written as a ``foxglove.Log``.

        Raises ValueError for an unknown topic, a missing required field, a ``t_station_s``
        that is not a finite number >= 0, a negative log time or a value JSON cannot hold;
        RuntimeError once closed. numpy arrays and scalars are written as lists and numbers,
        NaN and infinities as null.
        """
        required = _REQUIRED.get(topic)
        if required is None:
            raise ValueError(f"unknown topic {topic!r}; known: {', '.join(SIGNAL_GROUPS)}")
        missing = required - message.keys()
        if missing:
            raise ValueError(f"{topic}: missing field(s) {', '.join(sorted(missing))}")
        if log_time_ns is None:
            t = message["t_station_s"]
            seconds = float(t) if isinstance(t, numbers.Real) and not isinstance(t, bool) else -1.0
            if not 0.0 <= seconds < math.inf:
                raise ValueError(f"{topic}: t_station_s must be a finite number >= 0, got {t!r}")
            log_time_ns = round(seconds * 1e9)
        elif log_time_ns < 0:
            raise ValueError(f"{topic}: log_time_ns must be >= 0, got {log_time_ns}")
        epoch_ns = log_time_ns + self.epoch_offset_ns
        items = [(self._channels[topic], epoch_ns, encode_json(topic, message))]
        if topic == "/events":
            entry = scene.event_log(epoch_ns, str(message["event"]), str(message["detail"]))
            items.append((self._channels[scene.LOG_TOPIC], epoch_ns, entry.encode()))
        self._enqueue(items)

    def log_poses(
        self, t_station_s: float, car: tuple[float, float], ghost: tuple[float, float] | None
    ) -> None:
        """Integrate the car's pose from its measured (speed m/s, yaw rate rad/s) and the
        ghost's from the Smith model's (None: Smith off, the ghost sits on the car) up to
        ``t_station_s``; write both (``/tf``, ``/car/pose``, ``/ghost/pose``, ``/odom``) at most
        every :data:`POSE_PERIOD_S`. Call it every tick: the integration needs every step."""
        if not math.isfinite(t_station_s):
            raise ValueError(f"log_poses: t_station_s must be finite, got {t_station_s}")
        self._tracker.step(t_station_s, car, ghost)
        # a microsecond's slack: ticks a pose period apart must not miss it by rounding
        if t_station_s < self._next_pose_s - 1e-6:
            return
        self._next_pose_s = t_station_s + POSE_PERIOD_S
        epoch_ns = self.epoch_ns(t_station_s)
        items = [
            (self._channels[topic], epoch_ns, msg.encode())
            for topic, msg in scene.pose_messages(epoch_ns, self._tracker)
        ]
        if self._odometry is not None:
            data = self._odometry.encode(epoch_ns, self._tracker.car, car[0], car[1])
            items.append((self._channels[scene.ODOM_TOPIC], epoch_ns, data))
        self._enqueue(items)

    def log_drive(self, t_station_s: float, speed: float, steering_angle: float) -> None:
        """What the car was told (its status's setpoint: m/s, rad) on ``/drive``, when the
        recording has ROS 2 channels."""
        if self._drive is None:
            return
        epoch_ns = self.epoch_ns(t_station_s)
        data = self._drive.encode(epoch_ns, speed, steering_angle)
        self._enqueue([(self._channels[scene.DRIVE_TOPIC], epoch_ns, data)])

    def log_image(self, t_station_s: float, jpeg: bytes) -> None:
        """A camera frame captured at ``t_station_s`` (station clock) on ``/camera/image``."""
        if not math.isfinite(t_station_s) or t_station_s < 0:
            raise ValueError(f"log_image: t_station_s must be finite and >= 0, got {t_station_s}")
        epoch_ns = self.epoch_ns(t_station_s)
        data = scene.camera_image(epoch_ns, jpeg).encode()
        self._enqueue([(self._channels[scene.CAMERA_TOPIC], epoch_ns, data)])

    def _enqueue(self, items: list[tuple[int, int, bytes]]) -> None:
        with self._lock:
            if self._closed:
                raise RecorderClosedError(f"recorder {self._path} is closed")
            for item in items:
                if len(self._queue) < QUEUE_SIZE:
                    self._queue.append(item)
                else:
                    self._dropped += 1

    def close(self) -> None:
        """Write what is queued, then the summary; the first call re-raises a writer failure."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._thread.join()
        try:
            if self._error is None:
                self._writer.finish()  # type: ignore[no-untyped-call]  # untyped in mcap
        finally:
            self._stream.close()
        if self._error is not None:
            raise RuntimeError(f"recorder {self._path} failed") from self._error

    def _drain(self) -> None:
        # Waking per message would make the caller and this thread trade the GIL on every log;
        # waking every DRAIN_PERIOD_S costs the caller only a deque append.
        sequence: dict[int, int] = dict.fromkeys(self._channels.values(), 0)
        while True:
            stopping = self._stop.wait(DRAIN_PERIOD_S)
            while self._queue:
                channel_id, log_time_ns, data = self._queue.popleft()
                if self._error is not None:
                    self._count_drop()
                    continue
                sequence[channel_id] += 1
                try:
                    self._writer.add_message(
                        channel_id=channel_id,
                        log_time=log_time_ns,
                        data=data,
                        publish_time=log_time_ns,
                        sequence=sequence[channel_id],
                    )
                except Exception as error:  # disk full, closed stream: keep the loop alive
                    self._error = error
                    self._count_drop()
                    continue
                self._written += 1
            if stopping:
                return

    def _count_drop(self) -> None:
        with self._lock:
            self._dropped += 1


def read_recording(path: Path) -> Iterator[tuple[str, dict[str, Any], int]]:
    """Yield ``(topic, message, log_time_ns)`` of the JSON signal groups in log-time order (log
    times in Unix epoch ns); the Foxglove and ROS 2 channels are for their own readers."""
    with Path(path).open("rb") as stream:
        reader = make_reader(stream)
        for _schema, channel, message in reader.iter_messages(
            topics=list(SIGNAL_GROUPS), log_time_order=True
        ):
            yield channel.topic, json.loads(message.data), message.log_time


def recording_metadata(path: Path) -> dict[str, dict[str, str]]:
    """The file's metadata records by name (the recorder writes one, ``teleop``)."""
    with Path(path).open("rb") as stream:
        reader = make_reader(stream)
        return {record.name: dict(record.metadata) for record in reader.iter_metadata()}


def _columns(topic: str, key: str) -> list[str]:
    schema = SIGNAL_GROUPS.get(topic, {}).get("properties", {}).get(key)
    if schema is not None and schema["type"] == "array" and schema.get("maxItems") == 2:
        return [f"{key}.{name}" for name in PAIR_FIELDS]
    return [key]


def _cells(topic: str, key: str, value: Any) -> dict[str, Any]:
    names = _columns(topic, key)
    if len(names) == 2 and isinstance(value, list) and len(value) == 2:
        return dict(zip(names, value, strict=True))
    if isinstance(value, dict | list):
        return {key: json.dumps(value, separators=(",", ":"))}
    return {key: value}


def export_csv(mcap_path: Path, out: IO[str] | Path) -> int:
    """Write the recording as one wide CSV; returns the number of rows (messages).

    Columns: ``topic``, ``t_station_s``, then every declared field of every topic in
    :data:`SIGNAL_GROUPS` order (pairs as ``name.speed``, ``name.steering``, objects as JSON),
    then any undeclared field found in the file. A row fills only its topic's columns.
    """
    header = ["topic", "t_station_s"]
    for topic, schema in SIGNAL_GROUPS.items():
        for key in schema["properties"]:
            header += [c for c in _columns(topic, key) if c not in header]
    seen = set(header)
    for topic, message, _ in read_recording(mcap_path):
        for key, value in message.items():
            for column in _cells(topic, key, value):
                if column not in seen:
                    seen.add(column)
                    header.append(column)
    if isinstance(out, Path):
        with out.open("w", newline="", encoding="utf-8") as stream:
            return _write_csv(mcap_path, header, stream)
    return _write_csv(mcap_path, header, out)


def _write_csv(mcap_path: Path, header: list[str], stream: IO[str]) -> int:
    writer = csv.DictWriter(stream, fieldnames=header, lineterminator="\n")
    writer.writeheader()
    rows = 0
    for topic, message, _ in read_recording(mcap_path):
        row: dict[str, Any] = {}
        for key, value in message.items():
            row.update(_cells(topic, key, value))
        row["topic"] = topic
        writer.writerow(row)
        rows += 1
    return rows
