"""The running vehicle agent: zenoh session, declarations, and the fixed-rate loop around a
:class:`~vehicle_agent.control.VehicleController`.

Zenoh callbacks only hand raw bytes to the controller (a deque append); decoding, the link
emulator and all control happen in the loop's thread, so the control law is single-threaded.
The ``time`` queryable answers from zenoh's thread with ``time.monotonic()`` (pure encoding).
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time

import numpy as np
import zenoh

from teleop_core.keys import VehicleKeys, describe_alive, vehicle_keys
from teleop_core.track import track_csv_text
from teleop_core.wire import TimeReply, TrackMessage, VehicleFeedback, encode, peek_stamp
from teleop_runtime.closing import ClosesOnExit
from teleop_runtime.loop import control_loop
from teleop_runtime.perf import PerfProbe
from teleop_runtime.zenoh_io import (
    declare_control_publisher,
    declare_telemetry_publisher,
    declare_video_publisher,
    zenoh_config,
)
from vehicle_agent.audit import SafetyAudit
from vehicle_agent.backends import (
    DriveBackend,
    ReportsHealth,
    ReportsWorld,
    SimBackend,
    max_speed_mps,
    steering_range_rad,
)
from vehicle_agent.camera_process import CameraProcess
from vehicle_agent.control import ControllerConfig, Limits, VehicleController
from vehicle_agent.settings import VehicleSettings

log = logging.getLogger(__name__)


def limits_from(settings: VehicleSettings) -> Limits:
    """The agent's limits: the settings' ones, intersected with what the backend allows."""
    low, high = -settings.max_steer_rad, settings.max_steer_rad
    backend_range = steering_range_rad(settings)
    if backend_range is not None:
        b_low, b_high = backend_range
        if not b_low < 0 < b_high:
            raise ValueError(
                f"max_steer_rad: the {settings.backend} calibration allows steering only in "
                f"[{b_low:.4f}, {b_high:.4f}] rad, which does not contain straight ahead"
            )
        if b_low > low or b_high < high:
            log.info(
                "steering limited to [%.4f, %.4f] rad by the %s calibration",
                max(low, b_low),
                min(high, b_high),
                settings.backend,
            )
        low, high = max(low, b_low), min(high, b_high)
    max_speed = settings.max_speed
    backend_speed = max_speed_mps(settings)
    if backend_speed is not None:
        if backend_speed <= 0.0:
            raise ValueError(
                f"max_speed: the {settings.backend} ERPM limit allows no speed (offset too large)"
            )
        if backend_speed < max_speed:
            log.info(
                "speed limited to %.3f m/s by the %s ERPM limit", backend_speed, settings.backend
            )
            max_speed = backend_speed
    return Limits(
        max_speed_mps=max_speed,
        steer_min_rad=low,
        steer_max_rad=high,
        max_accel_mps2=settings.max_accel,
        decel_mps2=settings.decel,
    )


def controller_config(settings: VehicleSettings) -> ControllerConfig:
    return ControllerConfig(
        vehicle_id=settings.vehicle_id,
        period_s=settings.period_s,
        watchdog_s=settings.watchdog_s,
        limits=limits_from(settings),
        params=settings.vehicle_params(),
        bumpless_s=settings.bumpless_s,
        status_period_s=1.0 / settings.status_rate,
        phase_lock=settings.phase_lock,
        arrival_margin_s=settings.phase_lock_margin_s,
    )


class VehicleAgent(ClosesOnExit):
    """Open with :meth:`start` (or ``with``), stop with :meth:`close`.

    ``close`` stops the loop, sends the backend its stop command, stops the camera's process,
    then undeclares everything and closes the zenoh session, and finally closes the backend.
    ``failed`` is set when the loop stopped on an error (the backend has then been stopped
    already).
    """

    def __init__(
        self, settings: VehicleSettings, backend: DriveBackend, camera: CameraProcess | None = None
    ) -> None:
        self.settings = settings
        self.backend = backend
        self.keys: VehicleKeys = vehicle_keys(settings.vehicle_id)
        rng = np.random.default_rng(settings.seed)
        self.controller = VehicleController(controller_config(settings), backend, rng)
        self.loop = control_loop(
            settings, settings.period_s, self._tick, self._loop_failed, "vehicle-loop"
        )
        self.perf = PerfProbe(settings.period_s)
        """Timing samples for ``teleop-bench live``, served on the ``perf`` queryable."""
        self.audit = SafetyAudit(settings.vehicle_id)
        self.failed = threading.Event()
        self.publish_errors = 0
        self._session: zenoh.Session | None = None
        self._declared: list[
            zenoh.Publisher | zenoh.Subscriber[None] | zenoh.Queryable[None] | zenoh.LivelinessToken
        ] = []
        self._feedback_pub: zenoh.Publisher | None = None
        self._status_pub: zenoh.Publisher | None = None
        self._video_pub: zenoh.Publisher | None = None
        self._track_reply = b""
        """The ``track`` queryable's answer (a backend that reports its world)."""
        self.camera = camera
        """The camera's own process (``--camera``, opened), publishing from when the control
        loop runs; the agent closes it."""
        self._sim = backend if isinstance(backend, SimBackend) else None
        """The simulator, whose pose the tick shares with the camera."""
        self._closed = False
        self._declared_alive: str | None = None
        self._alive_key: str | None = None
        """The descriptive liveliness token wanted (backend, owner, state); a thread of its own
        re-declares it when it changes, so the loop never waits on zenoh for it."""
        self._alive_token: zenoh.LivelinessToken | None = None
        self._alive_changed = threading.Condition()
        self._alive_thread: threading.Thread | None = None
        self._handovers_seen = 0
        self._law_faults_seen = 0

    def __enter__(self) -> VehicleAgent:
        self.start()
        return self

    def start(self) -> None:
        s = self.settings
        conf = zenoh_config(s.mode, s.listen, s.connect, s.multicast_scouting, s.zenoh_config_file)
        session = self._session = zenoh.open(conf)
        k = self.keys
        self._feedback_pub = declare_control_publisher(session, k.feedback)
        self._status_pub = declare_telemetry_publisher(session, k.status)
        self._declared += [
            self._feedback_pub,
            self._status_pub,
            session.declare_subscriber(k.command, self._on_command),
            session.declare_subscriber(k.config, self._on_config),
            session.declare_subscriber(k.faults, self._on_faults),
            session.declare_subscriber(k.control, self._on_control),
            session.declare_queryable(k.time, self._on_time_query),
            session.declare_queryable(k.perf, self._on_perf_query),
            session.liveliness().declare_token(k.alive),
        ]
        if isinstance(self.backend, ReportsWorld):
            track = self.backend.world_track()
            self._track_reply = TrackMessage(
                s.vehicle_id, track.name, track_csv_text(track)
            ).to_json()
            self._declared.append(session.declare_queryable(k.track, self._on_track_query))
        if self.camera is not None:
            self._video_pub = declare_video_publisher(session, k.video)
            self._declared.append(self._video_pub)
        self._alive_key = self._describe(time.monotonic())
        self._alive_thread = threading.Thread(
            target=self._alive_loop, name="vehicle-alive", daemon=True
        )
        self._alive_thread.start()
        self.loop.start()
        if self.camera is not None:
            self.camera.start(self._send_video)
        log.info(
            "vehicle agent %s up: backend %s, %g Hz, keys %s/*, listen %s, connect %s",
            s.vehicle_id,
            self.backend.name,
            s.rate,
            k.root,
            s.listen or "default",
            s.connect or "none",
        )

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if not self.loop.stop(timeout_s=1.0):
            log.error("vehicle loop did not stop within 1 s")
        self.controller.stop()
        log.info("stop command sent to the %s backend", self.backend.name)
        if self.camera is not None:  # after the loop, which writes the pose it shares
            self.camera.stop()
        with self._alive_changed:
            self._alive_key = None
            self._alive_changed.notify()
        if self._alive_thread is not None:
            self._alive_thread.join(2.0)
        for d in reversed(self._declared):
            try:
                d.undeclare()  # type: ignore[no-untyped-call]
            except zenoh.ZError as e:
                log.warning("undeclare failed: %s", e)
        self._declared.clear()
        if self._session is not None:
            self._session.close()  # type: ignore[no-untyped-call]
            self._session = None
        log.info("zenoh undeclared and closed")
        self.backend.close()

    # zenoh callbacks (zenoh's threads) ---------------------------------------------------

    def _on_command(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        data = sample.payload.to_bytes()
        stamp = peek_stamp(data)
        if stamp is not None:
            self.perf.arrival_s.add(t - stamp)
        self.controller.submit_command(data, t)

    def _on_config(self, sample: zenoh.Sample) -> None:
        self.controller.submit_config(sample.payload.to_bytes())

    def _on_faults(self, sample: zenoh.Sample) -> None:
        self.controller.submit_faults(sample.payload.to_bytes())

    def _on_control(self, sample: zenoh.Sample) -> None:
        self.controller.submit_control(sample.payload.to_bytes())

    def _describe(self, now_s: float) -> str:
        c = self.controller
        s = c.safety
        state = "latched" if s.estop or s.watchdog_tripped else "armed" if s.armed else "disarmed"
        owner = None
        if not c.free(now_s) and c.session is not None:
            claim = c.claims.get(c.session)
            owner = claim.station if claim is not None else f"session-{c.session:08x}"
        return describe_alive(self.settings.vehicle_id, self.backend.name, owner, state)

    def _alive_loop(self) -> None:
        """Keeps one descriptive liveliness token declared, the newest wanted: declares the new
        one before undeclaring the old, so a watcher never sees the car gone."""
        while True:
            with self._alive_changed:
                while self._alive_key is not None and self._alive_key == self._declared_alive:
                    self._alive_changed.wait()
                want = self._alive_key
            old = self._alive_token
            self._alive_token = None
            if want is not None and self._session is not None:
                try:
                    self._alive_token = self._session.liveliness().declare_token(want)
                except zenoh.ZError as e:
                    log.warning("liveliness token %s: %s", want, e)
            self._declared_alive = want
            if old is not None:
                try:
                    old.undeclare()  # type: ignore[no-untyped-call]
                except zenoh.ZError as e:
                    log.warning("undeclare failed: %s", e)
            if want is None:
                return

    def _on_time_query(self, query: zenoh.Query) -> None:
        # the injected clock offset shifts this side's clock as the station sees it
        stamp = time.monotonic() + self.controller.clock_offset_s
        reply = encode(TimeReply(self.settings.vehicle_id, stamp))
        query.reply(self.keys.time, reply)

    def _on_track_query(self, query: zenoh.Query) -> None:
        query.reply(self.keys.track, self._track_reply)

    def _on_perf_query(self, query: zenoh.Query) -> None:
        loop = self.loop
        query.reply(
            self.keys.perf,
            self.perf.drain_json(
                ticks=loop.ticks,
                overruns=loop.overruns,
                rate_hz=self.settings.rate,
                scheduling=loop.policy,
                phase_error_s=self.controller.phase.phase_s,
                phase_shifted_s=loop.shifted_s,
                video=self._video_perf(),
            ),
        )

    # loop thread -------------------------------------------------------------------------

    def _tick(self, now_s: float) -> None:
        c, perf = self.controller, self.perf
        perf.tick_start_s = now_s
        c.overruns = self.loop.overruns
        acting = c.acting
        fits = c.law.fits[0]
        result = c.tick(now_s, self._send_feedback)
        self.audit.observe(c.safety, c.session, now_s)
        if c.handovers != self._handovers_seen:
            self._handovers_seen = c.handovers
            self.audit.handover(c.last_handover, now_s)
        if c.law_faults != self._law_faults_seen:
            self._law_faults_seen = c.law_faults
            log.error(
                "the control law's output was not finite (%s): e-stop latched, the law "
                "starts again from rest",
                c.law_fault,
            )
        if c.acting is not acting and c.acting is not None:
            perf.release_s.add(now_s - c.acting.stamp_s)
        if result.status is not None:
            status = result.status
            if isinstance(self.backend, ReportsHealth):
                status = dataclasses.replace(status, backend_health=self.backend.health())
            if isinstance(self.backend, ReportsWorld):
                w = self.backend.world()
                status = dataclasses.replace(
                    status,
                    pose=w.pose,
                    progress_m=w.progress_m,
                    off_track=w.off_track,
                    track=w.track,
                )
            if self.settings.insecure_link:
                status = dataclasses.replace(status, insecure_link=True)
            if self.camera is not None:
                camera = "failed" if self.camera.failed.is_set() else "running"
                status = dataclasses.replace(status, camera=camera)
            self._put(self._status_pub, status.to_json())
            key = self._describe(now_s)
            if key != self._alive_key:
                with self._alive_changed:
                    self._alive_key = key
                    self._alive_changed.notify()
        if self.camera is not None:
            x, y, h = self._sim.pose if self._sim is not None else (0.0, 0.0, 0.0)
            self.camera.write_pose(x, y, h, c.clock_offset_s)
        c.finish_tick()
        if result.phase_shift_s:
            self.loop.shift(result.phase_shift_s)
        end_s = time.monotonic()
        perf.loop.tick(now_s, end_s)
        if c.law.fits[0] > fits:  # (a reset of the law starts its count again)
            perf.fit_busy_s.add(end_s - now_s)

    def _send_feedback(self, feedback: VehicleFeedback) -> None:
        """The controller's ``send``: called mid-tick, as soon as the feedback is built."""
        data = encode(feedback)
        self.perf.handed_off()
        self._put(self._feedback_pub, data)

    def _put(self, publisher: zenoh.Publisher | None, data: bytes) -> None:
        if publisher is None:
            raise RuntimeError("the loop runs only between start() and close()")
        try:
            publisher.put(data)
        except zenoh.ZError as e:
            self.publish_errors += 1
            log.warning("publish failed: %s", e)

    def _video_perf(self) -> dict[str, object] | None:
        return None if self.camera is None else self.camera.stats()

    def _send_video(self, data: bytes) -> None:
        """The camera's ``send`` (its ``camera-publish`` thread): one encoded frame to the video
        publisher."""
        pub = self._video_pub
        if pub is not None:
            pub.put(data)

    def _loop_failed(self, exc: BaseException) -> None:
        try:
            self.controller.stop()
        finally:
            self.failed.set()
