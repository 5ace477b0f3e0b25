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
from teleop_core.keys import (
    ALL_VEHICLES_DESCRIBED,
    ALL_VEHICLES_STATUS,
    parse_alive,
    vehicle_keys,
)
from teleop_core.wire import (
    ControlMessage,
    LinkConfig,
    Status,
    TrackMessage,
    WireError,
    decode_time_reply,
    peek_stamp,
)
from teleop_runtime.perf import PerfProbe
from teleop_runtime.zenoh_io import declare_control_publisher, zenoh_config

log = logging.getLogger(__name__)

VIDEO_RING = 4
"""Frames the video subscriber holds for its thread; older ones are dropped."""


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
        self.vehicle_id = settings.vehicle_id
        self.keys = vehicle_keys(settings.vehicle_id)
        self.session: zenoh.Session | None = None
        self._declared: list[Any] = []
        """The declarations for the car driven (re-made by :meth:`retarget`)."""
        self._fleet_declared: list[Any] = []
        self._ctl_pub: zenoh.Publisher | None = None
        self.fleet = Fleet()
        """Every car up, from the liveliness tokens and statuses of all cars."""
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
        self._alive_keys: set[str] = set()
        self._stop = threading.Event()
        self._sync_thread: threading.Thread | None = None
        self.time_queries = 0
        self.time_replies = 0

    def open(self) -> None:
        s = self.settings
        self.session = zenoh.open(
            zenoh_config(s.mode, s.listen, s.connect, s.multicast_scouting, s.zenoh_config_file)
        )
        self._declare_car()
        self._fleet_declared += [
            self.session.liveliness().declare_subscriber(
                ALL_VEHICLES_DESCRIBED, self._on_fleet_alive, history=True
            ),
            self.session.declare_subscriber(ALL_VEHICLES_STATUS, self._on_fleet_status),
        ]
        self._sync_thread = threading.Thread(target=self._sync_loop, name="time-sync", daemon=True)
        self._sync_thread.start()

    def _declare_car(self) -> None:
        assert self.session is not None
        k = self.keys
        self._cmd_pub = declare_control_publisher(self.session, k.command)
        self._cfg_pub = self.session.declare_publisher(
            k.config, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._faults_pub = self.session.declare_publisher(
            k.faults, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._ctl_pub = self.session.declare_publisher(
            k.control, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._declared += [
            self._cmd_pub,
            self._cfg_pub,
            self._faults_pub,
            self._ctl_pub,
            self.session.declare_subscriber(k.feedback, self._on_feedback),
            self.session.declare_subscriber(k.status, self._on_status),
            self.session.liveliness().declare_subscriber(
                k.alive + "/**", self._on_alive, history=True
            ),
        ]
        # Frames are large and arrive on zenoh's receiving thread like the feedback: handled
        # there, each frame's copy, decode and recording would hold the interpreter while the
        # feedback behind it waits. The subscriber only rings them (in zenoh, without the GIL;
        # the oldest dropped when the station falls behind, as a camera should be) and a thread
        # of its own takes them.
        video = self.session.declare_subscriber(k.video, zenoh.handlers.RingChannel(VIDEO_RING))
        self._declared.append(video)
        # the thread waits on the subscriber's channel, not on the subscriber (which must stay
        # free to be undeclared): undeclaring closes the channel and ends the thread
        threading.Thread(
            target=self._video_rx, args=(video.handler,), name="video-rx", daemon=True
        ).start()

    def _undeclare(self, declared: list[Any]) -> None:
        for d in reversed(declared):
            try:
                d.undeclare()
            except Exception as e:  # a session already gone must not stop the shutdown
                log.warning("undeclare failed: %s", e)
        declared.clear()

    def retarget(self, vehicle_id: str) -> None:
        """Drive another car: the publishers and subscribers of the old one are undeclared and
        the new one's declared on the same session (call between two loop ticks)."""
        self._undeclare(self._declared)
        self._cmd_pub = self._cfg_pub = self._faults_pub = self._ctl_pub = None
        self.vehicle_id = vehicle_id
        self.keys = vehicle_keys(vehicle_id)
        self.status, self.status_at, self._alive_keys = None, -1e9, set()
        self.alive = False
        if self.session is not None:
            self._declare_car()

    def close(self) -> None:
        self._stop.set()
        if self._sync_thread is not None:
            self._sync_thread.join(2.0)
        self._undeclare(self._declared)
        self._undeclare(self._fleet_declared)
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

    def publish_control(self, msg: ControlMessage) -> None:
        if self._ctl_pub is not None:
            self._ctl_pub.put(msg.to_json())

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
            status = Status.from_json(data, self.vehicle_id)
        except WireError:
            self.status_dropped += 1
            return
        self.status = json.loads(data)
        self.status_at = time.monotonic()
        if self.on_status is not None:
            self.on_status(status, self.status_at)

    def fetch_track(self, timeout_s: float = 2.0) -> TrackMessage | None:
        """Ask the car driven for its track (its ``track`` queryable); None without an answer.
        Blocks up to ``timeout_s``: call it off zenoh's and the control loop's threads. A
        malformed answer raises :class:`WireError`."""
        session, vehicle_id = self.session, self.vehicle_id
        if session is None:
            return None
        for reply in session.get(vehicle_keys(vehicle_id).track, timeout=timeout_s):
            if reply.ok is not None:
                return TrackMessage.from_json(reply.ok.payload.to_bytes(), vehicle_id)
        return None

    def _video_rx(self, frames: Any) -> None:
        """The video subscriber's frames, until it is undeclared."""
        while True:
            try:
                sample = frames.recv()
            except zenoh.ZError:  # closed: undeclared (the link closed, another car driven)
                return
            if self.on_video is not None:
                self.on_video(sample.payload.to_bytes())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if not key.startswith(self.keys.alive):
            return  # a token of the car driven before a switch
        if sample.kind == zenoh.SampleKind.PUT:
            self._alive_keys.add(key)
        else:
            self._alive_keys.discard(key)
        self.alive = bool(self._alive_keys)

    def _on_fleet_alive(self, sample: zenoh.Sample) -> None:
        parsed = parse_alive(str(sample.key_expr))
        if parsed is not None:
            self.fleet.alive(*parsed, sample.kind == zenoh.SampleKind.PUT, time.monotonic())

    def _on_fleet_status(self, sample: zenoh.Sample) -> None:
        # every car's status at 10 Hz reaches every station: keep the bytes, decode only the
        # newest per car, when the fleet is listed
        self.fleet.status(str(sample.key_expr), sample.payload.to_bytes(), time.monotonic())

    def _sync_loop(self) -> None:
        while not self._stop.wait(self.settings.time_sync_s):
            session = self.session
            if session is None:
                return
            t_send = time.monotonic()
            self.time_queries += 1
            try:
                vehicle_id = self.vehicle_id
                replies = session.get(self.keys.time, timeout=1.0)
                for reply in replies:
                    t_recv = time.monotonic()
                    if reply.ok is None:
                        continue
                    try:
                        tr = decode_time_reply(reply.ok.payload.to_bytes(), vehicle_id)
                    except WireError:
                        self.controller.dropped["malformed"] += 1
                        continue
                    if vehicle_id != self.vehicle_id:
                        break  # the station switched cars during the query
                    self.controller.add_clock_sample(t_send, tr.stamp_s, t_recv)
                    self.time_replies += 1
            except Exception as e:  # zenoh closing under us at shutdown
                if not self._stop.is_set():
                    log.warning("time sync query failed: %s", e)


MAX_FLEET = 1024
"""Cars whose statuses the fleet keeps (statuses under other ids beyond it are ignored)."""


class Fleet:
    """The cars that are up: a car appears with its liveliness token and goes with it; its
    descriptive token gives backend, owner and state, its status (all cars' are subscribed)
    speed, delay and latches. Written in zenoh's threads, read by the API (a lock)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._cars: dict[str, dict[str, Any]] = {}
        self._raw: dict[str, tuple[bytes, float]] = {}
        self._status: dict[str, tuple[Status, float]] = {}
        self.status_dropped = 0

    def alive(self, vehicle_id: str, info: dict[str, str] | None, up: bool, now: float) -> None:
        with self._lock:
            car = self._cars.setdefault(vehicle_id, {"tokens": 0, "info": None, "since": now})
            if info is None:
                car["tokens"] = 1 if up else 0
                if not up:
                    del self._cars[vehicle_id]
                    self._status.pop(vehicle_id, None)
                    self._raw.pop(vehicle_id, None)
            elif up:
                car["info"] = info
            elif car["info"] == info:
                car["info"] = None
            if vehicle_id in self._cars and not car["tokens"] and car["info"] is None:
                del self._cars[vehicle_id]

    def status(self, key: str, data: bytes, now: float) -> None:
        """A status as it arrived on ``teleop/<id>/status`` (decoded by :meth:`vehicles`)."""
        parts = key.split("/")
        if len(parts) == 3 and (parts[1] in self._raw or len(self._raw) < MAX_FLEET):
            self._raw[parts[1]] = (data, now)  # one reference swap: no lock needed

    def _decoded(self) -> dict[str, tuple[Status, float]]:
        for vid, (data, at) in list(self._raw.items()):
            if vid in self._status and self._status[vid][1] == at:
                continue
            try:
                self._status[vid] = (Status.from_json(data, vid), at)
            except WireError:
                self.status_dropped += 1
        return self._status

    def vehicles(self, now: float) -> list[dict[str, Any]]:
        """One row per car that is up, by id."""
        with self._lock:
            cars = {k: dict(v) for k, v in self._cars.items()}
            statuses = dict(self._decoded())
        out = []
        for vid in sorted(cars):
            info = cars[vid]["info"] or {}
            st, at = statuses.get(vid, (None, None))
            control = st.control if st is not None else None
            owner = control.get("owner") if control is not None else None
            free = bool(control.get("free")) if control is not None else None
            if isinstance(owner, dict) and not free:
                owner_name = owner.get("station")
            else:  # the car's status does not say: its liveliness token's owner chunk
                owner_name = None if info.get("owner") in (None, "free") else info["owner"]
            latch = None
            if st is not None and (st.estop or st.watchdog_tripped):
                latch = "estop" if st.estop else "watchdog"
            out.append(
                {
                    "id": vid,
                    "backend": info.get("backend") or (st.backend if st else None),
                    "state": info.get("state"),
                    "owner": owner_name,
                    "free": free,
                    "owner_session": owner.get("session") if isinstance(owner, dict) else None,
                    "speed": st.speed if st is not None else None,
                    "delay_forward_s": st.delay_forward_s if st is not None else None,
                    "armed": st.armed if st is not None else None,
                    "latch": latch,
                    "status_age_s": None if at is None else now - at,
                }
            )
        return out
