"""Everything the vehicle does in one tick, with the time passed in (no clocks, sockets, threads).

:class:`VehicleController` is the agent's control law; the fixed-rate loop
(:class:`teleop_runtime.loop.FixedRateLoop`) calls :meth:`VehicleController.tick` at a fixed
rate and :mod:`vehicle_agent.agent` moves bytes between it and zenoh. One tick, in order
(``docs/vehicle_agent.md``):

1. drain what was received (decoded on arrival, in the receiving thread: malformed,
   wrong-version and foreign-vehicle messages are dropped and counted here), latch an e-stop at
   once, apply a new link configuration, push commands
   into the link emulator with their stamps mapped to the vehicle clock;
2. take the newest command the emulator releases; feed the watchdog if the command is fresh;
   apply its arm flags; its mode, encoder and ``b`` become active at this tick boundary;
3. trip the watchdog if armed and starved, or if the loop was away longer than ``watchdog_s``;
4. bridge the measured forward delay ``now - (stamp + offset)`` with the predictor (``+mj``
   modes: the configured one, minimum-jerk by default; otherwise hold the last value), then the
   energy guard when enabled;
5. the vehicle port of the active encoder (eq. 8 or 4) with the last measurement ``y_r`` gives
   ``x_r`` and ``u_r`` (raw mode: ``x_r = x_o``, ``u_r = y_r``);
6. feedback (``u_r``, ``y_r``, energy sent, acknowledgement of the command acted on), handed to
   the agent's ``send`` at once (nothing below changes it);
7. armed: the law's servo setpoints (computed in step 5's ``vehicle_step``, bumpless across
   changes), then the limits (speed, steering, acceleration); not armed: brake to zero at
   ``decel`` and centre the steering;
8. the backend applies the setpoints and returns the next measurement; at the status rate, the
   status.

Arming (step 2) empties the law's memory of what the car received while not armed (the
predictor's history, the wave filter's state), so none of it becomes motion after the arm.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from teleop_core.faults import FAULT_LEASE_S, FaultConfig, FaultModel
from teleop_core.law import (
    VehicleLawParams,
    compile_vehicle_step,
    entry_for,
    filter_gain,
    first_pair,
    predictor_codes,
    predictor_horizon_s,
    predictor_range,
    refill,
    reset_guard,
    reset_predictor,
    reset_receiver,
    resize_tank,
    vehicle_out,
    vehicle_rows,
    vehicle_state,
    vehicle_steps,
)
from teleop_core.livelink import LiveLink, Released
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.params import WAVE_FILTER_HZ
from teleop_core.phaselock import PhaseLock
from teleop_core.vehicle import VehicleBatch, VehicleParams
from teleop_core.wire import (
    DROP_REASONS,
    ControlMessage,
    FeedbackFlags,
    LinkConfig,
    OperatorCommand,
    Status,
    VehicleFeedback,
    WireError,
    decode_command,
    unchecked,
)
from vehicle_agent.backends.base import DriveBackend, Measurement
from vehicle_agent.watchdog import SafetyLatch, Watchdog

Array = NDArray[np.float64]


def _check(name: str, value: float, positive: bool = True) -> None:
    if not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"require {name} > 0 and finite, got {value!r}")


@dataclass(frozen=True)
class Limits:
    """Actuator limits the agent enforces after the servo, whatever the station sends."""

    max_speed_mps: float
    """|speed setpoint| limit, m/s."""
    steer_min_rad: float
    steer_max_rad: float
    """Steering angle range, rad (``steer_min_rad < 0 < steer_max_rad``)."""
    max_accel_mps2: float
    """Speed setpoint rate limit while driving, m/s²."""
    decel_mps2: float
    """Braking deceleration of the setpoint when not armed, m/s²."""

    def __post_init__(self) -> None:
        _check("max_speed_mps", self.max_speed_mps)
        _check("steer_max_rad", self.steer_max_rad)
        _check("steer_min_rad", -self.steer_min_rad)
        _check("max_accel_mps2", self.max_accel_mps2)
        _check("decel_mps2", self.decel_mps2)


@dataclass(frozen=True)
class ControllerConfig:
    vehicle_id: str
    period_s: float
    """Nominal loop period, s."""
    watchdog_s: float
    limits: Limits
    params: VehicleParams = field(default_factory=VehicleParams)
    """Servo parameters (``v_max``, gains) and ``max_steer_rad`` = angle at full command."""
    bumpless_s: float = 0.2
    status_period_s: float = 0.1
    phase_lock: bool = True
    """Lock the loop's phase onto the commands: ticks fall on the due times of delayed commands,
    and ``arrival_margin_s`` after undelayed ones arrive (``TickResult.phase_shift_s``;
    ``teleop_core.phaselock``)."""
    arrival_margin_s: float = 3e-4
    """How long after an undelayed command arrives the locked loop ticks, s: room for the
    arrival's own jitter, so a command rarely lands while the tick runs (it would wait a
    period)."""

    def __post_init__(self) -> None:
        _check("period_s", self.period_s)
        _check("watchdog_s", self.watchdog_s)
        _check("bumpless_s", self.bumpless_s)
        _check("status_period_s", self.status_period_s)
        if not 0 <= self.arrival_margin_s < 0.5 * self.period_s:  # NaN fails it too
            raise ValueError("require 0 <= arrival_margin_s < period_s / 2")


class Bumpless:
    """Keeps the applied setpoint continuous across a mode, encoder or ``b`` change and across
    arming. The PI servo continues from the applied setpoint (its integral is set back to it
    whenever it differs); a proportional one gets the jump ``applied - new`` added as an offset
    that decays with time constant ``bumpless_s``."""

    def __init__(self, bumpless_s: float) -> None:
        self.bumpless_s = bumpless_s
        self.offset = np.zeros(2)
        self._transfer = True

    def transfer(self) -> None:
        self._transfer = True

    def apply(self, before: Array, raw: Array, integrating: bool, dt: float) -> Array:
        """``before``: the applied setpoint of the last tick; ``raw``: the servo's new one.
        At a transfer the PI servo's output stays where it was (the caller then sets its
        integral back to match), a proportional servo's jump becomes a decaying offset."""
        if self._transfer:
            self._transfer = False
            if integrating:
                self.offset = np.zeros(2)
                return before.copy()
            self.offset = before - raw
        out: Array = raw + self.offset
        self.offset = self.offset * math.exp(-dt / self.bumpless_s)
        return out


@dataclass(frozen=True)
class TickResult:
    feedback: VehicleFeedback
    status: Status | None
    """Set on the ticks where the status is due."""
    speed_setpoint_mps: float
    steering_rad: float
    phase_shift_s: float = 0.0
    """Shift for the loop's schedule (the phase lock), s; the agent applies it."""


Active = tuple[Mode, Encoder, tuple[float, float]]

STANDSTILL_MPS = 0.02
"""The car stands still below this measured speed and setpoint, m/s (a handover needs it)."""
CONTROL_LEASE_S = 3.0
"""A station's control message (its name, request or release) holds this long, s."""
MAX_STATIONS = 16
"""Stations whose control messages the car keeps at once (the oldest heard is forgotten)."""


@dataclass
class StationClaim:
    """What one station session last said on ``control``, on the vehicle clock."""

    station: str
    identity: str
    heard_s: float
    request: bool = False
    request_since_s: float = math.nan
    release: bool = False

    def entry(self, session: int, since_s: float) -> dict[str, object]:
        return {
            "session": session,
            "station": self.station,
            "identity": self.identity,
            "since_s": since_s,
        }


def _active_from(src: OperatorCommand | LinkConfig) -> Active:
    return (Mode(src.mode), Encoder(src.encoder), (float(src.b[0]), float(src.b[1])))


_FEEDBACK_FLAGS = {
    (armed, estop, watchdog, ack): (
        (FeedbackFlags.ARMED if armed else FeedbackFlags.NONE)
        | (FeedbackFlags.ESTOP if estop else FeedbackFlags.NONE)
        | (FeedbackFlags.WATCHDOG if watchdog else FeedbackFlags.NONE)
        | (FeedbackFlags.HAS_ACK if ack else FeedbackFlags.NONE)
    )
    for armed in (False, True)
    for estop in (False, True)
    for watchdog in (False, True)
    for ack in (False, True)
}
"""The feedback's flags for each (armed, e-stop, watchdog tripped, has ack): built once, since
combining enum flags costs microseconds each time, before the feedback leaves."""


class VehicleController:
    """The vehicle's per-tick logic (module docstring). ``submit_*`` may be called from any
    thread (they only append to a deque); everything else from the loop's thread."""

    def __init__(
        self,
        config: ControllerConfig,
        backend: DriveBackend,
        rng: np.random.Generator,
        link_config: LinkConfig | None = None,
    ) -> None:
        self.cfg = config
        self.backend = backend
        self.vehicle_id = config.vehicle_id
        self.link: LiveLink[OperatorCommand] = LiveLink(rng)
        self.phase = PhaseLock(config.period_s)
        """The loop's phase lock onto the commands' due times (``cfg.phase_lock``)."""
        self.faults = FaultModel(rng.spawn(1)[0])
        """Injected forward-link faults and this side's clock offset (from the station)."""
        self.link.faults = self.faults
        self._fault_inbox: deque[bytes] = deque()
        self._faults_heard_s = -math.inf
        self.clock_offset_s = 0.0
        """Injected offset of this side's clock: added to every stamp it sends, s."""
        self.safety = SafetyLatch(Watchdog(config.watchdog_s))
        self.servo = Bumpless(config.bumpless_s)
        compile_vehicle_step()
        self.law = vehicle_state(1)
        """The control law's state (:func:`teleop_core.law.vehicle_step` at batch 1: the loop
        calls :func:`~teleop_core.law.vehicle_steps` over its one element)."""
        self._law_out = vehicle_out(1)
        # the law's servo applies the car's setpoint rate limit itself (as the bench can)
        servo = replace(config.params, max_accel_mps2=config.limits.max_accel_mps2)
        self._servo_rows = vehicle_rows(VehicleBatch.of([servo]))
        self._law_key: tuple[object, ...] | None = None
        self._law_active: Active | None = None
        self._law_lc: LinkConfig | None = None
        """The active tuple and link configuration :attr:`_law_params` were last checked for."""
        self._law_params: VehicleLawParams | None = None
        self._step: Callable[..., None] = vehicle_steps
        self._law_args: tuple[object, ...] = ()
        """The law's compiled step for the current parameters (:func:`entry_for`)."""
        self._new = np.zeros(1, dtype=bool)
        self._stamp = np.zeros(1)
        self._v_recv = np.zeros((1, 2))
        self._budget = np.zeros((1, 2))
        self._y_r = np.zeros((1, 2))
        self._sp_before = np.zeros(2)
        self.link_config = link_config or LinkConfig(vehicle_id=config.vehicle_id)
        self._config_heard = False
        self._apply_link_config(self.link_config)
        self._inbox: deque[
            tuple[OperatorCommand, float] | LinkConfig | ControlMessage | WireError
        ] = deque()
        self._active_of: OperatorCommand | LinkConfig = self.link_config
        self._active = _active_from(self.link_config)
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.received = 0
        self.session: int | None = None
        """The station session the car obeys (its owner), None before the first."""
        self._session_seen_s = -math.inf
        self.owner_since_s = math.nan
        """When the owner took the car, vehicle clock, s."""
        self.claims: dict[int, StationClaim] = {}
        """The stations' control messages by session (names, requests, release)."""
        self.handovers = 0
        """Times the car changed owner on its owner's release."""
        self.last_handover: tuple[int | None, int] | None = None
        """The latest handover's (old session, new session), for the audit line."""
        self.acting: OperatorCommand | None = None
        """The newest command released by the link emulator (the one acted on)."""
        self.acting_sent_s = math.nan
        """Its stamp on the vehicle clock, s."""
        self.forward_delay_s: float | None = None
        self.measurement = Measurement(0.0, 0.0, 0.0)
        self.applied = (0.0, 0.0)
        """Setpoints applied at the last tick: speed m/s, steering rad."""
        self._braking = True
        self.seq = 0
        self.overruns = 0
        """Loop ticks skipped (set by the loop)."""
        self.law_faults = 0
        """Ticks whose law output was not finite (each latched the e-stop, see :meth:`tick`)."""
        self.law_fault: str | None = None
        """What the latest such tick computed, for the log."""
        self._last_now: float | None = None
        self._brake_dt = config.period_s
        self._next_status_s = -math.inf

    # input, any thread ---------------------------------------------------------------------

    # Decoding happens here, in the receiving (zenoh) thread, while the loop sleeps; the tick
    # only acts on what was decoded and counts what was refused (the counters have one writer).

    def submit_command(self, data: bytes, arrived_s: float) -> None:
        """A command's bytes, received at ``arrived_s`` (this side's clock: the phase lock ticks
        ``arrival_margin_s`` after undelayed commands arrive)."""
        try:
            self._inbox.append((decode_command(data, self.vehicle_id), arrived_s))
        except WireError as e:
            self._inbox.append(e)

    def submit_config(self, data: bytes) -> None:
        try:
            self._inbox.append(LinkConfig.from_json(data, self.vehicle_id))
        except WireError as e:
            self._inbox.append(e)

    def submit_faults(self, data: bytes) -> None:
        self._fault_inbox.append(data)

    def submit_control(self, data: bytes) -> None:
        try:
            self._inbox.append(ControlMessage.from_json(data, self.vehicle_id))
        except WireError as e:
            self._inbox.append(e)

    # state -------------------------------------------------------------------------------

    @property
    def active(self) -> Active:
        """Mode, encoder and ``b`` in effect: the acted-on command's, else the config's."""
        src = self.acting if self.acting is not None else self.link_config
        if src is not self._active_of:  # both are frozen: one look per new source
            old, self._active_of = self._active_of, src
            # each tick's new command mostly repeats the last one's: keep the converted tuple
            if src.mode != old.mode or src.encoder != old.encoder or src.b != old.b:
                self._active = _active_from(src)
        return self._active

    @property
    def predictor(self) -> Predictor | None:
        """The vehicle-side predictor in effect (None: the held sample is used)."""
        return self.link_config.predictor if self.active[0].uses_vehicle_predictor else None

    def _params(self) -> VehicleLawParams:
        """The law's parameters for the active mode and link configuration; a change of the
        predictor's setup (its kind, the encoder or ``b``, which set its range) starts it
        empty; a delay change only moves its horizon cap."""
        active, lc = self.active, self.link_config
        if active is self._law_active and lc is self._law_lc and self._law_params is not None:
            return self._law_params  # the same objects as last tick (both are immutable)
        self._law_active, self._law_lc = active, lc
        mode, encoder, b = active
        key = (
            mode, encoder, b, lc.predictor, lc.steering_predictor, lc.delay_s, lc.jitter_s,
            lc.energy_guard, lc.tank,
        )  # fmt: skip
        if key == self._law_key and self._law_params is not None:
            return self._law_params
        old = self._law_params
        matched = encoder is Encoder.MATCHED
        wave = mode.uses_waves
        b_row = np.array([b], dtype=np.float64)
        params = VehicleLawParams(
            b=b_row,
            matched=np.array([matched]),
            wave=np.array([wave]),
            guard=np.array([lc.energy_guard and wave]),
            tank_cap=np.array([lc.tank], dtype=np.float64),
            tdpa=np.array([mode.uses_tdpa]),
            filter_alpha=filter_gain(
                [mode.uses_wave_filter], [WAVE_FILTER_HZ.default], self.cfg.period_s
            ),
            predictor=np.array(
                [predictor_codes(mode, lc.predictor, lc.steering_predictor)], dtype=np.int64
            ),
            horizon_cap_s=predictor_horizon_s(
                np.array([lc.delay_s]), np.array([lc.jitter_s]), self.cfg.period_s
            ),
            scale=predictor_range(b_row, self.cfg.params.v_max, [wave], [matched], [False]),
            servo=self._servo_rows,
            integrating=np.array([matched and wave]),
        )
        if old is None or any(
            not np.array_equal(getattr(old, f), getattr(params, f))
            for f in ("predictor", "matched", "b")
        ):
            reset_predictor(self.law, 0)
        if params.guard[0] and (old is None or not old.guard[0]):
            reset_guard(self.law, 0, params.tank_cap[0])  # the tank starts full
        elif old is not None:
            resize_tank(self.law.tank, old.tank_cap, params.tank_cap)
        self._law_key, self._law_params = key, params
        # the step's arguments but the time: the same arrays every tick, refilled in place
        self._law_args = (
            self.law,
            params,
            self._new,
            self._stamp,
            self._v_recv,
            self._budget,
            self._y_r,
        )
        self._step = entry_for(
            vehicle_steps, *self._law_args, 0.0, self.cfg.period_s, self._law_out, 0, 1
        )
        return params

    def link_ok(self, now_s: float) -> bool:
        return self.safety.watchdog.ok(now_s)

    def drop_counts(self) -> dict[str, int]:
        return self.link.counters.with_decode_drops(self.dropped)

    # the tick ----------------------------------------------------------------------------

    def tick(
        self, now_s: float, send: Callable[[VehicleFeedback], None] | None = None
    ) -> TickResult:
        """One tick at ``now_s``. ``send``, if given, gets the feedback as soon as it is built,
        before the servo and the backend run (the agent hands it to zenoh there)."""
        period = self.cfg.period_s
        if self._last_now is None:
            dt = elapsed = period
        else:
            elapsed = max(now_s - self._last_now, 0.0)
            dt = min(elapsed, 5.0 * period)
        self._last_now = now_s
        # the servo and the model step at most 5 periods; braking follows the real time passed,
        # so a stalled loop never brakes slower than decel
        self._brake_dt = elapsed

        self._drain(now_s)
        self._hand_over(now_s)
        released = self.link.release(now_s, lead_s=0.5 * period)
        if released is not None:
            self._act_on(released, now_s)
        was_armed = self.safety.armed
        self.safety.check(now_s, gap_s=elapsed)
        if was_armed and not self.safety.armed:
            self._start_braking()

        mode, encoder, _ = self.active
        self._params()  # rebuilt (and the step bound to it) when the configuration changed
        wave = mode.uses_waves
        matched = encoder is Encoder.MATCHED
        cmd = self.acting
        self._new[0] = released is not None
        if cmd is not None:
            self._v_recv[0] = cmd.u_o
            self._budget[0] = cmd.energy
            self._stamp[0] = self.acting_sent_s
        self.forward_delay_s = now_s - self.acting_sent_s if cmd is not None else None
        y_r = self._y_r
        y_r[0, 0], y_r[0, 1] = self.measurement.speed_mps, self.measurement.yaw_rate_rps
        self._sp_before[:] = self.law.setpoint[0]
        out = self._law_out
        # the law runs at the nominal period: a late tick is an overrun (counted), not a
        # longer step of the controller
        self._step(*self._law_args, now_s, period, out, 0, 1)
        law = self.law
        check = out.x_r[0, 0] + out.x_r[0, 1] + out.u_r[0, 0] + out.u_r[0, 1]
        if not math.isfinite(check + law.setpoint[0, 0] + law.setpoint[0, 1]):
            self._on_law_fault(now_s)
        u_r = out.u_r
        energy = out.energy
        # the feedback carries the last measurement and this tick's port output, nothing the
        # actuation below changes: it can leave before the servo and the backend run
        feedback = self._feedback(now_s, u_r, y_r, energy, mode, encoder)
        self.seq += 1
        if send is not None:
            send(feedback)
        shift = self._phase_shift(released, now_s) if released is not None else 0.0

        speed, steer = self._actuate(wave and matched, dt)
        self.measurement = self.backend.apply(speed, steer, dt)
        self.applied = (speed, steer)
        status = None
        if now_s >= self._next_status_s:
            self._next_status_s = now_s + self.cfg.status_period_s
            status = self.status(now_s, feedback.seq)
        return TickResult(feedback, status, speed, steer, shift)

    def finish_tick(self) -> None:
        """The tick's deferred work, once its feedback is on the wire (none: the compiled law
        fits the minimum-jerk predictor within the tick)."""

    def stop(self) -> None:
        """Disarm and command the backend to stop at once (exit path)."""
        self.safety.armed = False
        self.applied = (0.0, 0.0)
        self.backend.stop()

    # pieces of the tick ------------------------------------------------------------------

    def _drain(self, now_s: float) -> None:
        while self._fault_inbox:
            self._receive_faults(self._fault_inbox.popleft(), now_s)
        if self.faults.faults and now_s - self._faults_heard_s > FAULT_LEASE_S:
            self.faults.clear()
        self.clock_offset_s = self.faults.clock_offset_s(now_s)
        while self._inbox:
            item = self._inbox.popleft()
            if isinstance(item, WireError):
                self.dropped[item.reason] += 1
            elif isinstance(item, tuple):
                self._receive_command(item[0], now_s, item[1])
            elif isinstance(item, ControlMessage):
                self._receive_control(item, now_s)
            else:
                self._receive_config(item)

    def _receive_command(self, cmd: OperatorCommand, now_s: float, arrived_s: float) -> None:
        if cmd.estop:
            was_armed = self.safety.armed
            self.safety.emergency_stop(now_s)
            if was_armed:
                self._start_braking()
        if cmd.session != self.session:
            # A new station session takes over only once the current one has been silent for a
            # watchdog period: two stations cannot fight, and stale packets of an old session
            # cannot reset the receiver. Latches are untouched either way.
            if not self.free(now_s):
                self.dropped["session"] += 1
                return
            if self.safety.armed:
                # the owner went silent while driving: the car latches as its watchdog would,
                # and stays stopped until the new owner arms
                self.safety.trip(now_s)
                self._start_braking()
            self._take(cmd.session, now_s)
        self._session_seen_s = now_s
        self.received += 1
        sent_s = cmd.stamp_s + cmd.clock_offset_s - self.clock_offset_s
        self.link.push(cmd.seq, sent_s, cmd, now_s, arrived_s)

    def free(self, now_s: float) -> bool:
        """No owner, or the owner silent for the watchdog time: the next session's commands
        take the car."""
        return self.session is None or now_s - self._session_seen_s > self.cfg.watchdog_s

    def _take(self, session: int, now_s: float) -> None:
        """``session`` becomes the owner: the receiver starts afresh, latches stay."""
        self.session = session
        self.owner_since_s = now_s
        self._session_seen_s = now_s
        self.link.reset()
        self.phase.reset()
        reset_guard(self.law, 0, self._law_params.tank_cap[0] if self._law_params else 0.0)
        reset_receiver(self.law, 0)

    def _receive_control(self, msg: ControlMessage, now_s: float) -> None:
        claim = self.claims.get(msg.session)
        if claim is None:
            if len(self.claims) >= MAX_STATIONS:
                oldest = min(self.claims, key=lambda s: self.claims[s].heard_s)
                del self.claims[oldest]
            claim = self.claims[msg.session] = StationClaim(msg.station, msg.identity, now_s)
        claim.station, claim.identity, claim.heard_s = msg.station, msg.identity, now_s
        if msg.request and not claim.request:
            claim.request_since_s = now_s
        claim.request = msg.request
        claim.release = msg.release

    def standstill(self) -> bool:
        return (
            abs(self.measurement.speed_mps) < STANDSTILL_MPS
            and abs(self.applied[0]) < STANDSTILL_MPS
        )

    def _hand_over(self, now_s: float) -> None:
        """The owner released the car and a station asks for it: hand over, but only while the
        car is disarmed and standing still. The new owner must arm (an arm pulse after it took
        over); the old owner's commands are then another session's and dropped."""
        for session in [s for s, c in self.claims.items() if now_s - c.heard_s > CONTROL_LEASE_S]:
            del self.claims[session]
        owner = self.claims.get(self.session) if self.session is not None else None
        if owner is None or not owner.release or self.safety.armed or not self.standstill():
            return
        waiting = [
            (c.request_since_s, s)
            for s, c in self.claims.items()
            if c.request and s != self.session
        ]
        if not waiting:
            return
        new = min(waiting)[1]
        self.last_handover = (self.session, new)
        self.handovers += 1
        owner.release = False
        self.claims[new].request = False
        self._take(new, now_s)

    def control_state(self, now_s: float) -> dict[str, object]:
        """:attr:`Status.control`."""
        owner: dict[str, object] | None = None
        release = False
        if self.session is not None:
            claim = self.claims.get(self.session)
            if claim is None:
                owner = {
                    "session": self.session,
                    "station": f"session {self.session:08x}",
                    "identity": "",
                    "since_s": self.owner_since_s + self.clock_offset_s,
                }
            else:
                owner = claim.entry(self.session, self.owner_since_s + self.clock_offset_s)
                release = claim.release
        requests = [
            c.entry(s, c.request_since_s + self.clock_offset_s)
            for s, c in sorted(self.claims.items(), key=lambda kv: kv[1].request_since_s)
            if c.request and s != self.session
        ]
        return {"owner": owner, "free": self.free(now_s), "release": release, "requests": requests}

    def _receive_faults(self, data: bytes, now_s: float) -> None:
        """Faults already known by id keep their end time; new ones start now."""
        try:
            fc = FaultConfig.from_json(data, self.vehicle_id)
        except WireError as e:
            self.dropped[e.reason] += 1
            return
        self._faults_heard_s = now_s
        known = self.faults.faults
        self.faults.set(
            known[f.id]
            if f.id in known and known[f.id].kind is f.kind
            else replace(f, until_s=math.inf if remaining is None else now_s + remaining)
            for f, remaining in fc.faults
        )

    def _receive_config(self, cfg: LinkConfig) -> None:
        if self._config_heard and cfg == self.link_config:
            return
        self._config_heard = True
        self._apply_link_config(cfg)

    def _apply_link_config(self, cfg: LinkConfig) -> None:
        self.link.configure(cfg.delay_s, cfg.jitter_s, cfg.loss)
        self.link_config = cfg

    def _act_on(self, rel: Released[OperatorCommand], now_s: float) -> None:
        cmd = rel.payload
        before = self.active
        self.acting = cmd
        self.acting_sent_s = rel.sent_s
        if self.active != before:
            self.servo.transfer()
        # fresh: no older than the delay the emulator gave it (configured delay, its ramp, the
        # jitter draw, injected delay) plus watchdog_s; older ones queued during a stall
        emulated_s = max(rel.due_s - rel.sent_s, 0.0)
        self.safety.watchdog.feed(now_s, now_s - rel.sent_s, emulated_s)
        was_armed = self.safety.armed
        self.safety.command(cmd.armed_request, cmd.estop, cmd.arm_pulse, rel.sent_s, now_s)
        if self.safety.armed and not was_armed:
            self.servo.transfer()
            # the law forgets the commands it received while the car was not armed (the
            # predictor's history, the wave filter's state): the car did not act on them, and
            # the servo's transfer at the arm would keep them as a setpoint. The station holds
            # its input neutral after an arm, so the predictor would extrapolate the change from
            # a held pedal to neutral into a motion nobody commanded, and a filter still holding
            # the pedal's wave would leave the servo's integral at -k_p times it, which drives
            # the car backwards as the filter empties
            reset_receiver(self.law, 0)
        if was_armed and not self.safety.armed:
            self._start_braking()

    def _phase_shift(self, rel: Released[OperatorCommand], now_s: float) -> float:
        """The phase lock's shift for this release. The tick should come when the command is
        ready: at its due time if the emulator holds it (a delay), else ``arrival_margin_s``
        after it arrived, so that it is acted on at once rather than up to a period later, and
        never arrives while the tick holds the interpreter (its callback would wait for the
        tick's end)."""
        if not self.cfg.phase_lock:
            self.phase.reset()
            return 0.0
        ready = max(rel.due_s, rel.arrived_s + self.cfg.arrival_margin_s)
        return self.phase.update(now_s - ready)

    def _on_law_fault(self, now_s: float) -> None:
        """The law computed a command, wave or setpoint that is not a finite number. Nothing of
        it may reach the backend or the wire: the car latches its e-stop and brakes, and the
        law starts again from rest (the operator's arm after the latch drives a clean state).
        A NaN would otherwise stay in every integrator of the law and go to the actuators."""
        out, law = self._law_out, self.law
        self.law_faults += 1
        self.law_fault = (
            f"x_r {out.x_r[0].tolist()}, u_r {out.u_r[0].tolist()}, "
            f"setpoint {law.setpoint[0].tolist()}, measured {self._y_r[0].tolist()}"
        )
        self.safety.emergency_stop(now_s)
        self._start_braking()
        cap = self._law_params.tank_cap[0] if self._law_params is not None else 0.0
        refill(law, vehicle_state(1))
        reset_guard(law, 0, cap)
        refill(out, vehicle_out(1))

    def _start_braking(self) -> None:
        """Begin a stop from the lesser of the applied setpoint and the measured speed, so the
        brake ramp never asks for more speed than the car has."""
        s, m = self.applied[0], self.measurement.speed_mps
        if s * m <= 0:
            s = 0.0
        elif abs(m) < abs(s):
            s = m
        self.applied = (s, self.applied[1])
        self._braking = True

    def _actuate(self, integrating: bool, dt: float) -> tuple[float, float]:
        """The law's servo setpoints through the actuator limits (armed), or the brake ramp;
        the law's servo state is then settled to what was applied, so it never winds up past a
        limit."""
        lim = self.cfg.limits
        full_steer = self.cfg.params.max_steer_rad
        prev_speed = self.applied[0]
        if self.safety.armed:
            sp = self.servo.apply(self._sp_before, self.law.setpoint[0], integrating, dt)
            speed = min(max(float(sp[0]), -lim.max_speed_mps), lim.max_speed_mps)
            # per tick of the nominal period, as the law's servo limits it: over the real
            # elapsed time this would clip an early tick's setpoint that the law's energy guard
            # already accounted for, and set its integral back where the bench does not
            step = lim.max_accel_mps2 * self.cfg.period_s
            speed = min(max(speed, prev_speed - step), prev_speed + step)
            steer_norm = float(sp[1])
            steer = steer_norm * full_steer
            if not lim.steer_min_rad <= steer <= lim.steer_max_rad:
                steer = min(max(steer, lim.steer_min_rad), lim.steer_max_rad)
                steer_norm = steer / full_steer
            self._braking = False
        else:
            if not self._braking:
                self._start_braking()
                prev_speed = self.applied[0]
            brake_dt = max(dt, self._brake_dt)
            speed = math.copysign(max(abs(prev_speed) - lim.decel_mps2 * brake_dt, 0.0), prev_speed)
            steer = steer_norm = 0.0
        # the servo continues from what was applied: where a limit, the brake or an offset
        # changed its output, its integral is set back so that it gives the applied value for
        # this tick's x_r (anti-windup by back-calculation); otherwise it is left exactly as the
        # law made it
        law = self.law
        x_r = law.command  # the command the servo acted on (before the port was damped)
        p = self.cfg.params
        for c, (applied, gain) in enumerate(((speed, p.servo_kp), (steer_norm, p.steer_kp))):
            if applied != law.setpoint[0, c]:
                law.setpoint[0, c] = applied
                law.integral[0, c] = applied - gain * x_r[0, c]
        return speed, steer

    def _feedback(
        self,
        now_s: float,
        u_r: Array,
        y_r: Array,
        energy: Array,
        mode: Mode,
        encoder: Encoder,
    ) -> VehicleFeedback:
        s = self.safety
        cmd = self.acting
        law, law_out = self.law, self._law_out
        flags = _FEEDBACK_FLAGS[s.armed, s.estop, s.watchdog_tripped, cmd is not None]
        return unchecked(
            VehicleFeedback,
            vehicle_id=self.vehicle_id,
            session=cmd.session if cmd is not None else 0,
            seq=self.seq,
            stamp_s=now_s + self.clock_offset_s,
            u_r=first_pair(u_r),
            y_r=first_pair(y_r),
            energy=first_pair(energy),
            ack_seq=cmd.seq if cmd is not None else 0,
            ack_stamp_s=cmd.stamp_s if cmd is not None else math.nan,
            forward_delay_s=self.forward_delay_s if self.forward_delay_s is not None else math.nan,
            mode=mode,
            encoder=encoder,
            config_version=self.link_config.version,
            flags=flags,
            x_r=first_pair(law_out.x_r),
            v_r=first_pair(law_out.v_r),
            energy_received=first_pair(law.received),
            energy_delivered=first_pair(law.delivered_total),
            dissipation=first_pair(law.dissipation),
            termination=first_pair(law.termination),
        )

    def status(self, now_s: float, seq: int) -> Status:
        mode, encoder, b = self.active
        m = self.measurement
        link_ok = self.link_ok(now_s)
        return Status(
            vehicle_id=self.vehicle_id,
            stamp_s=now_s + self.clock_offset_s,
            speed=m.speed_mps,
            yaw_rate=m.yaw_rate_rps,
            steering=m.steering_rad,
            setpoint=self.applied,
            armed=self.safety.armed,
            estop=self.safety.estop,
            watchdog_tripped=self.safety.watchdog_tripped,
            link_ok=link_ok,
            # the acting command's age is the link's delay only while commands arrive; once
            # they stop it is how long ago the owner went quiet, which is not a delay
            delay_forward_s=self.forward_delay_s if link_ok else None,
            mode=mode,
            encoder=encoder,
            predictor=self.link_config.predictor,
            steering_predictor=self.link_config.steering_predictor,
            energy_guard=self.link_config.energy_guard,
            b=b,
            seq=seq,
            backend=self.backend.name,
            config_version=self.link_config.version,
            received=self.received,
            dropped=self.drop_counts(),
            overruns=self.overruns,
            faults={
                "active": [
                    {"id": f.id, "kind": str(f.kind), "remaining_s": _remaining(f.until_s, now_s)}
                    for f in self.faults.active(now_s)
                ],
                "injected": self.faults.counters.as_dict(),
                "dropped": self.link.counters.faulted,
                "clock_offset_s": self.clock_offset_s,
            },
            control=self.control_state(now_s),
        )


def _remaining(until_s: float, now_s: float) -> float | None:
    return None if math.isinf(until_s) else max(until_s - now_s, 0.0)
