"""The operator loop's per-tick logic, with the clock passed in (the thread is in ``loop.py``).

Each tick (ARCHITECTURE.md, issue "Operator loop"):

1. apply a pending configuration change at the tick boundary (back-link emulation, mode,
   encoder, ``b``; the Smith model is settled on the car's state when it is switched on);
2. feed the vehicle samples that arrived through zenoh to the back-link emulator, with their
   vehicle stamps mapped to the station clock by the measured clock offset, and take the newest
   one it releases;
3. input -> ``x_o``; held ``u_r`` -> ``v_o``, Smith-corrected with the measured round trip
   (``now - ack_stamp``), energy-guarded when asked;
4. the operator port -> ``y_o, u_o``; the command is encoded and published;
5. channel energy and port dissipation; force feedback from the steering channel's ``y_o``;
   the telemetry snapshot.
"""

from __future__ import annotations

import math
import secrets
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from station.config import ConfigStore, LiveConfig
from station.inputs.manager import InputManager
from teleop_core import SPEED, STEERING, params
from teleop_core.clocksync import ClockSync
from teleop_core.faults import FaultModel
from teleop_core.law import (
    OperatorParams,
    compile_operator_step,
    entry_for,
    filter_gain,
    first_pair,
    operator_out,
    operator_state,
    operator_steps,
    pedal_scale,
    refill,
    resize_tank,
    smith_history_steps,
    smith_settle,
    vehicle_rows,
)
from teleop_core.livelink import LiveLink
from teleop_core.modes import Encoder
from teleop_core.passivity import tank_capacity
from teleop_core.vehicle import VehicleBatch, VehicleParams
from teleop_core.wire import (
    DROP_REASONS,
    MAX_DELAY_S,
    MAX_JITTER_S,
    CommandFlags,
    LinkConfig,
    OperatorCommand,
    VehicleFeedback,
    WireError,
    decode_feedback,
    encode,
    unchecked,
)

Array = NDArray[np.float64]
Pair = tuple[float, float]
MAX_CATCH_UP = 100
"""Most model steps taken in one tick to catch up after the loop ran late."""
ZERO: Pair = (0.0, 0.0)
CLOCK_STEP_TOLERANCE_S = 0.005
"""A clock-offset sample this far outside the estimate's bounds restarts the estimate, s (a
vehicle that rebooted, or an injected clock step); far above the drift over the window."""
_ARM_PULSE = CommandFlags.ARM | CommandFlags.ARM_PULSE
"""The flags of an arming command (a flag union costs a microsecond: made once, not a tick)."""


def live_pedal(cfg: LiveConfig, v_max: float) -> Array:
    """``(1, 2)`` the device command's scale into the port's command for a configuration and
    the station's model of the car (:func:`teleop_core.law.pedal_scale`)."""
    wave, matched = cfg.mode.uses_waves, cfg.encoder is Encoder.MATCHED
    return pedal_scale(np.array([cfg.b_pair]), v_max, [wave], [matched], [False])


def live_tank(cfg: LiveConfig, v_max: float) -> Array:
    """The energy tank's capacity per channel for a configuration and the station's model's
    ``v_max`` (both ends use it)."""
    return tank_capacity(
        np.array(cfg.b_pair), cfg.delay_s + cfg.back_delay_s, live_pedal(cfg, v_max)[0]
    )


def link_config(cfg: LiveConfig, vehicle_id: str, version: int, v_max: float) -> LinkConfig:
    """What the car is told of a configuration (its forward link, mode, encoder, ``b``, the
    passivity layer with its tank, the predictors), at configuration ``version``; ``v_max``
    is the station's model's (it sizes the tank)."""
    tank = live_tank(cfg, v_max)
    return LinkConfig(
        vehicle_id=vehicle_id,
        version=version,
        delay_s=cfg.delay_s,
        jitter_s=cfg.jitter_s,
        loss=cfg.loss,
        mode=cfg.mode,
        encoder=cfg.encoder,
        b=cfg.b_pair,
        energy_guard=cfg.energy_guard,
        predictor=cfg.predictor,
        steering_predictor=cfg.steering_predictor,
        tank=(float(tank[0]), float(tank[1])),
    )


@dataclass(frozen=True)
class Measured:
    """Delays and clock as the station measures them, s (None before they are known)."""

    delay_forward_s: float | None = None
    delay_back_s: float | None = None
    round_trip_s: float | None = None
    clock_offset_s: float | None = None


@dataclass(frozen=True)
class Snapshot:
    """The state after one tick (``GET /api/state``, telemetry, recording). Pairs are
    ``(speed, steering)``; ``x_r, y_r, u_r, v_r`` are the vehicle's, as of the feedback the
    back link released."""

    t: float
    tick: int
    x_o: Pair = ZERO
    y_o: Pair = ZERO
    u_o: Pair = ZERO
    v_o: Pair = ZERO
    x_r: Pair = ZERO
    y_r: Pair = ZERO
    u_r: Pair = ZERO
    v_r: Pair = ZERO
    yhat: Pair = ZERO
    """The Smith model's prediction of the car's response (speed, yaw rate) now."""
    channel_energy: Pair = ZERO
    terminal_energy: Pair = ZERO
    dissipation_operator: Pair = ZERO
    dissipation_vehicle: Pair = ZERO
    vehicle_termination: Pair = ZERO
    """``∫ x_r y_r dt``: the energy into the vehicle termination (servo and car), as of the
    latest feedback; never negative for a passive one (speed channel, docs/math.md)."""
    vehicle_port: Pair = ZERO
    """``Σ (v_r² - u_r²)/2 dt``: the wave energy the vehicle's port took from the channel, as
    of the latest feedback (its delivered energy less its sent); the termination as the
    channel sees it, never negative (docs/math.md, "The balance the channel sees"); zeros in
    raw modes."""
    measured: Measured = field(default_factory=Measured)
    armed: bool = False
    estop: bool = False
    vehicle_armed: bool = False
    vehicle_estop: bool = False
    vehicle_watchdog: bool = False
    vehicle_connected: bool = False
    input_name: str = "none"
    input_connected: bool = False
    input_warning: str | None = None
    feedback_seq: int | None = None
    torque: float = 0.0
    """The wheel's force feedback asked for, in [-1, 1] (positive pulls toward positive
    steering): ``-y_o[steering] / b_steering``, a reaction against the command."""
    observer: bool = False
    """Another station drives the car: this one shows it and sends nothing that moves it."""

    @classmethod
    def of(cls, **fields: Any) -> Snapshot:
        """A snapshot of the given fields and the defaults of the others, without the frozen
        dataclass's ``__init__`` (a ``object.__setattr__`` per field: most of the time the loop
        spends on its snapshot otherwise). Unknown field names are refused."""
        if not _SNAPSHOT_REQUIRED <= fields.keys() <= _SNAPSHOT_NAMES:
            raise TypeError(
                f"snapshot fields: missing {sorted(_SNAPSHOT_REQUIRED - fields.keys())}, "
                f"unknown {sorted(fields.keys() - _SNAPSHOT_NAMES)}"
            )
        snap = object.__new__(cls)
        snap.__dict__.update(_SNAPSHOT_DEFAULTS)
        snap.__dict__.update(fields)
        return snap

    def as_dict(self) -> dict[str, Any]:
        m = self.measured
        return {
            "t": self.t,
            "tick": self.tick,
            **{
                k: list(getattr(self, k))
                for k in ("x_o", "y_o", "u_o", "v_o", "x_r", "y_r", "u_r", "v_r")
            },
            "yhat": list(self.yhat),
            "energy": {
                "channel": list(self.channel_energy),
                "terminal": list(self.terminal_energy),
                "dissipation_operator": list(self.dissipation_operator),
                "dissipation_vehicle": list(self.dissipation_vehicle),
                "operator_port": list(self.dissipation_operator),
                "vehicle_termination": list(self.vehicle_termination),
                "vehicle_port": list(self.vehicle_port),
            },
            "measured": {
                "delay_forward_s": m.delay_forward_s,
                "delay_back_s": m.delay_back_s,
                "round_trip_s": m.round_trip_s,
                "clock_offset_s": m.clock_offset_s,
            },
            "armed": self.armed,
            "estop": self.estop,
            "vehicle_flags": {
                "armed": self.vehicle_armed,
                "estop": self.vehicle_estop,
                "watchdog_tripped": self.vehicle_watchdog,
                "connected": self.vehicle_connected,
            },
            "input": {
                "name": self.input_name,
                "connected": self.input_connected,
                "warning": self.input_warning,
            },
            "feedback_seq": self.feedback_seq,
            "torque": self.torque,
            "observer": self.observer,
        }


_SNAPSHOT_DEFAULTS: dict[str, Any] = {
    f.name: f.default for f in fields(Snapshot) if f.name != "measured" and f.default is not MISSING
} | {"measured": Measured()}
"""Every field's default; ``measured`` is immutable, so one default instance serves all."""
_SNAPSHOT_NAMES = frozenset(f.name for f in fields(Snapshot))
_SNAPSHOT_REQUIRED = _SNAPSHOT_NAMES - _SNAPSHOT_DEFAULTS.keys()


class OperatorController:
    """Per-tick operator logic. ``submit_feedback`` and the ``arm``/``estop`` calls may come from
    any thread; :meth:`tick` runs on the loop's thread."""

    def __init__(
        self,
        vehicle_id: str,
        period_s: float,
        config: ConfigStore,
        inputs: InputManager,
        publish: Callable[[bytes], None],
        model: VehicleParams,
        rng: np.random.Generator,
        vehicle_timeout_s: float = 1.0,
        arm_pulse_s: float = 0.3,
        session: int | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.period_s = period_s
        self.config = config
        self.inputs = inputs
        self.publish = publish
        self.model = model
        self.vehicle_timeout_s = vehicle_timeout_s
        self.arm_pulse_s = arm_pulse_s
        self.session = session or (secrets.randbits(32) or 1)
        self.clock = ClockSync(step_tolerance_s=CLOCK_STEP_TOLERANCE_S)
        self.back: LiveLink[VehicleFeedback] = LiveLink(rng)
        self.faults = FaultModel(rng.spawn(1)[0])
        """Injected back-link faults and this side's clock offset (set from the loop thread)."""
        self.back.faults = self.faults
        self.clock_offset_s = 0.0
        """Injected offset of this side's clock: added to every stamp it sends, s."""
        self.input_disarms = 0
        """Times the active input disconnected while armed (and the station disarmed)."""
        self._input_seen: tuple[object, bool] | None = None
        self._inbox: deque[VehicleFeedback | WireError] = deque(maxlen=4096)
        self._lock = threading.Lock()
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.received = 0
        self.seq = 0
        self.tick_count = 0
        self.law_faults = 0
        """Ticks whose law output was not finite (each latched the e-stop, see :meth:`tick`)."""
        self.law_fault: str | None = None
        """What the latest such tick computed, for the log."""
        self._armed = False
        self._estop = False
        self._arm_until = -math.inf
        compile_operator_step()
        self._history_steps = smith_history_steps(2 * MAX_DELAY_S, MAX_JITTER_S, period_s)
        self.law = operator_state(1, self._history_steps)
        """The control law's state (:func:`teleop_core.law.operator_step` at batch 1: the loop
        calls :func:`~teleop_core.law.operator_steps` over its one element)."""
        self._law_out = operator_out(1)
        self._law_params = self._params_for(config.current)
        self._x_o = np.zeros((1, 2))
        self._u_recv = np.zeros((1, 2))
        self._budget = np.zeros((1, 2))
        self._rtt = np.zeros(1)
        self._advance = np.ones(1, dtype=np.int64)
        self._step = self._bind()
        self.smith_on = False
        """The Smith predictor is on (the active mode uses it)."""
        self._smith_step0 = 0
        self.feedback: VehicleFeedback | None = None
        self.feedback_at = -math.inf
        self.on_arrival: Callable[[VehicleFeedback, float], None] | None = None
        """Called with each feedback taken in and its send time on the station clock (the
        recordings' ``/vehicle``), after the tick's command was published."""
        self._arrived: list[tuple[VehicleFeedback, float]] = []
        self._smith_t0 = 0.0
        self._active: LiveConfig | None = None
        self._t0: float | None = None
        self.snapshot = Snapshot(t=0.0, tick=0)
        self.observer = False
        """Set by the runtime when the car follows another station's session: the input is
        held neutral, nothing is armed, and the snapshot shows the car as measured (no
        prediction of this station's own, so no ghost)."""
        self._was_observer = False

    # any thread -------------------------------------------------------------------------

    def submit_feedback(self, data: bytes) -> None:
        """Decode on arrival, in the receiving (zenoh) thread, while the loop sleeps; the tick
        acts on the result and counts refusals (one writer for the counters)."""
        try:
            self._inbox.append(decode_feedback(data, self.vehicle_id))
        except WireError as e:
            self._inbox.append(e)

    def retarget(self, vehicle_id: str) -> None:
        """Another car, approached like at start: a new session, disarmed, no feedback yet, the
        clock estimate and the back link empty, the law started afresh on the next tick (call
        between two ticks)."""
        with self._lock:
            self._armed = False
            self._arm_until = -math.inf
            self.vehicle_id = vehicle_id
            self.session = secrets.randbits(32) or 1
            self.clock = ClockSync(step_tolerance_s=CLOCK_STEP_TOLERANCE_S)
        self._inbox.clear()
        self.back.reset()
        self.feedback = None
        self.feedback_at = -math.inf
        self._active = None

    def arm(self, now_s: float) -> None:
        """The operator's explicit arm: clears the station's e-stop and sends an arm pulse."""
        if self.observer:
            raise RuntimeError("an observer does not arm the car")
        with self._lock:
            self._estop = False
            self._armed = True
            self._arm_until = now_s + self.arm_pulse_s

    def _on_law_fault(self) -> None:
        """The law computed a wave, a response or an energy that is not a finite number. None
        of it may reach the car or the wheel's motor: the station latches its e-stop, the law
        starts again from rest (its arrays refilled in place, the configuration applied afresh
        next tick, so the Smith model settles on the car's response) and this tick sends and
        shows zeros."""
        out, law = self._law_out, self.law
        self.law_faults += 1
        self.law_fault = (
            f"u_o {out.u_o[0].tolist()}, y_o {out.y_o[0].tolist()}, energy {out.energy[0].tolist()}"
        )
        self.estop()
        refill(law, operator_state(1, self._history_steps))
        refill(out, operator_out(1))
        self._active = None

    def disarm(self) -> None:
        with self._lock:
            self._armed = False

    def estop(self) -> None:
        """Latched until the next :meth:`arm`."""
        with self._lock:
            self._estop = True
            self._armed = False
            self._arm_until = -math.inf

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def estopped(self) -> bool:
        return self._estop

    def add_clock_sample(self, t_send: float, t_remote: float, t_recv: float) -> None:
        skew = self.clock_offset_s
        with self._lock:
            self.clock.add(t_send + skew, t_remote, t_recv + skew)

    def clock_offset(self) -> float | None:
        with self._lock:
            est = self.clock.estimate()
        return None if est is None else est.offset_s

    def vehicle_connected(self, now_s: float) -> bool:
        return now_s - self.feedback_at <= self.vehicle_timeout_s

    def drop_counts(self) -> dict[str, int]:
        return self.back.counters.with_decode_drops(self.dropped)

    # the tick -----------------------------------------------------------------------------

    def _params_for(self, cfg: LiveConfig) -> OperatorParams:
        matched = cfg.encoder is Encoder.MATCHED
        wave = cfg.mode.uses_waves
        return OperatorParams(
            b=np.array([cfg.b_pair], dtype=np.float64),
            matched=np.array([matched]),
            wave=np.array([wave]),
            smith=np.array([cfg.mode.uses_smith]),
            guard=np.array([cfg.energy_guard and wave]),
            tank_cap=live_tank(cfg, self.model.v_max)[None, :],
            tdpa=np.array([cfg.mode.uses_tdpa]),
            filter_alpha=filter_gain(
                [cfg.mode.uses_wave_filter], [params.WAVE_FILTER_HZ.default], self.period_s
            ),
            model=vehicle_rows(VehicleBatch.of([self.model])),
            model_integrating=np.array([matched and wave]),
            pedal=live_pedal(cfg, self.model.v_max),
        )

    def _bind(self) -> Callable[..., None]:
        """The law's compiled step for this controller's arguments (:func:`entry_for`): the same
        arrays every tick, refilled in place."""
        self._law_args = (
            self.law, self._law_params, self._x_o, self._u_recv, self._budget, self._rtt,
            self._advance, self.period_s, self._law_out, 0, 1,
        )  # fmt: skip
        return entry_for(operator_steps, *self._law_args)

    def _apply_config(self, cfg: LiveConfig, now_s: float) -> None:
        """A new configuration at the tick boundary. Switching the Smith predictor on (or
        changing its encoder) settles its model on the car's last measured response."""
        old = self._active
        self.back.configure(cfg.back_delay_s, cfg.jitter_s, cfg.loss)
        old_cap = self._law_params.tank_cap
        self._law_params = self._params_for(cfg)
        self._step = self._bind()
        cap = self._law_params.tank_cap
        if old is None or (cfg.energy_guard and not old.energy_guard):
            self.law.tank[:] = cap  # the tank starts full
            self.law.delivered[:] = 0.0
        else:
            resize_tank(self.law.tank, old_cap, cap)
        self.smith_on = cfg.mode.uses_smith
        if self.smith_on and (old is None or old.encoder != cfg.encoder or not old.mode.uses_smith):
            y_r = np.array([self.feedback.y_r]) if self.feedback is not None else np.zeros((1, 2))
            smith_settle(self.law, self._law_params, y_r)
            self._smith_t0 = now_s
            self._smith_step0 = int(self.law.step[0])
        self._active = cfg

    def _drain(self, now_s: float, offset: float) -> None:
        while self._inbox:
            fb = self._inbox.popleft()
            if isinstance(fb, WireError):
                self.dropped[fb.reason] += 1
                continue
            self.received += 1
            t_station = fb.stamp_s - offset - self.clock_offset_s
            if self.on_arrival is not None:
                self._arrived.append((fb, t_station))
            self.back.push(fb.seq, t_station, fb, now_s)

    def _report_arrivals(self) -> None:
        """:attr:`on_arrival` for the feedback this tick took in, once its command is out."""
        arrived = self._arrived
        if arrived and self.on_arrival is not None:
            for fb, t_station in arrived:
                self.on_arrival(fb, t_station)
        arrived.clear()

    def tick(self, now_s: float) -> Snapshot:
        if self._t0 is None:
            self._t0 = now_s
        cfg = self.config.current
        observer = self.observer
        if observer != self._was_observer:
            self._was_observer = observer
            if observer:
                with self._lock:
                    self._armed = False
                    self._arm_until = -math.inf
            self._active = None  # the law starts from the car's state either way
        if cfg is not self._active:
            self._apply_config(cfg, now_s)
        self.clock_offset_s = skew = self.faults.clock_offset_s(now_s)
        stamp_s = now_s + skew
        offset = self.clock_offset()
        self._drain(now_s, offset or 0.0)
        rel = self.back.release(now_s, lead_s=0.5 * self.period_s)
        if rel is not None:
            self.feedback = rel.payload
            self.feedback_at = now_s
        fb = self.feedback

        mode = cfg.mode
        inp = self.inputs.read(now_s)
        self._disarm_on_disconnect(inp.connected)
        x_o = self._x_o
        if observer or not self._armed:
            # the input drives nothing: the car is someone else's, or not armed. A disarmed
            # station that sent the held pedal would fill the car's predictor with a command
            # the arm then takes back (the input is held neutral after an arm): the drop from
            # it to neutral, extrapolated, would move the car after the arm by itself
            x_o[0, 0] = x_o[0, 1] = 0.0
        else:
            x_o[0, 0], x_o[0, 1] = inp.throttle, inp.steering
        if fb is not None:
            self._u_recv[0] = fb.u_r
            self._budget[0] = fb.energy
        ours = fb is not None and fb.has_ack and fb.session == self.session
        rtt = (stamp_s - fb.ack_stamp_s) if (fb is not None and ours) else math.nan
        self._rtt[0] = rtt
        if self.smith_on:
            # model steps for the loop periods elapsed (more than one after an overrun), so the
            # model's time-stamped history stays on the station clock
            target = round((now_s - self._smith_t0) / self.period_s) + 1
            done = int(self.law.step[0]) - self._smith_step0
            self._advance[0] = min(max(1, target - done), MAX_CATCH_UP)
        out = self._law_out
        self._step(*self._law_args)
        check = out.u_o[0, 0] + out.u_o[0, 1] + out.y_o[0, 0] + out.y_o[0, 1]
        if not math.isfinite(check + out.energy[0, 0] + out.energy[0, 1]):
            self._on_law_fault()
        x_o, u_o, y_o, v_o = out.x_o, out.u_o, out.y_o, out.v_o
        energy = out.energy

        with self._lock:
            if self._estop:
                flags = CommandFlags.ESTOP
            elif self._armed:
                flags = _ARM_PULSE if now_s <= self._arm_until else CommandFlags.ARM
            else:
                flags = CommandFlags.NONE
            armed, estop = self._armed, self._estop
        cmd = unchecked(
            OperatorCommand,
            vehicle_id=self.vehicle_id,
            session=self.session,
            seq=self.seq,
            stamp_s=stamp_s,
            clock_offset_s=offset or 0.0,
            u_o=first_pair(u_o),
            energy=first_pair(energy),
            mode=mode,
            encoder=cfg.encoder,
            b=cfg.b_pair,
            flags=flags,
        )
        self.publish(encode(cmd))
        self.seq += 1
        self._report_arrivals()
        yhat = out.yhat
        # the steering channel's y_o is the force the port presents to the operator, so the
        # wheel feels it as a reaction, against the command: a centring torque that grows with
        # the response (with the same sign the wheel would be pushed further into the turn, a
        # negative spring that runs a released wheel to full lock)
        torque = 0.0 if observer else min(max(-float(y_o[0, STEERING]) / cfg.b.steering, -1.0), 1.0)
        self.inputs.feedback(torque)
        source = self.inputs.source
        observe = getattr(source, "observe", None)
        if callable(observe):
            observe(float(y_o[0, SPEED]))
        self.tick_count += 1
        snap = self._snapshot(
            now_s, x_o, y_o, u_o, v_o, yhat, fb, rtt, offset, armed, estop, inp, torque
        )
        if observer:
            # the car as measured: this station predicts nothing, so there is no ghost
            snap = replace(snap, observer=True, x_o=ZERO, y_o=snap.y_r, u_o=ZERO, yhat=snap.y_r)
        self.snapshot = snap
        return snap

    def _disarm_on_disconnect(self, connected: bool) -> None:
        """A device that says it disarms on disconnect (the G29) and goes from connected to
        disconnected while armed disarms the station: the car brakes to a stop and stays
        stopped until the operator arms again (a reconnected wheel never resumes by itself)."""
        source = self.inputs.source
        seen, self._input_seen = self._input_seen, (source, connected)
        if seen is None or seen[0] is not source or not seen[1] or connected:
            return
        if getattr(source, "disarm_on_disconnect", False):
            with self._lock:
                if self._armed:
                    self._armed = False
                    self.input_disarms += 1

    def _snapshot(
        self,
        now_s: float,
        x_o: Array,
        y_o: Array,
        u_o: Array,
        v_o: Array,
        yhat: Array,
        fb: VehicleFeedback | None,
        rtt: float,
        offset: float | None,
        armed: bool,
        estop: bool,
        inp: Any,
        torque: float,
    ) -> Snapshot:
        measured = Measured(
            delay_forward_s=fb.forward_delay_s if fb is not None and fb.has_ack else None,
            delay_back_s=(
                (now_s - (fb.stamp_s - (offset or 0.0) - self.clock_offset_s))
                if fb is not None
                else None
            ),
            round_trip_s=rtt if math.isfinite(rtt) else None,
            clock_offset_s=offset,
        )
        law = self.law
        common = {
            "t": now_s,
            "tick": self.tick_count,
            "x_o": first_pair(x_o),
            "y_o": first_pair(y_o),
            "u_o": first_pair(u_o),
            "v_o": first_pair(v_o),
            "yhat": first_pair(yhat),
            "measured": measured,
            "armed": armed,
            "estop": estop,
            "vehicle_connected": self.vehicle_connected(now_s),
            "input_name": self.inputs.source.name,
            "input_connected": inp.connected,
            "input_warning": inp.warning,
            "torque": torque,
            "dissipation_operator": first_pair(law.dissipation),
        }
        if fb is None:
            return Snapshot.of(
                channel_energy=first_pair(law.in_channel),
                terminal_energy=first_pair(law.in_terminal),
                **common,
            )
        # the vehicle end's net power in, Σ(u_r² - v_r²)/2 dt, is known as of its latest feedback
        sent0, sent1 = fb.energy
        return Snapshot.of(
            x_r=fb.x_r,
            y_r=fb.y_r,
            u_r=fb.u_r,
            v_r=fb.v_r,
            channel_energy=(
                float(law.in_channel[0, 0]) + (sent0 - fb.energy_received[0]),
                float(law.in_channel[0, 1]) + (sent1 - fb.energy_received[1]),
            ),
            terminal_energy=(
                float(law.in_terminal[0, 0]) + (sent0 - fb.energy_delivered[0]),
                float(law.in_terminal[0, 1]) + (sent1 - fb.energy_delivered[1]),
            ),
            dissipation_vehicle=fb.dissipation,
            vehicle_termination=fb.termination,
            vehicle_port=(
                (fb.energy_delivered[0] - sent0, fb.energy_delivered[1] - sent1)
                if fb.mode.uses_waves
                else ZERO
            ),
            vehicle_armed=fb.armed,
            vehicle_estop=fb.estop,
            vehicle_watchdog=fb.watchdog_tripped,
            feedback_seq=fb.seq,
            **common,
        )
