"""The running station: configuration store, inputs, the operator controller and its fixed-rate
loop, the zenoh link, runs and recordings, and post-tick listeners (telemetry, viser).

``StationRuntime.start`` opens in order zenoh, the loop; ``stop`` commands the car to stop first
(e-stop, which the vehicle applies on receipt, ahead of the emulated delay), then closes in
reverse order. The FastAPI ``lifespan`` (``station.app``) drives both.
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from station.audit import AuditEvent, AuditLog, Source
from station.config import ConfigError, ConfigStore, LiveConfig
from station.faults import FaultBoard
from station.inputs.base import InputSource
from station.inputs.browser import BrowserInput
from station.inputs.course import CourseInput
from station.inputs.manager import InputManager, NoInput
from station.inputs.script import ScriptedInput
from station.link import StationLink
from station.operator import OperatorController, Snapshot, link_config
from station.ownership import Ownership, ownership
from station.recording import Recorder, RecorderClosedError, export_csv
from station.runs import Run, RunRegistry, RunRequest, run_metrics
from station.settings import StationSettings
from station.video import ShownFrame, VideoFeed
from station.world import WorldView
from teleop_core import params
from teleop_core.keys import validate_vehicle_id
from teleop_core.modes import Encoder, check_scenario_encoder
from teleop_core.wire import ControlMessage, LinkConfig, Status, VehicleFeedback, WireError
from teleop_runtime.loop import FixedRateLoop, control_loop
from teleop_runtime.perf import PerfProbe

log = logging.getLogger(__name__)

Listener = Callable[[Snapshot], None]

RUN_READY_TIMEOUT_S = 30.0
"""A run that cannot start (car not armed or not at rest, delays not settled) fails after this."""
RUN_DELAY_TOLERANCE_S = 0.005
RUN_REST_SPEED = 0.02
"""m/s and rad/s: the car counts as standing below this."""


class LoopStats:
    """Tick period statistics over the last ``n`` ticks (for ``/api/state``).

    The percentiles are recomputed at most every ``refresh_s``: ``/api/state`` may be polled
    far faster than they change (a dashboard, or a flood), and sorting 2000 samples per request
    would put the REST server's load on the interpreter the loop shares.
    """

    def __init__(self, period_s: float, n: int = 2000, refresh_s: float = 0.25) -> None:
        self.period_s = period_s
        self.refresh_s = refresh_s
        self._last: float | None = None
        self._jitter: deque[float] = deque(maxlen=n)
        self._busy: deque[float] = deque(maxlen=n)
        self._cached: tuple[float, dict[str, dict[str, float | None]]] | None = None

    def tick(self, start_s: float, end_s: float) -> None:
        if self._last is not None:
            self._jitter.append(abs(start_s - self._last - self.period_s))
        self._last = start_s
        self._busy.append(end_s - start_s)

    def _percentiles(self, now_s: float) -> dict[str, dict[str, float | None]]:
        if self._cached is not None and now_s - self._cached[0] < self.refresh_s:
            return self._cached[1]

        def pct(
            values: deque[float], names: tuple[str, ...], qs: list[float]
        ) -> dict[str, float | None]:
            if not values:
                return dict.fromkeys(names)
            ms = np.percentile(np.fromiter(values, float), qs) * 1000
            return {name: float(v) for name, v in zip(names, ms, strict=True)}

        out = {
            "period_jitter_ms": pct(self._jitter, ("p50", "p99", "max"), [50, 99, 100]),
            "tick_busy_ms": pct(self._busy, ("p50", "p99"), [50, 99]),
        }
        self._cached = (now_s, out)
        return out

    def as_dict(self, loop: FixedRateLoop, now_s: float) -> dict[str, Any]:
        return {
            "rate_hz": 1.0 / self.period_s,
            "ticks": loop.ticks,
            "overruns": loop.overruns,
            "scheduling": loop.policy,
            **self._percentiles(now_s),
        }


class StationRuntime:
    def __init__(self, settings: StationSettings, rng: np.random.Generator | None = None) -> None:
        self.settings = settings
        self.store = ConfigStore(LiveConfig(input=settings.input))
        self.browser = BrowserInput()
        self.inputs = InputManager(self._source(settings.input))
        self.controller = OperatorController(
            vehicle_id=settings.vehicle_id,
            period_s=settings.period_s,
            config=self.store,
            inputs=self.inputs,
            publish=self._publish,
            model=settings.model_params(),
            rng=rng or np.random.default_rng(settings.seed),
            vehicle_timeout_s=settings.vehicle_timeout_s,
            arm_pulse_s=settings.arm_pulse_s,
        )
        self.controller.on_arrival = self._on_arrival
        self.perf = PerfProbe(settings.period_s)
        """Timing samples for ``teleop-bench live`` (``GET /api/perf``)."""
        self.link = StationLink(settings, self.controller, self.perf)
        self.link.on_status = self._on_status
        self.video = VideoFeed(
            settings.vehicle_id,
            np.random.default_rng(None if settings.seed is None else settings.seed + 1),
            self.controller.clock_offset,
            lambda: self.controller.clock_offset_s,
            settings.video_timeout_s,
        )
        """The car's camera through the back-link emulation (``station.video``)."""
        self.link.on_video = self.video.submit
        self.video.listeners.append(self._record_frame)
        self._frames_seen = 0
        self.world = WorldView(math.ceil(params.DELAY_S.upper / settings.period_s) + 4)
        """The car on its track for the views (the sim backend's status pose)."""
        self.faults = FaultBoard(settings.vehicle_id)
        self._faults_applied = -1
        self.loop = control_loop(
            settings, settings.period_s, self._tick, self._on_loop_error, "operator-loop"
        )
        self.stats = LoopStats(settings.period_s)
        self.runs = RunRegistry()
        self.session_recorder: Recorder | None = None
        self.listeners: list[Listener] = []
        self.message_sinks: list[Callable[[str, dict[str, Any]], None]] = []
        """Called with each event and vehicle message as it is recorded (the Foxglove server)."""
        self._lock = threading.Lock()
        self._next_config_s = -math.inf
        self._config_dirty = True
        self._previous_source: InputSource | None = None
        self.started_at = time.monotonic()
        self.bound_port: int | None = None
        """The REST port really bound (settings may say 0: any free port)."""
        self.audit = AuditLog()
        """The safety actions (``station.audit``): logged, recorded, ``GET /api/events``."""
        self.audit.sinks.append(self._record_audit)
        self.faults.on_expired = self._faults_ran_out
        self._vehicle_seen: tuple[bool, bool, bool, int | None] | None = None
        self._input_disarms_seen = 0
        self._law_faults_seen = 0
        self.vehicle_id = settings.vehicle_id
        """The car this station drives (or observes); :meth:`switch_vehicle` changes it."""
        self.identity = ""
        """The common name of this station's certificate, from its zenoh configuration."""
        self.ownership = Ownership("unknown", settings.vehicle_id)
        """Who drives the car, as of the last tick (``station.ownership``)."""
        self._ownership_key: tuple[object, ...] | None = None
        self._ownership_status: dict[str, Any] | None = None
        """What :attr:`ownership` was worked out from (:meth:`_update_ownership`)."""
        self.requesting = False
        """This station (an observer) asks the owner for the car."""
        self.releasing = False
        """This station (the owner) lets the car go to a station that asks for it."""
        self._next_control_s = -math.inf
        self._control_dirty = True
        self._tick_lock = threading.Lock()
        """Held by each tick; a switch of cars happens between two ticks."""
        self.store.subscribe(self._on_config)
        cfg = self.store.current
        self.video.configure(cfg.back_delay_s, cfg.jitter_s, cfg.loss)
        settings.record_dir.mkdir(parents=True, exist_ok=True)

    # lifecycle ----------------------------------------------------------------------------

    @property
    def station_name(self) -> str:
        """How the cars and other stations name this one (``station_name``, else host:port)."""
        s = self.settings
        return s.station_name or f"{socket.gethostname()}:{self.bound_port or s.port}"

    def start(self) -> None:
        self.video.start()
        from teleop_runtime.linksec import certificate_name

        self.identity = certificate_name(self.settings)
        self.link.open()
        self.loop.start()
        log.info(
            "station loop running at %.0f Hz for vehicle %s",
            self.settings.rate,
            self.vehicle_id,
        )

    def stop(self) -> None:
        """Stop the car first, then the loop, recordings, zenoh and the input device. An
        observer sends no e-stop: the car is another station's, and it drives nothing."""
        if self.ownership.role != "observer":
            self.controller.estop()
        deadline = time.monotonic() + 0.1
        start_tick = self.controller.tick_count
        while self.loop.running and self.controller.tick_count < start_tick + 3:
            if time.monotonic() > deadline:
                break
            time.sleep(self.settings.period_s)
        if not self.loop.running:  # the loop is gone: send the stop ourselves
            self.controller.tick(time.monotonic())
        self.loop.stop(1.0)
        active = self.runs.active
        if active is not None and active.status == "running":
            self._finish_run(active, "failed", "station stopped during the run")
        if self.session_recorder is not None:
            self.session_recorder.close()
        self.link.close()
        self.video.stop()
        self.inputs.close()
        if self.ownership.role == "observer":
            log.info("station stopped: an observer, so no e-stop was sent; zenoh is closed")
        else:
            log.info("station stopped: the car was sent an e-stop, zenoh is closed")

    def _on_loop_error(self, exc: BaseException) -> None:
        log.error("operator loop failed: %s; the car will stop on its watchdog", exc)

    # loop -------------------------------------------------------------------------------

    def _publish(self, data: bytes) -> None:
        self.perf.handed_off()
        self.link.publish_command(data)

    def _tick(self, now: float) -> None:
        with self._tick_lock:
            self._tick_locked(now)

    def _update_ownership(self, now: float) -> None:
        """The role for this tick. It depends on the car, the session, whether the car is
        heard, its latest status and the session its feedback acknowledges: it is worked out
        again only when one of them changed (a new status, at 10 Hz, or a handover), not on
        every tick's new feedback."""
        c = self.controller
        fb = c.feedback
        connected = c.vehicle_connected(now)
        status = self.link.status
        acked = fb.session if fb is not None and fb.has_ack else None
        key = (self.vehicle_id, c.session, connected, acked, self.link.status_at)
        if key == self._ownership_key and status is self._ownership_status:
            return
        self._ownership_key, self._ownership_status = key, status
        new = ownership(
            self.vehicle_id,
            c.session,
            connected,
            status,
            now - self.link.status_at,
            fb,
            time.time(),
        )
        old, self.ownership = self.ownership, new
        c.observer = new.role == "observer"
        if new.role == old.role:
            return
        self._control_dirty = True
        if new.role == "owner":
            self.requesting = False
            self.audit.record("control", "vehicle", detail=f"this station drives {self.vehicle_id}")
        elif new.role == "observer":
            self.releasing = False
            self.audit.record("control", "vehicle", detail=new.refusal() or "observer")
            run = self.runs.active
            if run is not None and run.status == "running":
                self._finish_run(run, "failed", new.refusal() or "the car changed owner")
        elif old.role in ("owner", "observer"):
            self.audit.record("control", "vehicle", detail=f"{self.vehicle_id} is {new.role}")

    def control_state(self) -> dict[str, Any]:
        """``control`` in ``/api/state`` and the telemetry: role, owner, requests."""
        return self.ownership.as_dict(self.controller.session, self.requesting)

    def _publish_control(self, now: float) -> None:
        if not self._control_dirty and now < self._next_control_s:
            return
        self._control_dirty = False
        self._next_control_s = now + self.settings.config_publish_s
        self.link.publish_control(
            ControlMessage(
                vehicle_id=self.vehicle_id,
                session=self.controller.session,
                station=self.station_name[:64],
                identity=self.identity[:64],
                request=self.requesting and self.ownership.role != "owner",
                release=self.releasing and self.ownership.role == "owner",
            )
        )

    def _tick_locked(self, now: float) -> None:
        self.perf.tick_start_s = now
        fb = self.controller.feedback
        self._update_ownership(now)
        snap = self.controller.tick(now)
        if self.controller.feedback is not fb and self.controller.feedback is not None:
            self.perf.release_s.add(now - self.controller.feedback.stamp_s)
            self._audit_vehicle(self.controller.feedback)
        if self.controller.input_disarms != self._input_disarms_seen:
            self._input_disarms_seen = self.controller.input_disarms
            self.audit.record("disarm", "wheel", detail="the input device disconnected while armed")
        if self.controller.law_faults != self._law_faults_seen:
            self._law_faults_seen = self.controller.law_faults
            detail = f"the control law's output was not finite ({self.controller.law_fault})"
            log.error("%s: e-stop latched, the law starts again from rest", detail)
            self.audit.record("estop", "station", detail=detail)
        faults = self.faults
        faults.active(now)  # an expiry changes the version
        faults_changed = faults.version != self._faults_applied
        if faults_changed:
            self._faults_applied = faults.version
            back = faults.back_faults(now)
            self.controller.faults.set(back)
            self.video.set_faults(back)
        # the car's link configuration and faults are its owner's: an observer keeps its own
        # here, and a station that has not yet heard the car waits to learn whether it is one
        may_configure = self.ownership.role in ("owner", "free")
        if (faults_changed or self._config_dirty or now >= self._next_config_s) and may_configure:
            self._config_dirty = False
            self._next_config_s = now + self.settings.config_publish_s
            self.link.publish_config(self.link_config())
            self.link.publish_faults(faults.forward_config(now))
        self._publish_control(now)
        run = self.runs.active
        if run is not None and run.status == "running":
            self._run_tick(run, snap, now)
        rec = self.session_recorder
        if rec is not None:
            # a REST thread may stop the session's recording between these lines
            with contextlib.suppress(RecorderClosedError):
                log_snapshot(rec, snap, self.controller.smith_on and not snap.observer)
        self.world.on_tick(snap, self.controller.smith_on and not snap.observer)
        for listener in list(self.listeners):
            listener(snap)
        end = time.monotonic()
        self.stats.tick(now, end)
        self.perf.loop.tick(now, end)

    def link_config(self) -> LinkConfig:
        return link_config(
            self.store.current, self.vehicle_id, self.store.version, self.controller.model.v_max
        )

    def _on_config(self, old: LiveConfig, new: LiveConfig, source: str) -> None:
        self._config_dirty = True
        self.video.configure(new.back_delay_s, new.jitter_s, new.loss)
        if source not in ("api", "run"):  # REST and runs record with their client themselves
            self.audit.record("config", _config_source(source), detail=_changed(old, new))
        if new.input != old.input and source != "run":
            self.switch_input(self._source(new.input))
        message = {
            "t_station_s": time.monotonic(),
            "config": new.model_dump(mode="json"),
            "source": source,
        }
        self._record(lambda rec: rec.log("/config", message))

    def _source(self, name: str) -> InputSource:
        if name == "browser":
            return self.browser
        if name == "g29":
            from station.inputs.g29 import G29Calibration, G29Wheel

            s = self.settings
            return G29Wheel(
                s.g29_device,
                calibration=G29Calibration(
                    deadzone=s.g29_deadzone,
                    invert_steering=s.g29_invert_steering,
                    ff_gain=s.g29_ff_gain,
                ),
            )
        return NoInput()

    def switch_input(self, source: InputSource, wait_for_neutral: bool = True) -> None:
        old = self.inputs.switch(source, wait_for_neutral)
        if old is not source and old is not self.browser:
            old.close()
        self.event("input", source.name)

    # safety actions ----------------------------------------------------------------------

    def refusal(self) -> str | None:
        """Why this station may not drive now (``car0 is driven by <owner> since <time>``)."""
        return self.ownership.refusal()

    def arm(self, source: Source, client: str | None = None) -> None:
        """The operator's explicit arm. The car then holds still until the active input has
        been neutral once: an arm (or a latch cleared by it) never starts motion by itself.
        RuntimeError (nothing changed) on an observer."""
        why = self.refusal()
        if why is not None:
            self.audit.record("arm_refused", source, client, why)
            raise RuntimeError(why)
        self.releasing = False  # arming takes the car back from a release
        self._control_dirty = True
        self.inputs.require_neutral()
        self.controller.arm(time.monotonic())
        self.event("arm", source)
        self.audit.record("arm", source, client)

    def disarm(self, source: Source, client: str | None = None, detail: str = "") -> None:
        self.controller.disarm()
        self.event("disarm", source)
        self.audit.record("disarm", source, client, detail)

    def estop(self, source: Source, client: str | None = None) -> None:
        self.controller.estop()
        self.event("estop", source)
        self.audit.record("estop", source, client)

    # ownership ----------------------------------------------------------------------------

    def request_control(self, client: str | None = None) -> None:
        """An observer asks the owner for the car (RuntimeError when this station drives it or
        nothing drives it)."""
        role = self.ownership.role
        if role == "owner":
            raise RuntimeError(f"this station drives {self.vehicle_id} already")
        if role != "observer":
            raise RuntimeError(f"{self.vehicle_id} is {role}: nobody to ask")
        self.requesting = True
        self._control_dirty = True
        self.audit.record(
            "control_request", "rest", client, f"asks {self.ownership.owner_name} for the car"
        )

    def release_control(self, client: str | None = None) -> None:
        """The owner lets the car go to the station that asks for it. RuntimeError (nothing
        changed) unless this station drives it, a station asks, and the car is disarmed and
        standing; the car hands over at standstill, disarmed, and the new owner must arm."""
        own = self.ownership
        if own.role != "owner":
            raise RuntimeError(f"this station does not drive {self.vehicle_id}")
        if not own.requests:
            raise RuntimeError(f"no station asks for {self.vehicle_id}")
        c = self.controller
        fb = c.feedback
        if c.armed or (fb is not None and fb.armed):
            raise RuntimeError(f"{self.vehicle_id} is armed: disarm it and let it stop first")
        if fb is None or abs(fb.y_r[0]) >= RUN_REST_SPEED:
            raise RuntimeError(f"{self.vehicle_id} is moving: let it stop first")
        self.releasing = True
        self._control_dirty = True
        to = own.requests[0].get("station", "a station")
        self.audit.record("control_release", "rest", client, f"{self.vehicle_id} to {to}")

    def switch_vehicle(self, vehicle_id: str, client: str | None = None) -> None:
        """Drive (or observe) another car. RuntimeError (nothing changed) while driving: armed,
        or a run going. The new car is approached like at start: disarmed, a new session."""
        validate_vehicle_id(vehicle_id)
        if vehicle_id == self.vehicle_id:
            return
        c = self.controller
        active = self.runs.active
        if active is not None and active.status == "running":
            raise RuntimeError(f"run {active.id} is running on {self.vehicle_id}")
        if c.armed or (self.ownership.role == "owner" and c.feedback and c.feedback.armed):
            raise RuntimeError(f"{self.vehicle_id} is armed: disarm it before switching")
        with self._tick_lock:
            old = self.vehicle_id
            self.vehicle_id = vehicle_id
            self.link.retarget(vehicle_id)
            c.retarget(vehicle_id)
            self.world.reset()
            self.faults = FaultBoard(vehicle_id)
            self.faults.on_expired = self._faults_ran_out
            self._faults_applied = -1
            self._vehicle_seen = None
            self.requesting = self.releasing = False
            self.ownership = Ownership("unknown", vehicle_id)
            self._ownership_key = None
            self._config_dirty = self._control_dirty = True
        self.audit.record("vehicle", "rest", client, f"from {old} to {vehicle_id}")

    def _audit_vehicle(self, fb: VehicleFeedback) -> None:
        """Latches set on the car and the car's session changing, as the feedback shows them."""
        seen = (fb.armed, fb.estop, fb.watchdog_tripped, fb.session if fb.has_ack else None)
        prev, self._vehicle_seen = self._vehicle_seen, seen
        if prev is None:
            return
        if fb.watchdog_tripped and not prev[2]:
            self.audit.record("latch", "vehicle", detail="watchdog tripped")
        if fb.estop and not prev[1]:
            self.audit.record("latch", "vehicle", detail="e-stop latched")
        if seen[3] != prev[3] and seen[3] is not None:
            ours = "this station's" if seen[3] == self.controller.session else "another"
            self.audit.record("session", "vehicle", detail=f"the car follows {ours} session")

    def _faults_ran_out(self, ids: list[int]) -> None:
        self.audit.record("fault_cleared", "station", detail=" ".join(map(str, ids)) + " ran out")

    def _record_audit(self, event: AuditEvent) -> None:
        message = {
            "t_station_s": event.t_station_s,
            "action": event.action,
            "source": event.source,
            "client": event.client or "",
            "detail": event.detail,
        }
        self._record(lambda rec: rec.log("/audit", message))

    # recording and runs --------------------------------------------------------------------

    def _recorders(self) -> list[Recorder]:
        out = [] if self.session_recorder is None else [self.session_recorder]
        run = self.runs.active
        if run is not None and run.status == "running" and run.recorder is not None:
            out.append(run.recorder)
        return out

    def _record(
        self, write: Callable[[Recorder], None], recorders: list[Recorder] | None = None
    ) -> None:
        """``write`` each open recorder (``recorders``, if the caller has just listed them). The
        REST, zenoh and video threads record too, and the loop thread closes a run's recorder
        when the run ends: one it closed after the list was taken is skipped, not an error in
        the thread that was recording."""
        for rec in self._recorders() if recorders is None else recorders:
            with contextlib.suppress(RecorderClosedError):
                write(rec)

    def _fetch_track(self, name: str) -> None:
        """Ask the car for the track it reports (a thread of its own: the query may take up to
        its timeout); a malformed answer is dropped and counted, the shipped track stays."""
        try:
            msg = self.link.fetch_track()
            if msg is not None and msg.name == name:
                self.world.set_track(name, msg.track())
        except WireError as e:
            self.world.track_refused()
            log.warning("dropped the car's track %r: %s", name, e)
        except Exception as e:  # zenoh closing under us at shutdown
            log.warning("could not ask the car for its track %r: %s", name, e)

    def _on_status(self, status: Status, t_station: float) -> None:
        """The car's setpoint into the recordings' ``/drive`` (those with ROS 2 channels), its
        pose into the views' world."""
        self.world.on_status(status)
        wanted = self.world.take_wanted()
        if wanted is not None:
            threading.Thread(
                target=self._fetch_track, args=(wanted,), name="track-fetch", daemon=True
            ).start()
        run = self.runs.active
        if (
            run is not None
            and run.status == "running"
            and run.t0 is not None
            and status.progress_m is not None
        ):
            run.course_samples.append(
                (t_station - run.t0, status.progress_m, bool(status.off_track))
            )
        self._record(lambda rec: rec.log_drive(t_station, status.setpoint[0], status.setpoint[1]))

    def _record_frame(self, shown: ShownFrame) -> None:
        """Every ``record_video_every``-th frame shown into the recordings (pump thread)."""
        every = self.settings.record_video_every
        self._frames_seen += 1
        if every == 0 or (self._frames_seen - 1) % every:
            return
        self._record(lambda rec: rec.log_image(shown.captured_s, shown.frame.jpeg))

    def event(self, name: str, detail: str = "") -> None:
        message = {"t_station_s": time.monotonic(), "event": name, "detail": detail}
        self._record(lambda rec: rec.log("/events", message))
        for sink in list(self.message_sinks):
            sink("/events", message)

    def _on_arrival(self, fb: VehicleFeedback, t_station: float) -> None:
        run = self.runs.active
        if run is not None and run.status == "running" and run.t0 is not None:
            t = t_station - run.t0
            if t < run.request.duration_s:
                run.vehicle_samples.append((t, fb.y_r[0]))
        recorders = self._recorders()
        if not recorders and not self.message_sinks:
            return  # nobody records: no message to build
        message = {
            "t_station_s": t_station,
            "t_vehicle_s": fb.stamp_s,
            "x_r": list(fb.x_r),
            "y_r": list(fb.y_r),
            "u_r": list(fb.u_r),
            "v_r": list(fb.v_r),
            "seq": fb.seq,
        }
        self._record(lambda rec: rec.log("/vehicle", message), recorders)
        for sink in list(self.message_sinks):
            sink("/vehicle", message)

    def start_session_recording(self) -> Path:
        with self._lock:
            if self.session_recorder is None:
                path = self.settings.record_dir / f"session-{time.strftime('%Y%m%d-%H%M%S')}.mcap"
                self.session_recorder = Recorder(
                    path, self._metadata(), ros2=self.settings.record_ros2
                )
            return self.session_recorder.path

    def stop_session_recording(self) -> Path | None:
        with self._lock:
            rec, self.session_recorder = self.session_recorder, None
        if rec is None:
            return None
        rec.close()
        return rec.path

    def _metadata(self) -> dict[str, str]:
        import json

        return {
            "vehicle_id": self.vehicle_id,
            "config": json.dumps(self.store.current.model_dump(mode="json")),
        }

    def run_refusal(self) -> str | None:
        """Why a run cannot start now, or None. A run never arms the car nor clears a latch:
        the operator arms, and the car must have confirmed it."""
        active = self.runs.active
        if active is not None and active.status == "running":
            return f"run {active.id} is still running"
        c = self.controller
        why = self.refusal()
        if why is not None:
            return why
        if c.estopped:
            return "the station's e-stop is latched: arm the car, then start the run"
        if not c.armed:
            return "the car is not armed: arm it, then start the run"
        fb = c.feedback
        if fb is None or not c.vehicle_connected(time.monotonic()):
            return "no feedback from the car: it cannot confirm the arm"
        if fb.estop or fb.watchdog_tripped:
            latch = "e-stop" if fb.estop else "watchdog"
            return f"the car's {latch} latch is set: arm the car, then start the run"
        if not fb.armed:
            return "the car has not confirmed the arm yet"
        return None

    def start_run(self, req: RunRequest, client: str | None = None) -> Run:
        """Apply the run's config change (ConfigError propagates: nothing starts; also for a
        closed-loop scenario with the reflecting encoder, which its operator model cannot
        drive), switch to the scripted operator, record. RuntimeError (nothing changed) when
        :meth:`run_refusal` gives a reason. The input is neutral until the car stands on a
        settled link; then the script plays from its first sample."""
        cfg = self.store.check(req.config) if req.config else self.store.current
        try:
            check_scenario_encoder(req.scenario, cfg.mode, cfg.encoder)
        except ValueError as exc:
            error = {"loc": ["body", "encoder"], "msg": str(exc), "type": "value_error"}
            raise ConfigError([error]) from None
        why = self.run_refusal()
        if why is not None:
            raise RuntimeError(why)
        if req.scenario == "course" and self.world.track is None:
            raise RuntimeError(
                "a course run needs the car on a known track: its status reports no pose on a "
                "track the station has (run the sim backend with --track)"
            )
        if req.config:
            self.store.patch(req.config, source="run")
        run_id = self.runs.new_id()
        script: ScriptedInput | CourseInput = ScriptedInput(req.spec(), self.settings.period_s)
        if req.scenario == "course":
            assert self.world.track is not None and self.world.pose is not None
            script = CourseInput(
                self.world.track,
                req.driver.to_core(),
                req.duration_s,
                self.settings.period_s,
                self.world.pose,
                math.ceil(2 * params.DELAY_S.upper / self.settings.period_s) + 4,
            )
        path = self.settings.record_dir / f"{run_id}.mcap"
        run = Run(run_id, req, self.store.current.model_dump(mode="json"), path, script)
        if self.world.track is not None:
            run.lap_length_m = self.world.track.length
        run.recorder = Recorder(
            path, {**self._metadata(), "run": req.model_dump_json()}, ros2=self.settings.record_ros2
        )
        self._previous_source = self.inputs.source
        run.requested_at = time.monotonic()
        self.runs.add(run)
        self.inputs.switch(NoInput(), wait_for_neutral=False)
        self.event("run_requested", run_id)
        config = f" with config {req.config}" if req.config else ""
        self.audit.record("run_requested", "rest", client, f"{run_id} {req.scenario}{config}")
        return run

    def _ready_for_run(self) -> bool:
        """The run starts from rest on a settled link: the car armed and standing, and both
        emulated delays at their configured values (delay changes ramp, see LiveLink)."""
        fb = self.controller.feedback
        cfg = self.store.current
        if fb is None or not fb.armed or not fb.has_ack:
            return False
        settled_back = self.controller.back.effective_delay_s in (None, cfg.back_delay_s)
        settled_fwd = (
            abs(fb.forward_delay_s - cfg.delay_s) <= RUN_DELAY_TOLERANCE_S + cfg.jitter_s * 6
        )
        at_rest = abs(fb.y_r[0]) < RUN_REST_SPEED and abs(fb.y_r[1]) < RUN_REST_SPEED
        return settled_back and settled_fwd and at_rest

    def _run_tick(self, run: Run, snap: Snapshot, now: float) -> None:
        script = run.script
        if not run.started:
            if self._ready_for_run():
                run.started = True
                self.inputs.switch(script, wait_for_neutral=False)
                self.event("run_start", run.id)
                self.audit.record("run_start", "run", detail=run.id)
            elif now - run.requested_at > RUN_READY_TIMEOUT_S:
                self._finish_run(
                    run,
                    "failed",
                    "the car did not arm, stop, or see the configured "
                    f"delays within {RUN_READY_TIMEOUT_S:g} s",
                )
            return
        if run.t0 is None and script.t0 is not None:
            run.t0 = script.t0
        why = self._run_interrupted(run, now)
        if why is not None:
            into = "" if run.t0 is None else f" {now - run.t0:.2f} s into the run"
            self._finish_run(run, "failed", f"{why}{into}")
            return
        if isinstance(script, CourseInput):
            cfg = self.store.current
            yaw = cfg.mode.uses_waves and cfg.encoder is Encoder.MATCHED
            script.observe_tick(snap, self.controller.smith_on, yaw, cfg.b.steering)
        if run.t0 is not None and now - run.t0 < run.request.duration_s:
            run.operator_samples.append((now - run.t0, snap.y_o[0]))
            if run.recorder is not None:
                log_snapshot(run.recorder, snap, self.controller.smith_on)
        if script.done:
            self._finish_run(run, "done")

    def _run_interrupted(self, run: Run, now: float) -> str | None:
        """Why a started run no longer drives the car, or None: the car latched its watchdog or
        e-stop, the station disarmed (its e-stop, the operator, a lost input), it heard no
        feedback for ``vehicle_timeout_s``, or the configuration changed to one the run's
        operator model cannot drive (a closed-loop script with the reflecting encoder). The run
        ends failed rather than playing its script to a car that stands, that it no longer
        sees, or that it would drive unstably."""
        cfg = self.store.current
        try:
            check_scenario_encoder(run.request.scenario, cfg.mode, cfg.encoder)
        except ValueError as exc:
            return f"the configuration changed: {exc}"
        c = self.controller
        if not c.vehicle_connected(now):
            return f"no feedback from {c.vehicle_id} for {c.vehicle_timeout_s:g} s"
        fb = c.feedback
        if fb is not None and (fb.estop or fb.watchdog_tripped):
            return f"the car's {'e-stop' if fb.estop else 'watchdog'} latched"
        if c.estopped:
            return "the station's e-stop latched"
        if not c.armed:
            return "the car was disarmed"
        return None

    def _finish_run(self, run: Run, status: str, error: str | None = None) -> None:
        self.controller.disarm()
        ended = f"{run.id} {status}" + (f": {error}" if error else "")
        self.audit.record("run_end", "run", detail=f"{ended}; the car is disarmed")
        previous = self._previous_source or NoInput()
        self.inputs.switch(previous)
        try:
            run.metrics = run_metrics(run, self.settings.period_s, self.settings.model_v_max)
        except ValueError as exc:
            status, error = "failed", f"metrics: {exc}"
        self.event("run_end", f"{run.id} {status}")
        if run.recorder is not None:
            run.recorder.close()
        run.error = error
        run.status = "done" if status == "done" else "failed"

    def export_run_csv(self, run: Run) -> Path:
        """The run's CSV, written once (to a temporary name, then renamed, under a lock, so a
        second request never serves a half-written file)."""
        out = run.recording.with_suffix(".csv")
        with self._lock:
            if not out.exists():
                tmp = out.with_suffix(".csv.part")
                export_csv(run.recording, tmp)
                tmp.replace(out)
        return out


def _config_source(source: str) -> Source:
    return "viser" if source == "viser" else "station"


def _changed(old: LiveConfig, new: LiveConfig) -> str:
    """``field=value`` for each field that differs."""
    a, b = old.model_dump(mode="json"), new.model_dump(mode="json")
    return " ".join(f"{k}={b[k]}" for k in b if a.get(k) != b[k])


def snapshot_messages(s: Snapshot) -> list[tuple[str, dict[str, Any]]]:
    """The tick's operator, energy and link groups (the vehicle group is logged on arrival)."""
    m = s.measured
    return [
        (
            "/operator",
            {
                "t_station_s": s.t,
                "x_o": list(s.x_o),
                "y_o": list(s.y_o),
                "u_o": list(s.u_o),
                "v_o": list(s.v_o),
            },
        ),
        (
            "/energy",
            {
                "t_station_s": s.t,
                "channel": list(s.channel_energy),
                "terminal": list(s.terminal_energy),
                "dissipation_operator": list(s.dissipation_operator),
                "dissipation_vehicle": list(s.dissipation_vehicle),
                "vehicle_termination": list(s.vehicle_termination),
                "vehicle_port": list(s.vehicle_port),
            },
        ),
        (
            "/link",
            {
                "t_station_s": s.t,
                "delay_forward_s": m.delay_forward_s,
                "delay_back_s": m.delay_back_s,
                "round_trip_s": m.round_trip_s,
                "clock_offset_s": m.clock_offset_s,
            },
        ),
    ]


def log_snapshot(rec: Recorder, s: Snapshot, smith: bool = True) -> None:
    """The tick's :func:`snapshot_messages`, and the car's and the Smith ghost's poses
    (``smith`` False: the ghost sits on the car)."""
    rec.log_poses(s.t, s.y_r, s.yhat if smith else None)
    for topic, message in snapshot_messages(s):
        rec.log(topic, message)
