"""The closed-loop simulator: operator model, operator port, Smith predictor, delayed channel,
vehicle-side predictor, vehicle port, servo and vehicle, for many cases stepping together.

One tick of period ``dt`` runs, for every case at once:

1. operator: newest vehicle sample the back link releases -> ``v_o`` (Smith-corrected with the
   measured round trip, energy-guarded) -> operator model -> ``x_o`` -> port -> ``y_o, u_o`` ->
   forward link;
2. vehicle: newest operator sample the forward link releases -> vehicle-side predictor over the
   measured forward delay -> energy guard -> port -> ``x_r, u_r`` -> back link -> vehicle step.

The operator acts on the ``y_o`` of the previous tick (it reacts to what it saw), and the back
direction takes at least one tick (the vehicle's sample of tick n is read at tick n + 1): causal
order, not emulated delay. Metrics are BENCH.md's (:mod:`teleop_core.metrics`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core import params
from teleop_core.driver import DriverParams
from teleop_core.jit import jit
from teleop_core.law import (
    MAX_STEER,
    WHEELBASE,
    OperatorOut,
    OperatorParams,
    OperatorState,
    VehicleLawParams,
    VehicleLawState,
    VehicleOut,
    filter_gain,
    operator_out,
    operator_state,
    operator_steps,
    pedal_scale,
    plant_row,
    predictor_codes,
    predictor_horizon_s,
    predictor_range,
    resize_tank,
    smith_history_steps,
    smith_settle,
    vehicle_out,
    vehicle_rows,
    vehicle_state,
    vehicle_steps,
)
from teleop_core.link import (
    DelayLink,
    LinkState,
    link_receive,
    link_send,
)
from teleop_core.metrics import ResponseMetrics, response_metrics
from teleop_core.modes import (
    PREDICTOR_DEFAULT,
    STEERING_PREDICTOR_DEFAULT,
    Encoder,
    Mode,
    Predictor,
    check_mode_encoder,
    check_scenario_encoder,
)
from teleop_core.operators import ManeuverParams, maneuver_command, pi_row
from teleop_core.passivity import guard_by_default, tank_capacity
from teleop_core.seen import SeenState, seen_row, seen_state
from teleop_core.track import load_track, start_pose
from teleop_core.vehicle import VehicleBatch, VehicleParams
from teleop_core.world import pose_euler_row

if TYPE_CHECKING:
    from teleop_core.course import CourseResult

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

SCENARIOS = ("step", "tracking", "maneuver", "course")
SEEN_POSES = ("feedback", "integrated")
BACK_WIDTH = 8
"""Back link payload: ``u_r`` (2), sent energy (2), the forward stamp acted on, and in a course
batch the car's pose (x, y, heading) when it sent."""
PLAIN_BACK_WIDTH = 5
"""The back link payload of a batch without course cases (no pose: the car's pose, the driver's
view of it and their share of the link's memory are a course's cost only)."""
PLOT_PERIOD_S = 0.01


@dataclass(frozen=True)
class SimCase:
    """One closed-loop case; defaults are MATH.md's reference parameters."""

    name: str
    scenario: str = "step"
    mode: Mode = Mode.WAVE
    encoder: Encoder = Encoder.MATCHED
    delay_s: float = 0.0
    delay_back_s: float | None = None
    jitter_s: float = 0.0
    loss: float = 0.0
    energy_guard: bool | None = None
    """The passivity layer on the delivered waves; None: the mode's default (on in predictor
    modes, :func:`teleop_core.passivity.guard_by_default`)."""
    delay_schedule: tuple[float, ...] | None = None
    """A time-varying one-way delay (both directions), s, one sample every
    ``1/delay_schedule_rate_hz`` from t = 0, held between samples and after the last (a ramp or
    a trace, :mod:`teleop_core.delaytrace`); ``delay_s`` and ``delay_back_s`` are then unused
    but for sizing (the schedule's largest value sizes the link, the predictor's horizon cap,
    the Smith history and the tank)."""
    delay_schedule_rate_hz: float = 10.0
    filter_hz: float = params.WAVE_FILTER_HZ.default
    """Mode wave+filter: the received waves' low-pass cutoff, Hz."""
    pedal_coupled: bool = False
    """The paper's coupling of ``b`` and the pedal's speed gain, ``x_o = p`` (full command
    then means ``b`` m/s in the matched wave modes); by default ``x_o = p v_max / b``."""
    passivity: str = "tank"
    """``"tank"`` (bounded energy tank) or ``"budget"`` (the budget guard)."""
    tank: float | None = None
    """The tank's capacity and initial level per channel and direction (wave energy); None:
    :func:`teleop_core.passivity.tank_capacity` for the case's delays."""
    duration_s: float = 30.0
    dt_s: float = 0.001
    b: float = params.B_SPEED.default
    b_steering: float = params.B_STEERING.default
    step: float = params.STEP.default
    target_speed: float = params.TARGET_SPEED.default
    kp: float = params.TRACKING_KP.default
    ki: float = params.TRACKING_KI.default
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    model: VehicleParams = field(default_factory=VehicleParams)
    maneuver: ManeuverParams = field(default_factory=ManeuverParams)
    predictor: Predictor = PREDICTOR_DEFAULT
    """The vehicle-side predictor of the speed channel (modes wave+mj, wave+predictors)."""
    steering_predictor: Predictor = STEERING_PREDICTOR_DEFAULT
    """The vehicle-side predictor of the steering channel: by default it holds the received
    sample (a driver's steering is not a rest-to-rest movement the minimum-jerk fit can
    extrapolate; docs/course.md)."""
    seed: int = 0
    track: str = "oval"
    """Scenario course: a shipped track's name or a track CSV file
    (:func:`teleop_core.track.load_track`)."""
    driver: DriverParams = field(default_factory=DriverParams)
    """Scenario course: the driver model."""
    seen_pose: str = "feedback"
    """Scenario course, modes without Smith: the driver sees the newest pose received
    (``"feedback"``) or the pose integrated from ``y_o`` (``"integrated"``),
    :mod:`teleop_core.seen`."""

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"require scenario in {SCENARIOS}")
        if self.seen_pose not in SEEN_POSES:
            raise ValueError(f"require seen_pose in {SEEN_POSES}")
        for name in ("delay_s", "jitter_s", "loss"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"require {name} >= 0 and finite")
        if self.delay_back_s is not None and (
            not np.isfinite(self.delay_back_s) or self.delay_back_s < 0
        ):
            raise ValueError("require delay_back_s >= 0 and finite")
        if self.loss >= 1:
            raise ValueError("require loss < 1")
        for name in ("duration_s", "dt_s", "b", "b_steering"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"require {name} > 0 and finite")
        if not -1.0 <= self.step <= 1.0:
            raise ValueError("require -1 <= step <= 1")
        # the response metrics (settling, overshoot, error) are relative to the target speed:
        # a zero target has none to report
        if self.scenario in ("step", "maneuver") and self.step == 0.0:
            raise ValueError(
                f"field 'step': require a non-zero step in scenario {self.scenario} (the "
                "response metrics are relative to the target speed it sets)"
            )
        if self.scenario == "tracking" and self.target_speed == 0.0:
            raise ValueError(
                "field 'target_speed': require a non-zero target speed in scenario tracking "
                "(the response metrics are relative to it)"
            )
        check_mode_encoder(self.mode, self.encoder)
        check_scenario_encoder(self.scenario, self.mode, self.encoder)
        if self.passivity not in ("tank", "budget"):
            raise ValueError("require passivity 'tank' or 'budget'")
        if self.tank is not None and not (np.isfinite(self.tank) and self.tank >= 0):
            raise ValueError("require tank >= 0 and finite")
        if self.delay_schedule is not None:
            if not self.delay_schedule:
                raise ValueError("require a non-empty delay_schedule")
            for d in self.delay_schedule:
                params.DELAY_S.check("delay_schedule", d)
            if not (np.isfinite(self.delay_schedule_rate_hz) and self.delay_schedule_rate_hz > 0):
                raise ValueError("require delay_schedule_rate_hz > 0 and finite")

    @property
    def max_delay_s(self) -> float:
        """The largest forward delay of the run, s."""
        top = max(self.delay_schedule) if self.delay_schedule else 0.0
        return max(self.delay_s, top)

    @property
    def max_back_delay_s(self) -> float:
        top = max(self.delay_schedule) if self.delay_schedule else 0.0
        return max(self.back_delay_s, top)

    @property
    def guarded(self) -> bool:
        """The passivity layer is on (the case's choice, else the mode's default)."""
        return guard_by_default(self.mode) if self.energy_guard is None else self.energy_guard

    def tank_capacity(self) -> Array:
        """``(2,)`` the tank's capacity per channel; zeros for the budget guard."""
        if self.passivity == "budget":
            return np.zeros(2)
        if self.tank is not None:
            return np.full(2, self.tank)
        b = np.array([[self.b, self.b_steering]])
        wave, matched = self.mode.uses_waves, self.encoder is Encoder.MATCHED
        pedal = pedal_scale(b, self.model.v_max, [wave], [matched], [self.pedal_coupled])
        return tank_capacity(b[0], self.max_delay_s + self.max_back_delay_s, pedal[0])

    @property
    def back_delay_s(self) -> float:
        return self.delay_s if self.delay_back_s is None else self.delay_back_s

    @property
    def target(self) -> float:
        """The speed the run should reach: ``target_speed`` (tracking), else the step's speed:
        ``v_max·step``, or ``b·step`` with the paper's coupling in the matched wave modes."""
        if self.scenario == "tracking":
            return self.target_speed
        if self.scenario == "course":
            return self.driver.max_speed_mps
        coupled = self.pedal_coupled and self.mode.uses_waves and self.encoder is Encoder.MATCHED
        return (self.b if coupled else self.vehicle.v_max) * self.step


@dataclass
class Trace:
    """Signals of one case every ``period_s`` for plots: ``(n, 2)`` arrays unless noted."""

    period_s: float
    t: Array
    x_o: Array
    y_o: Array
    x_r: Array
    y_r: Array
    channel_energy: Array
    command_at_vehicle: Array
    """The command the vehicle acted on (prediction or held sample), command units."""


@dataclass
class CaseOutcome:
    """Metrics of one case (BENCH.md) and its trace."""

    case: SimCase
    vehicle: ResponseMetrics
    operator: ResponseMetrics
    channel_energy_min: float
    """Min of ``E_c`` of the channel itself: what the ports sent against what the link released
    to the receivers (holds through gaps included), before any predictor or guard."""
    terminal_energy_min: float
    """Min of the energy the ports really exchanged: the channel plus the predictors and the
    energy guard between it and the ports (``>= 0`` whenever the guard is on)."""
    port_dissipation_min: float | None
    vehicle_energy_min: float
    """Min over t of ``∫ x_r y_r dt`` of the speed channel: the energy into the vehicle
    termination (servo and car); ``>= 0`` for a passive one."""
    port_energy_min: float | None
    """Min over t and both channels of the wave energy the vehicle port took from the channel,
    ``Σ (v_r² - u_r²)/2 dt``: the termination as the channel sees it, each command paired
    with the measurement it was computed from (wave modes; ``>= 0`` for a passive one)."""
    operator_energy_min: float | None
    """Min over t of the operator port's own balance (its dissipation, both channels): ``>= 0``
    for a passive port (wave modes)."""
    initial_energy: float
    """The energy a passivity mechanism starts with (an energy tank's ``E0``), 0 without one."""
    prediction_rms: float | None
    prediction_max_abs: float | None
    trace: Trace
    course: CourseResult | None = None
    """Scenario course: the lap metrics and the driven path."""


class Scenario(NamedTuple):
    """The operator models of a batch (BENCH.md's scenarios) and their state."""

    tracking: BoolArray
    """``(B,)`` the PI speed tracker drives the speed channel (else the constant step)."""
    step_cmd: Array
    maneuver: Array
    """``(B, M)`` the steering channel's command at every step (zeros but in maneuvers)."""
    kp: Array
    ki: Array
    target: Array
    integral: Array
    """``(B,)`` the PI tracker's integral."""
    sched_row: IntArray
    """``(B,)`` the case's row of ``delay_sched``, -1 for a constant delay."""
    delay_sched: Array
    """``(S, T)`` the scheduled one-way delay of each scheduled case at every step, s."""


class Observed(NamedTuple):
    """What the simulator records: the last tick's signals, the energy observers' running
    minima, the speed responses, the prediction error and the plot samples."""

    x_o: Array
    y_o: Array
    x_r: Array
    y_r: Array
    """``(B, 2)`` the measurement the vehicle used in the last tick."""
    cmd: Array
    """``(B, 2)`` the vehicle predictor's output in command units."""
    channel_energy: Array
    energy_min: Array
    terminal_min: Array
    dissipation_min: Array
    vehicle_energy_min: Array
    port_energy_min: Array
    operator_energy_min: Array
    y_o_speed: Array
    """``(B, T)`` the operator's speed feedback at every step."""
    y_r_speed: Array
    n_steps: IntArray
    err_sq: Array
    err_max: Array
    plots: NDArray[np.float32]
    """``(B, 6, n_plot, 2)``: x_o, y_o, x_r, y_r, channel energy, cmd every ``every`` steps."""
    every: int


PLOT_KEYS = ("x_o", "y_o", "x_r", "y_r", "ec", "cmd")


class Buffers(NamedTuple):
    """Scratch arrays of the compiled loop (contiguous, so every call of the law's steps has
    the one signature the live loops use)."""

    x_o: Array
    u_recv: Array
    budget_o: Array
    rtt: Array
    advance: IntArray
    new_b: BoolArray
    new_f: BoolArray
    v_recv: Array
    budget_r: Array
    stamp: Array
    y_r: Array
    send_f: Array
    send_b: Array


GROUP = 64
"""Cases stepped together by :func:`run_steps`: few enough that their ring buffers stay in
cache through a block of steps, enough that each call of the law's steps serves several."""


@jit
def run_steps(
    n0: int,
    n1: int,
    k0: int,
    dt: float,
    op: OperatorState,
    opp: OperatorParams,
    opo: OperatorOut,
    veh: VehicleLawState,
    vehp: VehicleLawParams,
    veho: VehicleOut,
    fwd: LinkState,
    back: LinkState,
    z_f: Array,
    kept_f: BoolArray,
    z_b: Array,
    kept_b: BoolArray,
    speed: Array,
    steer: Array,
    plant: Array,
    sc: Scenario,
    obs: Observed,
    buf: Buffers,
    x_in: Array,
    pose: Array,
    seen: SeenState,
    course: bool,
    group: int,
) -> None:  # pragma: no cover - compiled
    """Steps ``n0 .. n1-1`` of the closed loop (the class docstring's order); ``k0`` is step
    ``n0``'s row in the links' draw blocks ``z_*, kept_*`` ``(block, B)``. ``x_in``
    ``(B, n1 - n0, 2)``, if not empty, replaces the operator models' commands.

    The cases are independent, so they run ``group`` (:data:`GROUP`) at a time through all the
    steps: a group's ring buffers stay in cache (all cases at every step would stream every ring
    through memory at every step). A group stops at its longest case's end, and a case is
    observed only up to its own: what a case reports does not depend on the cases it runs with.
    Cases at the group's end that have ended are no longer stepped (:func:`simulate` sorts a
    batch longest first, so there they all are), so a group costs each case its own steps.
    """
    B = speed.shape[0]
    M = sc.maneuver.shape[1]
    for lo in range(0, B, group):
        hi = min(lo + group, B)
        end = n0
        for i in range(lo, hi):
            end = max(end, obs.n_steps[i])
        for n in range(n0, min(n1, end)):
            while obs.n_steps[hi - 1] <= n:  # the group's last cases have ended: not stepped
                hi -= 1
            k = k0 + n - n0
            now = n * dt
            # operator side: the newest vehicle sample, the operator's command, the step
            link_receive(back, n, buf.new_b, lo, hi)
            for i in range(lo, hi):
                for c in range(2):
                    buf.u_recv[i, c] = back.held[i, c]
                    buf.budget_o[i, c] = back.held[i, 2 + c]
                buf.rtt[i] = now - back.held[i, 4] * dt if back.latest[i] >= 0 else np.nan
                if x_in.shape[1] > 0:
                    buf.x_o[i, 0] = x_in[i, n - n0, 0]
                    buf.x_o[i, 1] = x_in[i, n - n0, 1]
                    continue
                e = sc.target[i] - obs.y_o[i, 0]
                pi = pi_row(sc.integral, i, sc.kp[i], sc.ki[i], e, 0.0, dt)
                buf.x_o[i, 0] = pi if sc.tracking[i] else sc.step_cmd[i]
                buf.x_o[i, 1] = sc.maneuver[i, min(n, M - 1)]
            operator_steps(
                op, opp, buf.x_o, buf.u_recv, buf.budget_o, buf.rtt, buf.advance, dt, opo, lo, hi
            )
            for i in range(lo, hi):
                for c in range(2):
                    buf.send_f[i, c] = opo.u_o[i, c]
                    buf.send_f[i, 2 + c] = opo.energy[i, c]
                if course:
                    h = back.held
                    seen_row(
                        seen, i, opp.smith[i], opo.y_o[i, 0], opo.y_o[i, 1], opo.yhat[i, 0],
                        opo.yhat[i, 1], back.latest[i] >= 0, h[i, 5], h[i, 6], h[i, 7], buf.rtt[i],
                        dt,
                    )  # fmt: skip
            for i in range(lo, hi):  # a scheduled delay applies to what is sent from now on
                row = sc.sched_row[i]
                if row >= 0:
                    fwd.delay_s[i] = sc.delay_sched[row, n]
                    back.delay_s[i] = sc.delay_sched[row, n]
            link_send(fwd, n, buf.send_f, z_f[k], kept_f[k], dt, lo, hi)

            # vehicle side: the newest operator sample, the measurement, the step
            link_receive(fwd, n, buf.new_f, lo, hi)
            for i in range(lo, hi):
                for c in range(2):
                    buf.v_recv[i, c] = fwd.held[i, c]
                    buf.budget_r[i, c] = fwd.held[i, 2 + c]
                buf.stamp[i] = float(fwd.latest[i]) * dt
                buf.y_r[i, 0] = speed[i]
                buf.y_r[i, 1] = speed[i] * math.tan(steer[i]) / plant[i, WHEELBASE]
            vehicle_steps(
                veh, vehp, buf.new_f, buf.stamp, buf.v_recv, buf.budget_r, buf.y_r, now, dt,
                veho, lo, hi,
            )  # fmt: skip
            for i in range(lo, hi):
                for c in range(2):
                    buf.send_b[i, c] = veho.u_r[i, c]
                    buf.send_b[i, 2 + c] = veho.energy[i, c]
                buf.send_b[i, 4] = float(fwd.latest[i])
                if course:
                    for j in range(3):
                        buf.send_b[i, 5 + j] = pose[i, j]
            link_send(back, n, buf.send_b, z_b[k], kept_b[k], dt, lo, hi)
            for i in range(lo, hi):  # pose and plant, over dt, from the measurement and setpoints
                if course:
                    pose_euler_row(pose, i, buf.y_r[i, 0], buf.y_r[i, 1], dt)
                sp = veh.setpoint
                plant_row(speed, steer, i, sp[i, 0], sp[i, 1] * plant[i, MAX_STEER], plant, dt)
            _observe(n, lo, hi, op, opp, opo, veh, veho, obs, buf)


@jit
def _observe(
    n: int,
    lo: int,
    hi: int,
    op: OperatorState,
    opp: OperatorParams,
    opo: OperatorOut,
    veh: VehicleLawState,
    veho: VehicleOut,
    obs: Observed,
    buf: Buffers,
) -> None:  # pragma: no cover - compiled
    """Observers after step ``n``: each end's balance combined (the passivity observer), the
    responses, the prediction error and the plot samples."""
    j = n // obs.every
    plot = n % obs.every == 0 and j < obs.plots.shape[2]
    for i in range(lo, hi):
        if n >= obs.n_steps[i]:
            continue
        wave = opp.wave[i]
        for c in range(2):
            out_ch = veh.received[i, c] - veh.sent[i, c] if wave else veh.raw_power[i, c]
            out_te = veh.delivered_total[i, c] - veh.sent[i, c] if wave else veh.raw_power[i, c]
            ec = op.in_channel[i, c] - out_ch
            obs.channel_energy[i, c] = ec
            obs.energy_min[i, c] = min(obs.energy_min[i, c], ec)
            obs.terminal_min[i, c] = min(obs.terminal_min[i, c], op.in_terminal[i, c] - out_te)
            obs.dissipation_min[i, c] = min(
                obs.dissipation_min[i, c], min(op.dissipation[i, c], veh.dissipation[i, c])
            )
            obs.vehicle_energy_min[i, c] = min(obs.vehicle_energy_min[i, c], veh.termination[i, c])
            obs.port_energy_min[i, c] = min(obs.port_energy_min[i, c], out_te)
            obs.operator_energy_min[i, c] = min(obs.operator_energy_min[i, c], op.dissipation[i, c])
            vp = veho.v_pred[i, c]
            b = opp.b[i, c]
            if wave:
                vp = vp / math.sqrt(b / 2.0) if opp.matched[i] else vp / math.sqrt(2.0 * b)
            obs.cmd[i, c] = vp
            obs.x_o[i, c] = opo.x_o[i, c]
            obs.y_o[i, c] = opo.y_o[i, c]
            obs.x_r[i, c] = veho.x_r[i, c]
            obs.y_r[i, c] = buf.y_r[i, c]
            if plot:
                obs.plots[i, 0, j, c] = opo.x_o[i, c]
                obs.plots[i, 1, j, c] = opo.y_o[i, c]
                obs.plots[i, 2, j, c] = veho.x_r[i, c]
                obs.plots[i, 3, j, c] = buf.y_r[i, c]
                obs.plots[i, 4, j, c] = ec
                obs.plots[i, 5, j, c] = vp
        if n < obs.y_o_speed.shape[1]:
            obs.y_o_speed[i, n] = opo.y_o[i, 0]
            obs.y_r_speed[i, n] = buf.y_r[i, 0]
        err = abs(obs.cmd[i, 1] - opo.x_o[i, 1])
        obs.err_sq[i] += err * err
        obs.err_max[i] = max(obs.err_max[i], err)


def _schedules(cases: Sequence[SimCase], dt: float, steps: int) -> Array:
    """``(S, T)``: each scheduled case's delay at every step (its samples held), s."""
    rows = []
    for c in cases:
        if c.delay_schedule is not None:
            values = np.asarray(c.delay_schedule, dtype=np.float64)
            at = np.floor(np.arange(steps) * dt * c.delay_schedule_rate_hz + 1e-9).astype(int)
            rows.append(values[np.minimum(at, values.size - 1)])
    return np.stack(rows) if rows else np.zeros((0, steps))


class ClosedLoop:
    """All ``cases`` (one shared ``dt``) as one batch: the link model plus the law's two steps
    (:mod:`teleop_core.law`) and the plant, stepped by the compiled :func:`run_steps`;
    :meth:`run` advances them to the end, :meth:`tick` by one step."""

    def __init__(self, cases: Sequence[SimCase]) -> None:
        if not cases:
            raise ValueError("require at least one case")
        dts = {c.dt_s for c in cases}
        if len(dts) != 1:
            raise ValueError("require one dt_s per batch")
        self.cases = list(cases)
        self.dt = dt = dts.pop()
        B = self.batch = len(cases)
        col = np.array
        self.b = col([[c.b, c.b_steering] for c in cases], dtype=np.float64)
        matched = col([c.encoder is Encoder.MATCHED for c in cases])
        wave = col([c.mode.uses_waves for c in cases])
        integrating = wave & matched
        self.n_steps = col([round(c.duration_s / dt) for c in cases], dtype=np.int64)
        self.total = int(self.n_steps.max())

        seeds = [np.random.SeedSequence(c.seed).spawn(3) for c in cases]
        fwd_rngs = [np.random.default_rng(s[0]) for s in seeds]
        back_rngs = [np.random.default_rng(s[1]) for s in seeds]
        jitter = col([c.jitter_s for c in cases], dtype=np.float64)
        loss = col([c.loss for c in cases], dtype=np.float64)
        d_f = col([c.max_delay_s for c in cases], dtype=np.float64)
        d_b = col([c.max_back_delay_s for c in cases], dtype=np.float64)
        self.fwd = DelayLink(B, 4, dt, float(d_f.max()), fwd_rngs, jitter, loss)
        self.course = any(c.scenario == "course" for c in cases)
        """The batch has course cases: the car's pose and what the driver sees are stepped."""
        back_width = BACK_WIDTH if self.course else PLAIN_BACK_WIDTH
        self.back = DelayLink(
            B, back_width, dt, float(d_b.max()), back_rngs, jitter, loss, min_steps=1
        )
        self.fwd.set_delay([c.delay_s for c in cases])
        self.back.set_delay([c.back_delay_s for c in cases])
        self._block = -1
        self._draws = (np.zeros((0, B)), np.zeros((0, B), bool), np.zeros((0, B)))
        self._draws_b = np.zeros((0, B), bool)

        self.plant = VehicleBatch.of([c.vehicle for c in cases])
        self.plant_rows = vehicle_rows(self.plant)
        self.speed = np.zeros(B)
        self.steer = np.zeros(B)
        scheduled = col([c.delay_schedule is not None for c in cases], dtype=np.int64)
        maneuver = np.zeros((B, self.total))
        for i, c in enumerate(cases):
            if c.scenario == "maneuver":
                m = maneuver_command(
                    c.duration_s, dt, c.maneuver, np.random.default_rng(seeds[i][2])
                )
                maneuver[i, : m.size] = m
        self.scenario = Scenario(
            tracking=col([c.scenario == "tracking" for c in cases]),
            step_cmd=col([c.step for c in cases], dtype=np.float64),
            maneuver=maneuver,
            kp=col([c.kp for c in cases], dtype=np.float64),
            ki=col([c.ki for c in cases], dtype=np.float64),
            target=col([c.target_speed for c in cases], dtype=np.float64),
            integral=np.zeros(B),
            sched_row=np.cumsum(scheduled) * scheduled - 1,
            delay_sched=_schedules(cases, dt, self.total),
        )

        guard = col([c.guarded for c in cases]) & wave
        tank = np.stack([c.tank_capacity() for c in cases]) * guard[:, None]
        tdpa = col([c.mode.uses_tdpa for c in cases])
        filters = filter_gain(
            [c.mode.uses_wave_filter for c in cases], [c.filter_hz for c in cases], dt
        )
        self._tank_auto = col([c.passivity == "tank" and c.tank is None for c in cases])
        # the full pedal's scale: the station's model of the car for the operator's wave, the
        # car's own v_max for what the car-side predictors may predict
        coupled = col([c.pedal_coupled for c in cases])
        v_model = col([c.model.v_max for c in cases], dtype=np.float64)
        v_car = col([c.vehicle.v_max for c in cases], dtype=np.float64)
        self.op_params = OperatorParams(
            b=self.b,
            matched=matched,
            wave=wave,
            smith=col([c.mode.uses_smith for c in cases]),
            guard=guard,
            tank_cap=tank.copy(),
            filter_alpha=filters,
            tdpa=tdpa,
            model=vehicle_rows(VehicleBatch.of([c.model for c in cases])),
            model_integrating=integrating,
            pedal=pedal_scale(self.b, v_model, wave, matched, coupled),
        )
        history = smith_history_steps(float((d_f + d_b).max()), float(jitter.max()), dt)
        self.op = operator_state(B, history)
        smith_settle(self.op, self.op_params, np.zeros((B, 2)))
        self.op_out = operator_out(B)
        self.veh_params = VehicleLawParams(
            b=self.b,
            matched=matched,
            wave=wave,
            guard=guard,
            tank_cap=tank.copy(),
            filter_alpha=filters,
            tdpa=tdpa,
            predictor=np.array(
                [predictor_codes(c.mode, c.predictor, c.steering_predictor) for c in cases],
                dtype=np.int64,
            ).reshape(B, 2),
            horizon_cap_s=predictor_horizon_s(d_f, jitter, dt),
            scale=predictor_range(self.b, v_car, wave, matched, coupled),
            servo=self.plant_rows,
            integrating=integrating,
        )
        self.veh = vehicle_state(B)
        self.op.tank[:] = tank
        self.veh.tank[:] = tank
        self.veh_out = vehicle_out(B)

        every = max(1, round(PLOT_PERIOD_S / dt))
        z2 = np.zeros((B, 2))
        self.obs = Observed(
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            z2.copy(),
            np.zeros((B, self.total)),
            np.zeros((B, self.total)),
            self.n_steps,
            np.zeros(B),
            np.zeros(B),
            np.zeros((B, 6, (self.total + every - 1) // every, 2), dtype=np.float32),
            every,
        )
        self.buf = Buffers(
            z2.copy(),
            z2.copy(),
            z2.copy(),
            np.zeros(B),
            np.ones(B, dtype=np.int64),
            np.zeros(B, dtype=bool),
            np.zeros(B, dtype=bool),
            z2.copy(),
            z2.copy(),
            np.zeros(B),
            z2.copy(),
            np.zeros((B, 4)),
            np.zeros((B, back_width)),
        )
        self.pose = np.zeros((B, 3))
        """``(B, 3)`` the car's pose [x m, y m, heading rad] (course: the track's start)."""
        for i, c in enumerate(cases):
            if c.scenario == "course":
                self.pose[i] = start_pose(load_track(c.track))
        self.seen = seen_state(self.pose, history, [c.seen_pose == "integrated" for c in cases])
        self._no_input = np.zeros((B, 0, 2))
        self.n = 0

    @property
    def x_o(self) -> Array:
        return self.obs.x_o

    @property
    def y_o(self) -> Array:
        return self.obs.y_o

    @property
    def x_r(self) -> Array:
        return self.obs.x_r

    @property
    def y_r(self) -> Array:
        return self.obs.y_r

    def set_delay(self, delay_s: ArrayLike, delay_back_s: ArrayLike) -> None:
        """Change every case's one-way delays (s) from this tick on: the links, and the vehicle
        predictor's horizon cap, as a live configuration change does."""
        self.fwd.set_delay(delay_s)
        self.back.set_delay(delay_back_s)
        self.veh_params.horizon_cap_s[:] = predictor_horizon_s(
            self.fwd.delay_s, self.fwd.jitter_s, self.dt
        )
        # a tank sized for the round trip follows it (a full tank keeps what fits)
        sized = self._tank_auto[:, None] & (self.op_params.tank_cap > 0)
        cap = tank_capacity(self.b, self.fwd.delay_s + self.back.delay_s, self.op_params.pedal)
        for p, st in ((self.op_params, self.op), (self.veh_params, self.veh)):
            new = np.where(sized, cap, p.tank_cap)
            resize_tank(st.tank, p.tank_cap, new)
            p.tank_cap[:] = new

    def _run(self, n1: int, x_in: Array) -> None:
        """Steps up to ``n1``, a draw block of the links at a time."""
        block = self.fwd.block
        while self.n < n1:
            b, k0 = divmod(self.n, block)
            if b != self._block:
                z_f, kept_f = self.fwd.draw_block()
                z_b, kept_b = self.back.draw_block()
                self._draws, self._draws_b, self._block = (z_f, kept_f, z_b), kept_b, b
            z_f, kept_f, z_b = self._draws
            end = min(n1, (b + 1) * block)
            run_steps(
                self.n,
                end,
                k0,
                self.dt,
                self.op,
                self.op_params,
                self.op_out,
                self.veh,
                self.veh_params,
                self.veh_out,
                self.fwd.state,
                self.back.state,
                z_f,
                kept_f,
                z_b,
                self._draws_b,
                self.speed,
                self.steer,
                self.plant_rows,
                self.scenario,
                self.obs,
                self.buf,
                x_in if x_in.shape[1] else self._no_input,
                self.pose,
                self.seen,
                self.course,
                GROUP,
            )
            self.n = end

    def advance(self, steps: int, x_o: Array) -> None:
        """``steps`` steps with the operator's command ``x_o`` ``(B, 2)`` held over them."""
        x_in = np.ascontiguousarray(np.broadcast_to(x_o[:, None, :], (x_o.shape[0], steps, 2)))
        self._run(self.n + steps, x_in)  # every row is the same command

    def tick(self, x_o: Array | None = None) -> None:
        """One step; ``x_o`` ``(B, 2)``, if given, replaces the operator models' command."""
        x_in = self._no_input if x_o is None else np.ascontiguousarray(x_o[:, None, :])
        self._run(self.n + 1, x_in)

    def run(self, progress: Callable[[int], None] | None = None) -> None:
        """To the end of the longest case; ``progress`` gets the steps done, per block."""
        while self.n < self.total:
            before = self.n
            self._run(min(self.total, self.n + self.fwd.block), self._no_input)
            if progress is not None:
                progress(self.n - before)


def batch_key(case: SimCase) -> tuple[float, bool]:
    """Which batch :func:`simulate` runs ``case`` in: cases of one ``dt_s`` together, course
    cases apart (they run through :mod:`teleop_core.course`'s runner)."""
    return case.dt_s, case.scenario == "course"


def simulate(
    cases: Sequence[SimCase], progress: Callable[[int], None] | None = None
) -> list[CaseOutcome]:
    """Run ``cases`` (grouped by ``dt_s``, each group one batch) and return their outcomes in order.

    ``progress`` is called with the number of steps done since its previous call.
    """
    out: dict[int, CaseOutcome] = {}
    groups: dict[tuple[float, bool], list[int]] = {}
    # longest first: the loop's groups of cases then end close together
    longest_first = sorted(range(len(cases)), key=lambda i: -cases[i].duration_s / cases[i].dt_s)
    for i in longest_first:
        groups.setdefault(batch_key(cases[i]), []).append(i)
    for idxs in groups.values():
        for i, o in zip(idxs, _simulate_batch([cases[i] for i in idxs], progress), strict=True):
            out[i] = o
    return [out[i] for i in range(len(cases))]


def _simulate_batch(
    cases: Sequence[SimCase], progress: Callable[[int], None] | None
) -> list[CaseOutcome]:
    if cases[0].scenario == "course":
        from teleop_core.course import simulate_course  # the course runner builds on this module

        return simulate_course(cases, progress)
    loop = ClosedLoop(cases)
    loop.run(progress)
    return outcomes_of(loop, loop.n_steps)


def outcomes_of(loop: ClosedLoop, n_steps: IntArray) -> list[CaseOutcome]:
    """Each case's outcome from a loop that ran case ``i`` for ``n_steps[i]`` steps."""
    dt, obs, every = loop.dt, loop.obs, loop.obs.every
    outcomes = []
    for i, c in enumerate(loop.cases):
        n_i = max(1, int(n_steps[i]))
        m_plot = (n_i + every - 1) // every
        vehicle = response_metrics(obs.y_r_speed[i, :n_i], dt, c.target)
        operator = response_metrics(obs.y_o_speed[i, :n_i], dt, c.target)
        wave = c.mode.uses_waves
        maneuver = c.scenario == "maneuver"
        trace = Trace(
            every * dt,
            np.arange(m_plot, dtype=np.float64) * (every * dt),
            *(obs.plots[i, k, :m_plot].astype(np.float64) for k in range(len(PLOT_KEYS))),
        )
        outcomes.append(
            CaseOutcome(
                case=c,
                vehicle=vehicle,
                operator=operator,
                channel_energy_min=float(obs.energy_min[i].min()),
                terminal_energy_min=float(obs.terminal_min[i].min()),
                port_dissipation_min=float(obs.dissipation_min[i].min()) if wave else None,
                vehicle_energy_min=float(obs.vehicle_energy_min[i, 0]),
                port_energy_min=float(obs.port_energy_min[i].min()) if wave else None,
                operator_energy_min=float(obs.operator_energy_min[i].min()) if wave else None,
                initial_energy=2.0 * float(c.tank_capacity().sum()) if wave and c.guarded else 0.0,
                prediction_rms=float(np.sqrt(obs.err_sq[i] / n_i)) if maneuver else None,
                prediction_max_abs=float(obs.err_max[i]) if maneuver else None,
                trace=trace,
            )
        )
    return outcomes
