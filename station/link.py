"""The station's zenoh side: command and config publishers, feedback/status subscribers, the
vehicle's liveliness, and the clock-offset round trips to its ``time`` queryable.

Zenoh callbacks only hand bytes over (deque appends, a reference swap); all control happens in
the operator loop's thread.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from station.operator import OperatorController
from station.settings import StationSettings
from teleop_core.faults import FaultConfig
from teleop_core.keys import vehicle_keys
from teleop_core.wire import LinkConfig, Status, WireError, decode_time_reply, peek_stamp
from teleop_runtime.perf import PerfProbe
from teleop_runtime.zenoh_io import declare_control_publisher, zenoh_config

log = logging.getLogger(__name__)


class StationLink:
    """Open with :meth:`open`, close with :meth:`close` (undeclares all, then the session)."""

    def __init__(
        self,
        settings: StationSettings,
        controller: OperatorController,
        perf: PerfProbe | None = None,
    ) -> None:
        self.perf = perf
        self.settings = settings
        self.controller = controller
        self.keys = vehicle_keys(settings.vehicle_id)
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        self._cmd_pub: zenoh.Publisher | None = None
        self._cfg_pub: zenoh.Publisher | None = None
        self._faults_pub: zenoh.Publisher | None = None
        self.status: dict[str, Any] | None = None
        self.status_at = -1e9
        self.on_status: Callable[[Status, float], None] | None = None
        """Called with each valid status and its arrival time (station clock), in zenoh's thread."""
        self.on_video: Callable[[bytes], None] | None = None
        """Called with each camera frame's bytes as they arrive, in zenoh's thread."""
        self.status_dropped = 0
        self.alive = False
        self._stop = threading.Event()
        self._sync_thread: threading.Thread | None = None
        self.time_queries = 0
        self.time_replies = 0

    def open(self) -> None:
        s = self.settings
        self.session = zenoh.open(
            zenoh_config(s.mode, s.listen, s.connect, s.multicast_scouting, s.zenoh_config_file)
        )
        k = self.keys
        self._cmd_pub = declare_control_publisher(self.session, k.command)
        self._cfg_pub = self.session.declare_publisher(
            k.config, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._faults_pub = self.session.declare_publisher(
            k.faults, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._declared += [
            self._cmd_pub,
            self._cfg_pub,
            self._faults_pub,
            self.session.declare_subscriber(k.feedback, self._on_feedback),
            self.session.declare_subscriber(k.status, self._on_status),
            self.session.declare_subscriber(k.video, self._on_video),
            self.session.liveliness().declare_subscriber(k.alive, self._on_alive, history=True),
        ]
        self._sync_thread = threading.Thread(target=self._sync_loop, name="time-sync", daemon=True)
        self._sync_thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._sync_thread is not None:
            self._sync_thread.join(2.0)
        for d in reversed(self._declared):
            try:
                d.undeclare()
            except Exception as e:  # a session already gone must not stop the shutdown
                log.warning("undeclare failed: %s", e)
        self._declared.clear()
        if self.session is not None:
            self.session.close()  # type: ignore[no-untyped-call]
            self.session = None

    def publish_command(self, data: bytes) -> None:
        if self._cmd_pub is not None:
            self._cmd_pub.put(data)

    def publish_config(self, cfg: LinkConfig) -> None:
        if self._cfg_pub is not None:
            self._cfg_pub.put(cfg.to_json())

    def publish_faults(self, faults: FaultConfig) -> None:
        if self._faults_pub is not None:
            self._faults_pub.put(faults.to_json())

    # callbacks, zenoh's threads -----------------------------------------------------------

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        data = sample.payload.to_bytes()
        if self.perf is not None:
            stamp = peek_stamp(data)
            if stamp is not None:
                self.perf.arrival_s.add(t - stamp)
        self.controller.submit_feedback(data)

    def _on_status(self, sample: zenoh.Sample) -> None:
        data = sample.payload.to_bytes()
        try:
            status = Status.from_json(data, self.settings.vehicle_id)
        except WireError:
            self.status_dropped += 1
            return
        self.status = json.loads(data)
        self.status_at = time.monotonic()
        if self.on_status is not None:
            self.on_status(status, self.status_at)

    def _on_video(self, sample: zenoh.Sample) -> None:
        if self.on_video is not None:
            self.on_video(sample.payload.to_bytes())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        self.alive = sample.kind == zenoh.SampleKind.PUT

    def _sync_loop(self) -> None:
        while not self._stop.wait(self.settings.time_sync_s):
            session = self.session
            if session is None:
                return
            t_send = time.monotonic()
            self.time_queries += 1
            try:
                replies = session.get(self.keys.time, timeout=1.0)
                for reply in replies:
                    t_recv = time.monotonic()
                    if reply.ok is None:
                        continue
                    try:
                        tr = decode_time_reply(
                            reply.ok.payload.to_bytes(), self.settings.vehicle_id
                        )
                    except WireError:
                        self.controller.dropped["malformed"] += 1
                        continue
                    self.controller.add_clock_sample(t_send, tr.stamp_s, t_recv)
                    self.time_replies += 1
            except Exception as e:  # zenoh closing under us at shutdown
                if not self._stop.is_set():
                    log.warning("time sync query failed: %s", e)
