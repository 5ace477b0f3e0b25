"""``teleop-station --foxglove-port 8765``: the recordings' channels live, over ``foxglove-sdk``'s
WebSocket server (protocol ``foxglove.websocket.v1``), for Foxglove's app.

The same topics and schemas as a recording (:mod:`station.recording`): the JSON signal groups
(``/operator``, ``/vehicle``, ``/energy``, ``/link``, ``/events``) with their JSON schemas,
``/foxglove/log``, ``/tf``, ``/car/pose`` and ``/ghost/pose`` as Foxglove's protobuf messages;
message times are Unix epoch ns, as in the files. The per-tick groups and the poses go out at
most every :data:`~station.recording.POSE_PERIOD_S` (50 Hz, what a plot or a 3D panel shows),
events and vehicle feedback as they come.

The server runs in its own ``foxglove.Context``, so nothing else in the process logs to it, and
its own threads (Rust); the loop's listener only encodes and hands the messages over. With no
client subscribed a channel drops what it is given.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any

import foxglove

from station import scene
from station.recording import POSE_PERIOD_S, SIGNAL_GROUPS, encode_json
from station.runtime import StationRuntime, snapshot_messages

log = logging.getLogger(__name__)

LIVE_TOPICS = ("/operator", "/vehicle", "/energy", "/link", "/events")


class FoxgloveLive:
    """Start with the constructor, stop with :meth:`stop` (idempotent)."""

    def __init__(self, runtime: StationRuntime, host: str, port: int) -> None:
        self.runtime = runtime
        self.context = foxglove.Context()
        self.epoch_offset_ns = time.time_ns() - time.monotonic_ns()
        self._json: dict[str, foxglove.Channel] = {
            topic: foxglove.Channel(
                topic,
                schema=SIGNAL_GROUPS[topic],
                message_encoding="json",
                context=self.context,
            )
            for topic in LIVE_TOPICS
        }
        self._messages: dict[str, foxglove.Channel] = {}
        for topic, cls in scene.FOXGLOVE_CHANNELS.items():
            schema = cls.get_schema()
            self._messages[topic] = foxglove.Channel(
                topic, schema=schema, message_encoding=schema.encoding, context=self.context
            )
        self.server = foxglove.start_server(
            name="teleop-station", host=host, port=port, context=self.context
        )
        self.port = int(self.server.port)
        self._tracker = scene.Tracker.new()
        self._next_s = -math.inf
        self._stopped = False
        runtime.listeners.append(self._on_tick)
        runtime.message_sinks.append(self._on_message)
        runtime.video.listeners.append(self._on_frame)
        log.info("foxglove live server on ws://%s:%d", host, self.port)

    def _epoch_ns(self, t_station_s: float) -> int:
        return round(t_station_s * 1e9) + self.epoch_offset_ns

    def _on_tick(self, s: Any) -> None:
        smith = self.runtime.controller.smith_on
        self._tracker.step(s.t, s.y_r, s.yhat if smith else None)
        if s.t < self._next_s:
            return
        self._next_s = s.t + POSE_PERIOD_S
        t_ns = self._epoch_ns(s.t)
        for topic, message in snapshot_messages(s):
            self._json[topic].log(encode_json(topic, message), log_time=t_ns)
        for topic, msg in scene.pose_messages(t_ns, self._tracker):
            self._messages[topic].log(msg.encode(), log_time=t_ns)

    def _on_message(self, topic: str, message: dict[str, Any]) -> None:
        t_ns = self._epoch_ns(float(message["t_station_s"]))
        channel = self._json.get(topic)
        if channel is not None:
            channel.log(encode_json(topic, message), log_time=t_ns)
        if topic == "/events":
            entry = scene.event_log(t_ns, str(message["event"]), str(message["detail"]))
            self._messages[scene.LOG_TOPIC].log(entry.encode(), log_time=t_ns)

    def _on_frame(self, shown: Any) -> None:
        t_ns = self._epoch_ns(shown.captured_s)
        msg = scene.camera_image(t_ns, shown.frame.jpeg)
        self._messages[scene.CAMERA_TOPIC].log(msg.encode(), log_time=t_ns)

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        for registry, item in (
            (self.runtime.listeners, self._on_tick),
            (self.runtime.message_sinks, self._on_message),
            (self.runtime.video.listeners, self._on_frame),
        ):
            if item in registry:
                registry.remove(item)  # type: ignore[arg-type]
        self.server.stop()
        for channel in [*self._json.values(), *self._messages.values()]:
            channel.close()
