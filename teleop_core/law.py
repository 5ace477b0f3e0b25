"""The control law of each end, as one pure, compiled transition per end (MATH.md).

:func:`operator_step` is everything the station computes from the operator's command ``x_o``
and the newest vehicle sample it holds: Smith correction (eq. 9, 10) with the measured round
trip, energy guard, operator port (eq. 8 or 3), energy sent, the channel and terminal energy at
this end and the port's dissipation, and the Smith model's own step. :func:`vehicle_step` is
everything the vehicle computes from the newest operator sample it holds and its measurement
``y_r``: the predictor over the forward delay (hold, linear or bounded minimum jerk), energy
guard, vehicle port (eq. 8 or 4), energy accounting, and the speed/steering servo.

Both take a state, inputs and parameters, all arrays with a leading batch axis, and write their
outputs into preallocated arrays; the state is updated in place (its arrays are the state: the
functions keep nothing else). The batched simulator (:mod:`teleop_core.sim`) is a link model
plus these two steps; the live loops call them at batch 1. Everything is compiled with numba
(``cache=True``: a second start loads the machine code from disk).

Channels: index 0 = longitudinal (speed), 1 = steering (yaw rate), as everywhere in the core.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.jit import jit
from teleop_core.link import JITTER_TAIL_SIGMAS
from teleop_core.modes import Mode, Predictor
from teleop_core.predictors import profile
from teleop_core.vehicle import VehicleBatch
from teleop_core.waves import wave_from_command

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

_jit = jit

# Columns of a vehicle parameter row (``VehicleParams`` order).
V_MAX, T_V, K_I, WHEELBASE, MAX_STEER, T_STEER, K_S, K_P, K_P_S, ACCEL = range(10)
N_VEHICLE_PARAMS = 10

# Vehicle-side predictors.
PRED_NONE, PRED_ZOH, PRED_LINEAR, PRED_MJ = 0, 1, 2, 3

# Bounded minimum-jerk predictor (MATH.md): samples recorded at most every RECORD_PERIOD_S of
# sender time into a ring of WINDOW; a channel is at rest while it moves less than
# REST_TOL·scale per record for REST_S; a movement's start is searched up to MAX_LEAD_S before
# the rest was seen to end and its duration in [MIN_DURATION_S, MAX_DURATION_S], on a coarse grid
# of N_DURATIONS x N_LEADS candidates and then REFINEMENTS rounds of a local 5 x 5 grid (each
# 2.5 times finer).
RECORD_PERIOD_S = 0.01
WINDOW = 160
REST_S = 0.05
REST_TOL = 5e-4
MIN_SAMPLES = 3
MIN_DURATION_S = 0.2
MAX_DURATION_S = 2.0
MAX_LEAD_S = 0.3
N_DURATIONS = 4
N_LEADS = 8
REFINEMENTS = 4
LOCAL = 5

# The candidate grids, built once with numpy (the compiled fit reads them as constants).
_DURATIONS = np.geomspace(MIN_DURATION_S, MAX_DURATION_S, N_DURATIONS)
_LEADS = np.linspace(0.0, MAX_LEAD_S, N_LEADS)
_LOCAL = np.linspace(-1.0, 1.0, LOCAL)
_LEAD_STEP = MAX_LEAD_S / max(N_LEADS - 1, 1)
_LOG_RATIO = float(np.log(_DURATIONS[1] / _DURATIONS[0]))
_CANDIDATES = N_DURATIONS * N_LEADS
_CANDIDATE_ROW = max(_CANDIDATES, LOCAL * LOCAL)
FIT_SCRATCH = 2 * WINDOW + 5 * _CANDIDATE_ROW
"""Length of a fit's scratch row: its samples' times and values, then five rows of candidates
(start, duration, 1/duration and the two sums)."""


# how the adapters and the simulator configure the law


PREDICTOR_CODES = {Predictor.ZOH: PRED_ZOH, Predictor.LINEAR: PRED_LINEAR, Predictor.MJ: PRED_MJ}


def predictor_code(mode: Mode, predictor: Predictor) -> int:
    """The law's predictor code for a mode and the configured vehicle-side predictor."""
    return PREDICTOR_CODES[predictor] if mode.uses_vehicle_predictor else PRED_NONE


def predictor_codes(mode: Mode, speed: Predictor, steering: Predictor) -> tuple[int, int]:
    """The law's predictor codes of both channels (speed, steering) for a mode."""
    return predictor_code(mode, speed), predictor_code(mode, steering)


def smith_history_steps(round_trip_max_s: float, jitter_max_s: float, dt: float) -> int:
    """Smith history length (model steps) for the longest round trip, with the jitter tail."""
    return int(np.ceil((round_trip_max_s + 2 * JITTER_TAIL_SIGMAS * jitter_max_s + 4 * dt) / dt))


def predictor_horizon_s(delay_s: ArrayLike, jitter_s: ArrayLike, dt: float) -> Array:
    """The vehicle-side predictor's horizon cap: the configured forward delay with the jitter
    tail and two loop periods (a sample can be acted on up to a period late at each end)."""
    d = np.asarray(delay_s, dtype=np.float64)
    return d + JITTER_TAIL_SIGMAS * np.asarray(jitter_s, dtype=np.float64) + 2.0 * dt


def vehicle_rows(params: VehicleBatch) -> Array:
    """``(B, 10)`` parameter rows (columns :data:`V_MAX` ... :data:`ACCEL`) of a vehicle batch."""
    return np.stack(
        [
            params.v_max,
            params.time_constant_s,
            params.servo_gain,
            params.wheelbase_m,
            params.max_steer_rad,
            params.steer_time_constant_s,
            params.steer_gain,
            params.servo_kp,
            params.steer_kp,
            params.max_accel_mps2,
        ],
        axis=1,
    ).astype(np.float64)


# ------------------------------------------------------------------------------------------
# shared pieces


@_jit
def _yaw_rate(speed: float, steer: float, wheelbase: float) -> float:
    return speed * math.tan(steer) / wheelbase


@_jit
def remote_port(
    v_r: float, y_r: float, b: float, matched: bool
) -> tuple[float, float]:  # pragma: no cover - compiled
    """Vehicle port: ``(x_r, u_r)`` of eq. 8 (matched: ``x_r = -y_r/(2b) + v_r/sqrt(2b)``,
    ``u_r = y_r/sqrt(2b)``) or eq. 4 solved causally (``x_r = sqrt(2/b) v_r - y_r/b``,
    ``u_r = -v_r + sqrt(2/b) y_r``), one channel."""
    if matched:
        inv = 1.0 / math.sqrt(2.0 * b)
        return -y_r / (2.0 * b) + inv * v_r, inv * y_r
    k = math.sqrt(2.0 / b)
    return k * v_r - y_r / b, -v_r + k * y_r


@_jit
def operator_port(
    x_o: float, v_o: float, b: float, matched: bool
) -> tuple[float, float]:  # pragma: no cover - compiled
    """Operator port: ``(y_o, u_o)`` of eq. 8 (matched: ``y_o = (b/2) x_o + sqrt(b/2) v_o``,
    ``u_o = sqrt(b/2) x_o``) or eq. 3 solved causally (``y_o = b x_o + sqrt(2b) v_o``,
    ``u_o = sqrt(2b) x_o + v_o``), one channel."""
    if matched:
        beta = math.sqrt(b / 2.0)
        return 0.5 * b * x_o + beta * v_o, beta * x_o
    k = math.sqrt(2.0 * b)
    return b * x_o + k * v_o, k * x_o + v_o


@_jit
def _within(v: float, room: float, dt: float) -> tuple[float, bool, float]:
    """Deliver ``v`` if its energy ``v²/2 dt`` fits in ``room``, else the wave of ``v``'s sign
    that uses exactly ``room``. Returns the wave, whether it was scaled, and its energy.
    A ``room`` below zero holds nothing: a delivery within the tolerance can leave a tank a
    rounding below empty, and the square root of that room is NaN, which would then stay in
    every integrator of the law downstream."""
    room = max(room, 0.0)
    want = 0.5 * v * v * dt
    if want > room * (1.0 + 1e-12) + 1e-15:
        out = math.copysign(math.sqrt(2.0 * room / dt), v) if v != 0.0 else 0.0
        return out, True, 0.5 * out * out * dt
    return v, False, want


@_jit
def _guard(
    v: float, budget: float, delivered: NDArray[np.float64], i: int, c: int, dt: float
) -> tuple[float, bool]:  # pragma: no cover - compiled
    """Energy guard: deliver ``v`` unless it overdraws the sender's budget, then scale it to
    what is left. Updates ``delivered[i, c]``; returns the wave and whether it was scaled."""
    out, scaled, spent = _within(v, max(budget - delivered[i, c], 0.0), dt)
    delivered[i, c] += spent
    return out, scaled


@_jit
def _tank(
    v: float,
    budget: float,
    level: NDArray[np.float64],
    seen: NDArray[np.float64],
    i: int,
    c: int,
    cap: float,
    dt: float,
) -> tuple[float, bool]:  # pragma: no cover - compiled
    """Bounded energy tank (after Franken, Stramigioli et al. 2011): the tank ``level[i, c]``
    fills with the wave energy the sender reports sent (its stamped ``budget``; ``seen`` is the
    last one counted) and empties by what is delivered; it holds at most ``cap``, so energy banked
    while a prediction delivered less than arrived is dissipated rather than released late. A wave
    that would empty it is scaled to what is left. Returns the wave and whether it was scaled."""
    inflow = budget - seen[i, c]
    if inflow > 0.0:
        seen[i, c] = budget
        level[i, c] = min(level[i, c] + inflow, cap)
    room = level[i, c]
    out, scaled, spent = _within(v, room, dt)
    level[i, c] = 0.0 if scaled else max(room - spent, 0.0)
    return out, scaled


@_jit
def _tdpa_out(
    a: float,
    b: float,
    budget: float,
    e_in: NDArray[np.float64],
    e_out: NDArray[np.float64],
    scaled: NDArray[np.int64],
    i: int,
    c: int,
    dt: float,
) -> float:  # pragma: no cover - compiled
    """Time-domain passivity observer and controller at one port of the raw channel (Ryu and
    Hannaford 2002; the delayed two-port of Ryu, Artigas and Preusche 2010). The port exchanges
    power ``p = a·b`` with its termination, positive into the channel; the observer sums what
    went in (``e_in``, stamped on every sample so the other end knows it) and what came out
    (``e_out``). The controller lets no more come out than the other end reports having put in
    (``budget``): it scales ``b`` (the variable the channel imposes here) down to what is left,
    the variable resistor's effect. Returns ``b``, scaled if needed."""
    power = a * b
    if power >= 0.0:
        e_in[i, c] += power * dt
        return b
    want = -power * dt
    room = max(budget - e_out[i, c], 0.0)
    if want > room:
        b = b * room / want
        scaled[i, c] += 1
        want = room
    e_out[i, c] += want
    return b


@_jit
def _passivity(
    v: float,
    budget: float,
    delivered: NDArray[np.float64],
    level: NDArray[np.float64],
    seen: NDArray[np.float64],
    i: int,
    c: int,
    cap: float,
    dt: float,
) -> tuple[float, bool]:  # pragma: no cover - compiled
    """The passivity layer on a delivered wave: the bounded tank when ``cap > 0``, else the
    budget guard (the receiver never delivers more than the sender sent: Ryu and Hannaford's
    passivity observer and controller, in wave form)."""
    if cap > 0.0:
        return _tank(v, budget, level, seen, i, c, cap, dt)
    return _guard(v, budget, delivered, i, c, dt)


@_jit
def servo_plant_row(
    sp: NDArray[np.float64],
    integ: NDArray[np.float64],
    speed: NDArray[np.float64],
    steer: NDArray[np.float64],
    i: int,
    x0: float,
    x1: float,
    p: NDArray[np.float64],
    integrating: bool,
    dt: float,
) -> None:  # pragma: no cover - compiled
    """Servo then plant of vehicle ``i`` over ``dt`` (explicit Euler, :mod:`teleop_core.vehicle`):
    the setpoints ``sp[i]`` [m/s, normalized steering], the servo's integrals, speed and
    steering angle in place."""
    _servo_row(sp, integ, i, x0, x1, p, integrating, dt)
    plant_row(speed, steer, i, sp[i, 0], sp[i, 1] * p[i, MAX_STEER], p, dt)


@_jit
def plant_row(
    speed: NDArray[np.float64],
    steer: NDArray[np.float64],
    i: int,
    speed_setpoint: float,
    steer_setpoint_rad: float,
    p: NDArray[np.float64],
    dt: float,
) -> None:  # pragma: no cover - compiled
    """The car alone over ``dt`` (explicit Euler): first-order speed loop
    ``dv/dt = (s - v)/T_v`` and steering actuator ``dδ/dt = (δ* - δ)/T_δ``, vehicle ``i``'s
    speed (m/s) and steering angle (rad) in place."""
    v, d = speed[i], steer[i]
    speed[i] = v + dt / p[i, T_V] * (speed_setpoint - v)
    steer[i] = d + dt / p[i, T_STEER] * (steer_setpoint_rad - d)


@_jit
def _pi_out(
    integ: float, x: float, kp: float, ki: float, lim: float, dt: float
) -> tuple[float, float]:  # pragma: no cover - compiled
    """``s = sat(k_p x + k_i ∫x dt)`` with conditional integration: no integration while the
    output is saturated and ``x`` pushes it further (MATH.md: positive real for
    ``k_p >= k_i T``, and passive through the saturation with this anti-windup). Returns the
    output and the new integral."""
    u = kp * x + integ
    if not ((u >= lim and x > 0) or (u <= -lim and x < 0)):
        integ += ki * x * dt
    s: float = min(max(kp * x + integ, -lim), lim)
    return s, integ


@_jit
def _speed_servo(
    integ: float,
    before: float,
    x: float,
    p: NDArray[np.float64],
    i: int,
    integrating: bool,
    dt: float,
) -> tuple[float, float]:  # pragma: no cover - compiled
    """The speed servo of vehicle ``i`` for command ``x``, from its integral and the setpoint it
    applied last step (``before``), without changing any state: the PI (or ``s = v_max x``)
    clamped to ``±v_max``, then rate-limited to ``±ACCEL dt`` with the PI's integral set back to
    what was applied. Returns the setpoint and the new integral."""
    vmax = p[i, V_MAX]
    if integrating:
        s, integ = _pi_out(integ, x, p[i, K_P], p[i, K_I], vmax, dt)
    else:
        s = min(max(vmax * x, -vmax), vmax)
    step = p[i, ACCEL] * dt
    limited = min(max(s, before - step), before + step)
    if limited != s:
        s = limited
        if integrating:
            integ = limited - p[i, K_P] * x
    return s, integ


@_jit
def _servo_row(
    sp: NDArray[np.float64],
    integ: NDArray[np.float64],
    i: int,
    x0: float,
    x1: float,
    p: NDArray[np.float64],
    integrating: bool,
    dt: float,
) -> None:  # pragma: no cover - compiled
    """The servo of vehicle ``i``: the PI (matched wave modes, where eq. 8's port drives
    ``x_r -> 0`` at rest) or the proportional setpoint ``s = v_max x_r`` (raw and the
    reflecting encoder, DC-transparent by themselves), clamped to ``±v_max`` and ``±1``; the
    speed setpoint then rate-limited to ``±ACCEL dt`` per step (the PI's integral set back to
    what was applied, so it does not wind up against the limit)."""
    sp[i, 0], integ[i, 0] = _speed_servo(integ[i, 0], sp[i, 0], x0, p, i, integrating, dt)
    if integrating:
        sp[i, 1], integ[i, 1] = _pi_out(integ[i, 1], x1, p[i, K_P_S], p[i, K_S], 1.0, dt)
    else:
        sp[i, 1] = min(max(x1, -1.0), 1.0)


@_jit
def _slowest_step(lag_s: float, dt: float) -> float:
    """The smallest fraction of the way to its input that a first-order lag of time constant at
    most ``lag_s`` covers in one step: ``1 - exp(-dt/lag)``, the exact step of the slowest lag
    (an explicit Euler step, ``dt/T``, and the exact step of any faster lag cover more)."""
    a: float = -math.expm1(-dt / lag_s)
    return a


@_jit
def _speed_supply(
    x: float,
    y: float,
    integ: float,
    before: float,
    p: NDArray[np.float64],
    i: int,
    integrating: bool,
    dt: float,
) -> float:  # pragma: no cover - compiled
    """The least energy into the speed termination over the coming period for command ``x``,
    ``x (y_n + y_{n+1}) dt / 2``, over every first-order lag up to the configured ``T_v``:
    the next speed is ``y + a (s - y)`` with ``a`` in ``[1 - exp(-dt/T_v), 1]``
    (:func:`_slowest_step`: an explicit Euler step ``dt/T`` or the exact step of any lag
    ``T <= T_v``), and the supply is linear in ``a``, so its least value is at one end."""
    s, _ = _speed_servo(integ, before, x, p, i, integrating, dt)
    a = _slowest_step(p[i, T_V], dt)
    slow = y + a * (s - y)
    least: float = min(x * (y + slow), x * (y + s)) * 0.5 * dt
    return least


@_jit
def _steer_supply(
    x: float,
    w: float,
    integ: float,
    p: NDArray[np.float64],
    i: int,
    integrating: bool,
    v_a: float,
    v_b: float,
    d_lo: float,
    d_hi: float,
    dt: float,
) -> float:  # pragma: no cover - compiled
    """The least energy into the steering termination over the coming period for command ``x``,
    ``x (ω_n + ω_{n+1}) dt / 2`` with the yaw rate ``ω = v tan(δ) / L``: the next steering
    angle lies between the slowest actuator lag's step and the servo's target (from each
    end of ``[d_lo, d_hi]``, the angle now as far as it is known), the next speed between
    ``v_a`` and ``v_b`` (the speed channel's own bounds); the supply is bilinear in speed and
    ``tan δ``, so its least value is at a corner."""
    if integrating:
        sigma, _ = _pi_out(integ, x, p[i, K_P_S], p[i, K_S], 1.0, dt)
    else:
        sigma = min(max(x, -1.0), 1.0)
    target = sigma * p[i, MAX_STEER]
    a = _slowest_step(p[i, T_STEER], dt)
    e1 = d_lo + a * (target - d_lo)
    e2 = d_hi + a * (target - d_hi)
    t_lo = math.tan(min(min(e1, e2), target))
    t_hi = math.tan(max(max(e1, e2), target))
    k = 0.5 * dt * x
    length = p[i, WHEELBASE]
    least: float = min(
        min(k * (w + v_a * t_lo / length), k * (w + v_a * t_hi / length)),
        min(k * (w + v_b * t_lo / length), k * (w + v_b * t_hi / length)),
    )
    return least


@_jit
def _supply(
    c: int,
    x: float,
    y: float,
    integ: float,
    before: float,
    p: NDArray[np.float64],
    i: int,
    integrating: bool,
    v_a: float,
    v_b: float,
    d_lo: float,
    d_hi: float,
    dt: float,
) -> float:  # pragma: no cover - compiled
    """:func:`_speed_supply` (channel 0) or :func:`_steer_supply` (channel 1)."""
    if c == 0:
        return _speed_supply(x, y, integ, before, p, i, integrating, dt)
    return _steer_supply(x, y, integ, p, i, integrating, v_a, v_b, d_lo, d_hi, dt)


@_jit
def _termination_pc(
    energy: float, least: float, x0: float, y: float, g: float, dt: float
) -> tuple[float, float]:  # pragma: no cover - compiled
    """Passivity controller of one channel of the vehicle termination, after Ryu and Hannaford.

    ``energy`` is ``∫ x_r y_r`` observed so far (complete up to this step); ``x0`` the command
    the port gives for the measured response ``y``, which the servo acts on in any case;
    ``least`` the least supply of the coming period for it (:func:`_supply`); ``g >= 0`` how the
    port's command falls with the response it is shown (``1/(2b)`` matched, ``1/b`` reflecting,
    0 for a command that does not depend on it). If ``energy + least < 0`` the port is shown
    ``y' = y + α x_r`` instead, a damper ``α >= 0`` in parallel with the car, whose energy
    ``α x_r² dt`` is the termination's too, and its command becomes ``x_r = β x0`` with
    ``β = 1/(1 + α g)``. The car still follows ``x0``, so the period's supply is ``β least``
    (its least value scales with the command the port delivers) and the balance after it is
    ``energy + β least + β (1 - β) D``, ``D = x0² dt / g``: concave in ``β``, ``energy >= 0`` at
    ``β = 0`` (no command, the wave reflected whole) and below zero at ``β = 1``, so the largest
    ``β`` that keeps it is the positive root. With ``g = 0`` the command is unchanged and
    ``α = -(energy + least) / (x0² dt)``. Returns the command and the response shown (``(x0, y)``:
    unchanged; also for no command, which puts no power in, whatever rounding left in
    ``energy``)."""
    if energy + least >= 0.0 or x0 == 0.0 or x0 * x0 * dt == 0.0:
        # (a command whose square underflows, as a car left at rest decays towards zero over
        # minutes, puts no power in that a double could hold)
        return x0, y
    if g <= 0.0:
        return x0, y - (energy + least) / (x0 * dt)
    d = x0 * x0 * dt / g
    k = least + d
    beta = (k + math.sqrt(k * k + 4.0 * d * max(energy, 0.0))) / (2.0 * d)
    beta = min(max(beta, 0.0), 1.0)
    return beta * x0, y + (1.0 - beta) * x0 / g


# ------------------------------------------------------------------------------------------
# the operator end


class OperatorParams(NamedTuple):
    """Per-element parameters of the operator end (``B`` elements)."""

    b: Array
    """Wave impedance ``(B, 2)``."""
    matched: BoolArray
    """``(B,)`` matched (eq. 8) or reflecting (eq. 3/4) encoder."""
    wave: BoolArray
    """``(B,)`` wave modes (else raw power variables cross the channel)."""
    smith: BoolArray
    """``(B,)`` Smith predictor on."""
    guard: BoolArray
    """``(B,)`` the passivity layer on the delivered wave (budget guard or tank)."""
    tank_cap: Array
    """``(B, 2)`` the energy tank's capacity per channel (0: the budget guard instead); the
    tank starts full."""
    model: Array
    """``(B, 7)`` the Smith model's vehicle rows (:func:`vehicle_rows`)."""
    model_integrating: BoolArray
    """``(B,)`` the model's servo integrates (matched wave modes)."""
    filter_alpha: Array
    """``(B,)`` the received wave's low-pass gain per step, ``dt / (dt + 1/(2π f_c))`` (mode
    wave+filter; 0: no filter)."""
    tdpa: BoolArray
    """``(B,)`` raw mode's passivity observer and controller (mode raw+tdpa)."""
    pedal: Array
    """``(B, 2)`` the device command's scale into ``x_o``: ``v_max / b`` on the speed channel
    of the matched wave modes, so that full pedal means ``v_max`` whatever ``b`` is (MATH.md,
    "b and the pedal's speed gain", :func:`pedal_scale`); 1 elsewhere and with the paper's
    coupling ``x_o = p``."""


class OperatorState(NamedTuple):
    """The operator end's state; :func:`operator_state` allocates it."""

    hist: Array
    """``(B, H, 2)`` the Smith model's outgoing wave, a ring indexed by model step."""
    m_sp: Array
    """``(B, 2)`` model servo setpoints."""
    m_int: Array
    """``(B, 2)`` the model servo's integrals."""
    m_speed: Array
    m_steer: Array
    last_u: Array
    """``(B, 2)`` the previous outgoing wave (the reflecting model port's input)."""
    step: IntArray
    settled: IntArray
    """Model step of the last settle (older history is the rest value)."""
    current: Array
    """``(B, 2)`` the model's wave now."""
    rest: Array
    """``(B, 2)`` the model's wave at the last settle."""
    delivered: Array
    """``(B, 2)`` energy guard: wave energy delivered so far."""
    tank: Array
    """``(B, 2)`` energy tank level."""
    tank_seen: Array
    """``(B, 2)`` the sender's sent energy the tank has counted."""
    scaled: IntArray
    """``(B, 2)`` times the guard scaled the wave down."""
    sent: Array
    """``(B, 2)`` ``Σ u_o²/2 dt``: stamped on every sample as the receiver's budget."""
    in_channel: Array
    """``(B, 2)`` energy into the channel at this end, as the channel sees it."""
    in_terminal: Array
    """``(B, 2)`` the same as the port sees it (after Smith and guard)."""
    dissipation: Array
    """``(B, 2)`` energy the operator port dissipated."""
    filtered: Array
    """``(B, 2)`` the low-pass filtered received wave (mode wave+filter)."""


class OperatorOut(NamedTuple):
    x_o: Array
    """The command into the port: the device's, scaled (``OperatorParams.pedal``)."""
    y_o: Array
    u_o: Array
    v_o: Array
    energy: Array
    """Sent energy to stamp on this sample."""
    yhat: Array
    """The Smith model's response before this step (speed, yaw rate), zeros without Smith."""


def filter_gain(mode_filters: ArrayLike, cutoff_hz: ArrayLike, dt: float) -> Array:
    """``(B,)`` :attr:`OperatorParams.filter_alpha`: the first-order low-pass's gain per step
    of ``dt`` for cutoff ``cutoff_hz``, where ``mode_filters``; 0 elsewhere."""
    tau = 1.0 / (2.0 * np.pi * np.asarray(cutoff_hz, dtype=np.float64))
    alpha: Array = np.where(np.asarray(mode_filters, bool), dt / (dt + tau), 0.0)
    return alpha


def pedal_scale(
    b: ArrayLike, v_max: ArrayLike, wave: ArrayLike, matched: ArrayLike, coupled: ArrayLike
) -> Array:
    """``(B, 2)`` :attr:`OperatorParams.pedal`: ``v_max / b`` on the speed channel where the
    matched port's DC gain ``y = b x_o`` would otherwise make ``b`` the pedal's speed gain
    (wave modes, matched encoder, not ``coupled``); 1 elsewhere (raw mode drives
    ``s = v_max x_r`` itself; the reflecting encoder is DC-transparent)."""
    b = np.asarray(b, dtype=np.float64)
    scale = np.ones_like(b)
    on = np.asarray(wave, bool) & np.asarray(matched, bool) & ~np.asarray(coupled, bool)
    scale[:, 0] = np.where(on, np.asarray(v_max, dtype=np.float64) / b[:, 0], 1.0)
    return scale


def predictor_range(
    b: ArrayLike, v_max: ArrayLike, wave: ArrayLike, matched: ArrayLike, coupled: ArrayLike
) -> Array:
    """``(B, 2)`` :attr:`VehicleLawParams.scale`: the full command in wave units, that is the
    full pedal through :func:`pedal_scale` (``v_max / b`` on the speed channel of the matched
    wave modes) and the port's encoding. The vehicle-side predictors clamp their prediction to
    it, the minimum-jerk fit bounds a movement's end point by it and measures rest against it:
    a range of one command unit instead would cap the car at ``b`` m/s wherever ``b < v_max``."""
    pedal = pedal_scale(b, v_max, wave, matched, coupled)
    return wave_from_command(pedal, b, np.asarray(matched, dtype=bool)[:, None])


def operator_state(batch: int, history_steps: int, tank_full: float = 0.0) -> OperatorState:
    """A zero state; ``history_steps`` sizes the Smith history (the longest round trip / dt);
    the energy tank starts at ``tank_full``."""
    z2 = np.zeros((batch, 2))
    i2 = np.zeros((batch, 2), dtype=np.int64)
    i1 = np.zeros(batch, dtype=np.int64)
    return OperatorState(
        hist=np.zeros((batch, history_steps + 2, 2)),
        m_sp=z2.copy(),
        m_int=z2.copy(),
        m_speed=np.zeros(batch),
        m_steer=np.zeros(batch),
        last_u=z2.copy(),
        step=i1.copy(),
        settled=i1.copy(),
        current=z2.copy(),
        rest=z2.copy(),
        delivered=z2.copy(),
        tank=np.full((batch, 2), tank_full),
        tank_seen=z2.copy(),
        scaled=i2.copy(),
        sent=z2.copy(),
        in_channel=z2.copy(),
        in_terminal=z2.copy(),
        dissipation=z2.copy(),
        filtered=z2.copy(),
    )


def operator_out(batch: int) -> OperatorOut:
    return OperatorOut(*(np.zeros((batch, 2)) for _ in range(6)))


@_jit
def _model_wave(st: OperatorState, p: OperatorParams, i: int) -> None:  # pragma: no cover
    """``current[i]``: the wave ``u_r`` the model's vehicle port sends now."""
    m = p.model
    y0 = st.m_speed[i]
    y1 = _yaw_rate(st.m_speed[i], st.m_steer[i], m[i, WHEELBASE])
    _, u0 = remote_port(st.last_u[i, 0], y0, p.b[i, 0], p.matched[i])
    _, u1 = remote_port(st.last_u[i, 1], y1, p.b[i, 1], p.matched[i])
    st.current[i, 0] = u0
    st.current[i, 1] = u1


@_jit
def smith_settle(st: OperatorState, p: OperatorParams, y: Array) -> None:  # pragma: no cover
    """Put every element's model at rest at the measured response ``y`` ``(B, 2)`` [speed,
    yaw rate], with a history that has always been so: switching the predictor on while the car
    moves then changes nothing until the command does (bumpless)."""
    m = p.model
    for i in range(st.m_speed.shape[0]):
        speed = y[i, 0]
        steer = 0.0
        if abs(speed) > 1e-6:
            steer = math.atan(y[i, 1] * m[i, WHEELBASE] / speed)
        steer = min(max(steer, -m[i, MAX_STEER]), m[i, MAX_STEER])
        st.m_sp[i, 0] = speed
        st.m_sp[i, 1] = steer / m[i, MAX_STEER]
        st.m_int[i, 0] = speed  # at rest x_r = 0: the setpoint is all integral
        st.m_int[i, 1] = steer / m[i, MAX_STEER]
        st.m_speed[i] = speed
        st.m_steer[i] = steer
        st.last_u[i, 0] = 0.0
        st.last_u[i, 1] = 0.0
        _model_wave(st, p, i)
        for k in range(st.hist.shape[1]):
            st.hist[i, k, 0] = st.current[i, 0]
            st.hist[i, k, 1] = st.current[i, 1]
        st.rest[i, 0] = st.current[i, 0]
        st.rest[i, 1] = st.current[i, 1]
        st.settled[i] = st.step[i]


@_jit
def _smith_delayed(
    st: OperatorState, i: int, age_s: float, dt: float
) -> tuple[float, float]:  # pragma: no cover - compiled
    """``yhat(t - age)``, linearly interpolated between model steps; unknown ages (NaN: nothing
    received yet) and ages before the last settle give the rest value."""
    steps = age_s / dt
    if not (steps <= st.step[i] - st.settled[i]) or not (steps > -np.inf):
        return st.rest[i, 0], st.rest[i, 1]
    size = st.hist.shape[1]
    steps = min(max(steps, 0.0), float(min(st.step[i], size - 1)))
    lo = int(steps)
    frac = steps - lo
    i0 = (st.step[i] - lo) % size
    i1 = (i0 - 1) % size
    h = st.hist
    return (
        (1.0 - frac) * h[i, i0, 0] + frac * h[i, i1, 0],
        (1.0 - frac) * h[i, i0, 1] + frac * h[i, i1, 1],
    )


@_jit
def _smith_advance(
    st: OperatorState, p: OperatorParams, i: int, u0: float, u1: float, dt: float
) -> None:  # pragma: no cover - compiled
    """Feed the outgoing wave to the model and move it one step."""
    m = p.model
    y0 = st.m_speed[i]
    y1 = _yaw_rate(st.m_speed[i], st.m_steer[i], m[i, WHEELBASE])
    x0, _ = remote_port(u0, y0, p.b[i, 0], p.matched[i])
    x1, _ = remote_port(u1, y1, p.b[i, 1], p.matched[i])
    servo_plant_row(
        st.m_sp, st.m_int, st.m_speed, st.m_steer, i, x0, x1, m, p.model_integrating[i], dt
    )
    st.last_u[i, 0] = u0
    st.last_u[i, 1] = u1
    st.step[i] += 1
    _model_wave(st, p, i)
    k = st.step[i] % st.hist.shape[1]
    st.hist[i, k, 0] = st.current[i, 0]
    st.hist[i, k, 1] = st.current[i, 1]


@_jit
def operator_step(
    st: OperatorState,
    p: OperatorParams,
    x_o: Array,
    u_recv: Array,
    budget: Array,
    rtt_s: Array,
    advance: IntArray,
    dt: float,
    out: OperatorOut,
) -> None:  # pragma: no cover - compiled
    """One operator tick for every element.

    Args:
        x_o: ``(B, 2)`` the operator's command (normalized).
        u_recv: ``(B, 2)`` the newest vehicle wave ``u_r`` received (raw: ``y_r``), zeros
            before the first.
        budget: ``(B, 2)`` the vehicle's sent energy stamped on that sample (0 before it).
        rtt_s: ``(B,)`` measured round trip of that sample, s (NaN when unknown).
        advance: ``(B,)`` Smith model steps to take after this tick (1; more to catch up after
            the loop ran late).
        dt: loop period, s.
        out: written with ``y_o, u_o, v_o``, the sent energy and the model's response.
    """
    operator_steps(st, p, x_o, u_recv, budget, rtt_s, advance, dt, out, 0, x_o.shape[0])


@_jit
def operator_steps(
    st: OperatorState,
    p: OperatorParams,
    x_o: Array,
    u_recv: Array,
    budget: Array,
    rtt_s: Array,
    advance: IntArray,
    dt: float,
    out: OperatorOut,
    lo: int,
    hi: int,
) -> None:  # pragma: no cover - compiled
    """:func:`operator_step` for elements ``lo .. hi-1`` (the simulator steps its cases in
    cache-sized groups)."""
    for i in range(lo, hi):
        smith = p.smith[i]
        wave = p.wave[i]
        for c in range(2):
            out.yhat[i, c] = 0.0
        if smith:
            out.yhat[i, 0] = st.m_speed[i]
            out.yhat[i, 1] = _yaw_rate(st.m_speed[i], st.m_steer[i], p.model[i, WHEELBASE])
            d0, d1 = _smith_delayed(st, i, rtt_s[i], dt)
        for c in range(2):
            x = x_o[i, c] * p.pedal[i, c]
            v = u_recv[i, c]
            a = p.filter_alpha[i]
            if a > 0.0:  # |H| <= 1: the filtered wave never carries more energy than arrived
                st.filtered[i, c] += a * (v - st.filtered[i, c])
                v = st.filtered[i, c]
            if smith:
                v = v + st.current[i, c] - (d0 if c == 0 else d1)
            if wave:
                if p.guard[i]:
                    v, scaled = _passivity(
                        v, budget[i, c], st.delivered, st.tank, st.tank_seen, i, c,
                        p.tank_cap[i, c], dt,
                    )  # fmt: skip
                    if scaled:
                        st.scaled[i, c] += 1
                y, u = operator_port(x, v, p.b[i, c], p.matched[i])
            else:
                y, u = u_recv[i, c], x
                if p.tdpa[i]:
                    y = _tdpa_out(x, y, budget[i, c], st.sent, st.delivered, st.scaled, i, c, dt)
            out.y_o[i, c] = y
            out.u_o[i, c] = u
            out.v_o[i, c] = v
            if not p.tdpa[i]:  # with the observer, sent counts its energy into the channel
                st.sent[i, c] += 0.5 * u * u * dt
            out.energy[i, c] = st.sent[i, c]
            power = x * y
            out.x_o[i, c] = x
            if wave:
                st.in_terminal[i, c] += 0.5 * (u * u - v * v) * dt
                st.in_channel[i, c] += 0.5 * (u * u - u_recv[i, c] * u_recv[i, c]) * dt
                st.dissipation[i, c] += (power - 0.5 * (u * u - v * v)) * dt
            else:
                st.in_terminal[i, c] += power * dt
                st.in_channel[i, c] += power * dt
        if smith:
            for _ in range(advance[i]):
                _smith_advance(st, p, i, out.u_o[i, 0], out.u_o[i, 1], dt)


# ------------------------------------------------------------------------------------------
# the vehicle end


class VehicleLawParams(NamedTuple):
    """Per-element parameters of the vehicle end (``B`` elements)."""

    b: Array
    """Wave impedance ``(B, 2)``."""
    matched: BoolArray
    wave: BoolArray
    guard: BoolArray
    """``(B,)`` the passivity layer on the delivered wave (budget guard or tank)."""
    tank_cap: Array
    """``(B, 2)`` the energy tank's capacity per channel (0: the budget guard instead)."""
    filter_alpha: Array
    """``(B,)`` the received wave's low-pass gain per step (mode wave+filter; 0: none)."""
    tdpa: BoolArray
    """``(B,)`` raw mode's passivity observer and controller (mode raw+tdpa)."""
    predictor: IntArray
    """``(B, 2)`` per channel :data:`PRED_NONE` (hold the received sample), :data:`PRED_ZOH`,
    :data:`PRED_LINEAR` or :data:`PRED_MJ`."""
    horizon_cap_s: Array
    """``(B,)`` the predictor's longest horizon, s."""
    scale: Array
    """``(B, 2)`` the predicted wave's range: the full command in wave units
    (:func:`predictor_range`)."""
    servo: Array
    """``(B, 7)`` the vehicle's servo rows (:func:`vehicle_rows`)."""
    integrating: BoolArray
    """``(B,)`` the servo integrates (matched wave modes)."""


class VehicleLawState(NamedTuple):
    """The vehicle end's state; :func:`vehicle_state` allocates it."""

    latest_t: Array
    """``(B,)`` sender stamp of the newest sample, s (-inf before the first)."""
    latest_x: Array
    rec_t: Array
    """``(B, W)`` recorded stamps (a ring), -inf where empty."""
    rec_x: Array
    """``(B, W, 2)`` recorded values."""
    n_rec: IntArray
    next_record: Array
    origin_t: Array
    """``(B, 2)`` minimum-jerk: start of the current movement (last rest), s."""
    origin_x: Array
    quiet: IntArray
    fit_a: Array
    fit_t0: Array
    fit_d: Array
    moving: BoolArray
    delivered: Array
    """``(B, 2)`` energy guard: wave energy delivered so far."""
    tank: Array
    """``(B, 2)`` energy tank level."""
    tank_seen: Array
    """``(B, 2)`` the sender's sent energy the tank has counted."""
    scaled: IntArray
    sent: Array
    """``(B, 2)`` ``Σ u_r²/2 dt`` (waves; raw: of ``y_r``)."""
    received: Array
    """``(B, 2)`` ``Σ v²/2 dt`` of the held received wave, before prediction (waves)."""
    delivered_total: Array
    """``(B, 2)`` ``Σ v_r²/2 dt`` into the port (waves)."""
    raw_power: Array
    """``(B, 2)`` ``Σ x_r y_r dt`` (raw mode's energy out of the channel)."""
    dissipation: Array
    """``(B, 2)`` energy the vehicle port dissipated (waves)."""
    setpoint: Array
    """``(B, 2)`` servo setpoints: speed m/s, steering normalized."""
    integral: Array
    """``(B, 2)`` the servo's integrals (PI servo), m/s and normalized."""
    termination: Array
    """``(B, 2)`` ``∫ x_r y_r dt``: energy into the vehicle termination (servo and car), each
    command held over its period and the response's integral over it the trapezoid of the
    measurements at its ends (a tick late: the next measurement closes the period)."""
    prev_x: Array
    prev_y: Array
    command: Array
    """``(B, 2)`` the port's command the servo acts on (``x_r`` before the passivity
    controller scaled what the port delivers)."""
    damped: IntArray
    """``(B, 2)`` steps in which the termination's passivity controller damped the port."""
    filtered: Array
    """``(B, 2)`` the low-pass filtered received wave (mode wave+filter)."""
    fit_scratch: Array
    """``(B, FIT_SCRATCH)`` the minimum-jerk fit's working rows (its samples and candidates),
    allocated once so that the compiled law allocates nothing (numba's runtime is off: no
    reference counts on every array access); meaningless between fits."""
    fits: IntArray
    """``(B,)`` minimum-jerk fits made so far (a channel's fit counts one): the live loop reads
    it to tell the ticks that fitted from the others (their time, docs/performance.md)."""


class VehicleOut(NamedTuple):
    x_r: Array
    u_r: Array
    v_r: Array
    """The wave delivered to the port (after the guard)."""
    v_pred: Array
    """The predictor's output (before the guard; the held sample without a predictor)."""
    energy: Array
    """Sent energy to stamp on this sample."""


def vehicle_state(batch: int, tank_full: float = 0.0) -> VehicleLawState:
    """A zero state (nothing received yet); the energy tank starts at ``tank_full``."""
    z2 = np.zeros((batch, 2))
    return VehicleLawState(
        latest_t=np.full(batch, -np.inf),
        latest_x=z2.copy(),
        rec_t=np.full((batch, WINDOW), -np.inf),
        rec_x=np.zeros((batch, WINDOW, 2)),
        n_rec=np.zeros(batch, dtype=np.int64),
        next_record=np.full(batch, -np.inf),
        origin_t=np.full((batch, 2), -np.inf),
        origin_x=z2.copy(),
        quiet=np.zeros((batch, 2), dtype=np.int64),
        fit_a=z2.copy(),
        fit_t0=z2.copy(),
        fit_d=np.ones((batch, 2)),
        moving=np.zeros((batch, 2), dtype=bool),
        delivered=z2.copy(),
        tank=np.full((batch, 2), tank_full),
        tank_seen=z2.copy(),
        scaled=np.zeros((batch, 2), dtype=np.int64),
        sent=z2.copy(),
        received=z2.copy(),
        delivered_total=z2.copy(),
        raw_power=z2.copy(),
        dissipation=z2.copy(),
        setpoint=z2.copy(),
        integral=z2.copy(),
        termination=z2.copy(),
        prev_x=z2.copy(),
        prev_y=z2.copy(),
        command=z2.copy(),
        damped=np.zeros((batch, 2), dtype=np.int64),
        filtered=z2.copy(),
        fit_scratch=np.zeros((batch, FIT_SCRATCH)),
        fits=np.zeros(batch, dtype=np.int64),
    )


def vehicle_out(batch: int) -> VehicleOut:
    return VehicleOut(*(np.zeros((batch, 2)) for _ in range(5)))


def refill(target: tuple[Any, ...], source: tuple[Any, ...]) -> None:
    """Copy each array of ``source`` into the same field of ``target``, in place: a law state
    or output started afresh while the loop's compiled step stays bound to its arrays."""
    for current, fresh in zip(target, source, strict=True):
        current[...] = fresh


def reset_predictor(st: VehicleLawState, i: int) -> None:
    """Forget element ``i``'s received history (a new session, a new predictor setup)."""
    st.latest_t[i] = -np.inf
    st.latest_x[i] = 0.0
    st.rec_t[i] = -np.inf
    st.rec_x[i] = 0.0
    st.n_rec[i] = 0
    st.next_record[i] = -np.inf
    st.origin_t[i] = -np.inf
    st.origin_x[i] = 0.0
    st.quiet[i] = 0
    st.fit_a[i] = 0.0
    st.fit_t0[i] = 0.0
    st.fit_d[i] = 1.0
    st.moving[i] = False


def reset_receiver(st: VehicleLawState, i: int) -> None:
    """Forget everything element ``i`` kept of the waves it received: the predictor's history
    and the wave filter's state (wave+filter), which then starts empty, as at the start (a new
    owner, an arm). Emptying the filter only drops energy it held."""
    reset_predictor(st, i)
    st.filtered[i] = 0.0


def resize_tank(level: Array, old_cap: Array, new_cap: Array) -> None:
    """A new tank capacity (the configured delay changed): a larger tank gets the difference
    (the allowance for the longer round trip, added to the documented initial energy), a
    smaller one keeps what fits."""
    level += np.maximum(new_cap - old_cap, 0.0)
    np.minimum(level, new_cap, out=level)


def reset_guard(st: VehicleLawState, i: int, tank_full: Array | float = 0.0) -> None:
    """Start element ``i``'s passivity layer afresh (a new session, the layer switched on)."""
    st.delivered[i] = 0.0
    st.tank[i] = tank_full
    st.tank_seen[i] = 0.0


_profile = _jit(profile)
"""The minimum-jerk profile ``s(γ)`` (:func:`teleop_core.predictors.profile`), compiled."""


@_jit
def _mj_book(st: VehicleLawState, p: VehicleLawParams, i: int) -> None:  # pragma: no cover
    """Rest bookkeeping after element ``i`` recorded a sample, then the fit of the channels that
    move enough."""
    slot = (st.n_rec[i] - 1) % WINDOW
    prev = (st.n_rec[i] - 2) % WINDOW
    t_new = st.rec_t[i, slot]
    for c in range(2):
        if p.predictor[i, c] != PRED_MJ:
            continue
        x_new = st.rec_x[i, slot, c]
        x_prev = st.rec_x[i, prev, c] if st.n_rec[i] >= 2 else x_new
        tol = REST_TOL * p.scale[i, c]
        if abs(x_new - x_prev) <= tol:
            st.quiet[i, c] += 1
        else:
            st.quiet[i, c] = 0
        first = not math.isfinite(st.origin_t[i, c])
        at_rest = st.quiet[i, c] * RECORD_PERIOD_S >= REST_S - 1e-12 or first
        if at_rest:
            st.origin_t[i, c] = t_new
            st.origin_x[i, c] = x_new
        t1 = st.origin_t[i, c]
        n_in = 0
        for k in range(WINDOW):
            if st.rec_t[i, k] > t1:
                n_in += 1
        amplitude = abs(st.latest_x[i, c] - st.origin_x[i, c])
        moving = (not at_rest) and n_in >= MIN_SAMPLES and amplitude > tol
        st.moving[i, c] = moving
        if moving:
            _mj_fit(st, p, i, c)


@_jit
def _mj_grid(
    tt: Array,
    d: Array,
    m: int,
    dd: float,
    x1: float,
    t0: Array,
    dur: Array,
    bound: float,
    ss: Array,
    sd: Array,
    rate: Array,
) -> tuple[int, float, float]:  # pragma: no cover - compiled
    """Least squares of ``d ≈ A s((t - t0)/D)`` for every candidate ``(t0[j], dur[j])``:
    the amplitude in closed form; an end point ``x1 + A`` outside the range disqualifies a
    candidate. Returns the best candidate's index (the first of equals), amplitude and residual
    (infinite when none qualifies); ``ss, sd, rate`` are scratch rows at least as long as
    ``t0``. The samples are the outer loop, so the candidates' sums are independent (and
    vectorize); each sum still adds its terms in sample order."""
    J = t0.shape[0]
    for j in range(J):
        ss[j] = 0.0
        sd[j] = 0.0
        rate[j] = 1.0 / dur[j]  # a multiplication in the inner loop is several times a division
    for k in range(m):
        t = tt[k]
        dk = d[k]
        for j in range(J):
            g = min(max((t - t0[j]) * rate[j], 0.0), 1.0)
            sv = _profile(g)
            ss[j] += sv * sv
            sd[j] += sv * dk
    best, best_a, best_r = 0, 0.0, np.inf
    for j in range(J):
        a = sd[j] / max(ss[j], 1e-300)
        r = dd - a * sd[j] if ss[j] > 0 and abs(x1 + a) <= bound else np.inf
        if j == 0 or r < best_r:
            best, best_a, best_r = j, a, r
    return best, best_a, best_r


@_jit
def _mj_fit(st: VehicleLawState, p: VehicleLawParams, i: int, c: int) -> None:  # pragma: no cover
    """Least-squares fit of the movement since the last rest of channel ``c``: start and
    duration on a coarse grid, then local refinements around the best pair."""
    st.fits[i] += 1
    t1 = st.origin_t[i, c]
    x1 = st.origin_x[i, c]
    lo_t0 = t1 - MAX_LEAD_S
    row = st.fit_scratch[i]
    tt = row[:WINDOW]
    d = row[WINDOW : 2 * WINDOW]
    m = 0
    dd = 0.0
    for j in range(WINDOW):  # newest first
        k = (st.n_rec[i] - 1 - j) % WINDOW
        t = st.rec_t[i, k]
        if math.isfinite(t) and t > lo_t0:
            tt[m] = t
            d[m] = st.rec_x[i, k, c] - x1
            dd += d[m] * d[m]
            m += 1
    bound = p.scale[i, c] * (1 + 1e-9)
    J = _CANDIDATES
    R = _CANDIDATE_ROW
    c0 = 2 * WINDOW
    t0 = row[c0 : c0 + R]
    dur = row[c0 + R : c0 + 2 * R]
    ss = row[c0 + 2 * R : c0 + 3 * R]
    sd = row[c0 + 3 * R : c0 + 4 * R]
    rate = row[c0 + 4 * R : c0 + 5 * R]
    for jd in range(N_DURATIONS):
        for jl in range(N_LEADS):
            t0[jd * N_LEADS + jl] = t1 - _LEADS[jl]
            dur[jd * N_LEADS + jl] = _DURATIONS[jd]
    best, best_a, best_r = _mj_grid(tt, d, m, dd, x1, t0[:J], dur[:J], bound, ss, sd, rate)
    best_t0, best_d = t0[best], dur[best]
    lead_step = _LEAD_STEP
    log_ratio = _LOG_RATIO
    L = LOCAL * LOCAL
    for _ in range(REFINEMENTS):
        for j in range(L):
            t0[j] = min(max(best_t0 + _LOCAL[j % LOCAL] * lead_step, lo_t0), t1)
            dur[j] = min(
                max(best_d * math.exp(_LOCAL[j // LOCAL] * log_ratio), MIN_DURATION_S),
                MAX_DURATION_S,
            )
        best, best_a, best_r = _mj_grid(tt, d, m, dd, x1, t0[:L], dur[:L], bound, ss, sd, rate)
        best_t0, best_d = t0[best], dur[best]
        lead_step /= 2.5
        log_ratio /= 2.5
    ok = math.isfinite(best_r)
    st.fit_a[i, c] = best_a if ok else 0.0
    st.fit_t0[i, c] = best_t0 if ok else t1
    st.fit_d[i, c] = best_d if ok else 1.0
    st.moving[i, c] = ok


@_jit
def _observe(
    st: VehicleLawState, p: VehicleLawParams, i: int, stamp: float, v0: float, v1: float
) -> None:  # pragma: no cover - compiled
    """Take element ``i``'s newest received sample; record it (at most one per record period)
    and, for the minimum-jerk predictor, refit."""
    st.latest_t[i] = stamp
    st.latest_x[i, 0] = v0
    st.latest_x[i, 1] = v1
    if stamp >= st.next_record[i]:
        st.next_record[i] = stamp + RECORD_PERIOD_S * (1 - 1e-9)
        slot = st.n_rec[i] % WINDOW
        st.rec_t[i, slot] = stamp
        st.rec_x[i, slot, 0] = v0
        st.rec_x[i, slot, 1] = v1
        st.n_rec[i] += 1
        if p.predictor[i, 0] == PRED_MJ or p.predictor[i, 1] == PRED_MJ:
            _mj_book(st, p, i)


@_jit
def _predict(
    st: VehicleLawState, p: VehicleLawParams, i: int, now_s: float, c: int
) -> float:  # pragma: no cover - compiled
    """The predicted wave of channel ``c`` now."""
    kind = p.predictor[i, c]
    x: float = st.latest_x[i, c]
    if kind == PRED_ZOH:
        return x
    h = now_s - st.latest_t[i]
    h = min(max(h, 0.0), p.horizon_cap_s[i]) if math.isfinite(h) else 0.0
    scale: float = p.scale[i, c]
    if kind == PRED_LINEAR:
        i1 = (st.n_rec[i] - 1) % WINDOW
        i0 = (st.n_rec[i] - 2) % WINDOW
        ta, tb = st.rec_t[i, i0], st.rec_t[i, i1]
        slope = 0.0
        if st.n_rec[i] >= 2 and math.isfinite(ta) and tb > ta:
            slope = (st.rec_x[i, i1, c] - st.rec_x[i, i0, c]) / (tb - ta)
        return min(max(x + slope * h, -scale), scale)
    increment = 0.0
    if st.moving[i, c]:
        t_last = st.latest_t[i]
        g1 = min(max((t_last + h - st.fit_t0[i, c]) / st.fit_d[i, c], 0.0), 1.0)
        g0 = min(max((t_last - st.fit_t0[i, c]) / st.fit_d[i, c], 0.0), 1.0)
        increment = st.fit_a[i, c] * _profile(g1) - st.fit_a[i, c] * _profile(g0)
    return min(max(x + increment, -scale), scale)


@_jit
def _surely_kept(
    energy: float,
    c: int,
    x: float,
    y: float,
    speed_setpoint: float,
    p: NDArray[np.float64],
    i: int,
    y_r: Array,
    dt: float,
) -> bool:  # pragma: no cover - compiled
    """Whether channel ``c``'s balance stays ``>= 0`` over the coming period whatever the car
    does within its bounds alone: the next speed within ``max(|v|, |s|, v_max)`` (the servo's
    setpoint moves from ``s`` toward a value clamped to ``±v_max``, the speed toward it), the
    steering angle within ``±max_steer``. That floor is below the exact least supply
    (:func:`_supply`), so where it holds the controller would not act: the exact bound, a few
    times the work, is computed only where this fails (rarely: the balance is mostly far above
    one period's supply). The margin covers the rounding of the exact computation."""
    if x == 0.0:  # no command puts no power in: the controller leaves it alone
        return True
    vb = max(abs(y_r[i, 0]), abs(speed_setpoint), p[i, V_MAX])
    yb = vb if c == 0 else vb * math.tan(p[i, MAX_STEER]) / p[i, WHEELBASE]
    floor = -abs(x) * (abs(y) + yb) * 0.5 * dt
    kept: bool = energy + floor > 1e-12 * (1.0 + abs(energy))
    return kept


@_jit
def _steer_bounds(
    st: VehicleLawState, p: VehicleLawParams, i: int, x0: float, y_r: Array, dt: float
) -> tuple[float, float, float, float]:  # pragma: no cover - compiled
    """What the steering termination's controller needs of the rest of the car: the bounds of
    the next speed (the speed servo's next setpoint for the speed command ``x0`` already given,
    through every lag up to ``T_v``) and of the steering angle now, from the measured speed and
    yaw rate (``tan δ = ω L / v``; the whole range while the car stands, where the yaw rate
    says nothing of it)."""
    rows = p.servo
    v = y_r[i, 0]
    s, _ = _speed_servo(st.integral[i, 0], st.setpoint[i, 0], x0, rows, i, p.integrating[i], dt)
    v_a = v + _slowest_step(rows[i, T_V], dt) * (s - v)
    lim = rows[i, MAX_STEER]
    if v != 0.0:
        d = min(max(math.atan(y_r[i, 1] * rows[i, WHEELBASE] / v), -lim), lim)
        return v_a, s, d, d
    return v_a, s, -lim, lim


@_jit
def vehicle_step(
    st: VehicleLawState,
    p: VehicleLawParams,
    new: BoolArray,
    stamp_s: Array,
    v_recv: Array,
    budget: Array,
    y_r: Array,
    now_s: float,
    dt: float,
    out: VehicleOut,
) -> None:  # pragma: no cover - compiled
    """One vehicle tick for every element.

    Args:
        new: ``(B,)`` a newer operator sample was released this tick.
        stamp_s: ``(B,)`` its sender stamp on this clock, s.
        v_recv: ``(B, 2)`` the newest operator wave held (raw: ``x_o``), zeros before the first.
        budget: ``(B, 2)`` the operator's sent energy stamped on it (0 before it).
        y_r: ``(B, 2)`` the measurement [speed m/s, yaw rate rad/s].
        now_s: this tick's time, s (the predictors' horizon is ``now - stamp``).
        dt: loop period, s.
        out: written with ``x_r, u_r``, the predicted and the delivered wave and the sent
            energy; the servo
            setpoints in ``st.setpoint`` are advanced with ``x_r``.
    """
    vehicle_steps(st, p, new, stamp_s, v_recv, budget, y_r, now_s, dt, out, 0, v_recv.shape[0])


@_jit
def vehicle_steps(
    st: VehicleLawState,
    p: VehicleLawParams,
    new: BoolArray,
    stamp_s: Array,
    v_recv: Array,
    budget: Array,
    y_r: Array,
    now_s: float,
    dt: float,
    out: VehicleOut,
    lo: int,
    hi: int,
) -> None:  # pragma: no cover - compiled
    """:func:`vehicle_step` for elements ``lo .. hi-1`` (the simulator steps its cases in
    cache-sized groups)."""
    for i in range(lo, hi):
        wave = p.wave[i]
        predicting = wave and (p.predictor[i, 0] != PRED_NONE or p.predictor[i, 1] != PRED_NONE)
        if new[i] and predicting:
            _observe(st, p, i, stamp_s[i], v_recv[i, 0], v_recv[i, 1])
        for c in range(2):
            v = v_recv[i, c]
            a = p.filter_alpha[i]
            if a > 0.0:  # |H| <= 1: the filtered wave never carries more energy than arrived
                st.filtered[i, c] += a * (v - st.filtered[i, c])
                v = st.filtered[i, c]
            if predicting and p.predictor[i, c] != PRED_NONE:
                v = _predict(st, p, i, now_s, c)
            out.v_pred[i, c] = v
            if wave:
                if p.guard[i]:
                    v, scaled = _passivity(
                        v, budget[i, c], st.delivered, st.tank, st.tank_seen, i, c,
                        p.tank_cap[i, c], dt,
                    )  # fmt: skip
                    if scaled:
                        st.scaled[i, c] += 1
                x, u = remote_port(v, y_r[i, c], p.b[i, c], p.matched[i])
            else:
                x, u = v_recv[i, c], y_r[i, c]
                if p.tdpa[i]:  # the channel delivers x into the car: power in = -x y_r
                    x = _tdpa_out(
                        -y_r[i, c], x, budget[i, c], st.sent, st.delivered, st.scaled, i, c, dt
                    )
            y = y_r[i, c]
            st.termination[i, c] += st.prev_x[i, c] * (st.prev_y[i, c] + y) * 0.5 * dt
            y_port = y
            st.command[i, c] = x
            if wave:
                # the termination's passivity controller (MATH.md): the car's balance over the
                # coming period, and the balance of the waves the port has taken from the
                # channel, which pairs each command with the measurement it was computed from
                g = 0.5 / p.b[i, c] if p.matched[i] else 1.0 / p.b[i, c]
                if not _surely_kept(
                    st.termination[i, c], c, x, y, st.setpoint[i, 0], p.servo, i, y_r, dt
                ):
                    v_a, v_b, d_lo, d_hi = 0.0, 0.0, 0.0, 0.0
                    if c == 1:
                        v_a, v_b, d_lo, d_hi = _steer_bounds(st, p, i, st.command[i, 0], y_r, dt)
                    least = _supply(
                        c, x, y, st.integral[i, c], st.setpoint[i, c], p.servo, i,
                        p.integrating[i], v_a, v_b, d_lo, d_hi, dt,
                    )  # fmt: skip
                    _, y_port = _termination_pc(st.termination[i, c], least, x, y, g, dt)
                taken = st.delivered_total[i, c] - st.sent[i, c]
                if taken + x * y * dt < 0.0:
                    _, y_w = _termination_pc(taken, x * y * dt, x, y, g, dt)
                    if abs(y_w - y) > abs(y_port - y):  # the stronger damper keeps both
                        y_port = y_w
                if y_port != y:  # the port is shown y' = y + α x_r, the damper's power its own
                    x, u = remote_port(v, y_port, p.b[i, c], p.matched[i])
                    st.termination[i, c] += x * (y_port - y) * dt
                    st.damped[i, c] += 1
            out.x_r[i, c] = x
            out.u_r[i, c] = u
            out.v_r[i, c] = v
            if not p.tdpa[i]:
                st.sent[i, c] += 0.5 * u * u * dt
            out.energy[i, c] = st.sent[i, c]
            st.raw_power[i, c] += x * y * dt
            st.prev_x[i, c] = x
            st.prev_y[i, c] = y
            if wave:
                vr = v_recv[i, c]
                st.received[i, c] += 0.5 * vr * vr * dt
                st.delivered_total[i, c] += 0.5 * v * v * dt
                st.dissipation[i, c] += (0.5 * (v * v - u * u) - x * y_port) * dt
        _servo_row(
            st.setpoint, st.integral, i, st.command[i, 0], st.command[i, 1], p.servo,
            p.integrating[i], dt,
        )  # fmt: skip


# ------------------------------------------------------------------------------------------
# the law's pieces one at a time, for tests and tools (the steps above call the same code)


@_jit
def predictor_observe(
    st: VehicleLawState, p: VehicleLawParams, new: BoolArray, stamp_s: Array, value: Array
) -> None:  # pragma: no cover - compiled
    """Give the vehicle-side predictor of the elements in ``new`` their newest sample."""
    for i in range(new.shape[0]):
        if new[i]:
            _observe(st, p, i, stamp_s[i], value[i, 0], value[i, 1])


@_jit
def predictor_predict(
    st: VehicleLawState, p: VehicleLawParams, now_s: float, out: Array
) -> None:  # pragma: no cover - compiled
    """The predicted wave of every element now, into ``out`` ``(B, 2)``."""
    for i in range(out.shape[0]):
        for c in range(2):
            out[i, c] = _predict(st, p, i, now_s, c)


@_jit
def smith_delayed(
    st: OperatorState, age_s: Array, dt: float, out: Array
) -> None:  # pragma: no cover - compiled
    """``yhat(t - age)`` of every element into ``out`` ``(B, 2)``."""
    for i in range(out.shape[0]):
        out[i, 0], out[i, 1] = _smith_delayed(st, i, age_s[i], dt)


@_jit
def smith_advance(
    st: OperatorState, p: OperatorParams, u_o: Array, dt: float
) -> None:  # pragma: no cover - compiled
    """Feed every element's model its outgoing wave ``u_o`` ``(B, 2)`` and step it."""
    for i in range(u_o.shape[0]):
        _smith_advance(st, p, i, u_o[i, 0], u_o[i, 1], dt)


@_jit
def energy_guard(
    delivered: Array, scaled: IntArray, v: Array, budget: Array, dt: float, out: Array
) -> None:  # pragma: no cover - compiled
    """The energy guard on its own: deliver each ``v`` ``(B, C)`` against ``budget``, into
    ``out``; ``delivered`` and ``scaled`` are its state."""
    for i in range(v.shape[0]):
        for c in range(v.shape[1]):
            out[i, c], s = _guard(v[i, c], budget[i, c], delivered, i, c, dt)
            if s:
                scaled[i, c] += 1


@_jit
def energy_tank(
    level: Array,
    seen: Array,
    scaled: IntArray,
    v: Array,
    budget: Array,
    cap: Array,
    dt: float,
    out: Array,
) -> None:  # pragma: no cover - compiled
    """The energy tank on its own: deliver each ``v`` ``(B, C)`` against the sender's stamped
    ``budget`` and a tank of capacity ``cap``, into ``out``; ``level``, ``seen`` and
    ``scaled`` are its state."""
    for i in range(v.shape[0]):
        for c in range(v.shape[1]):
            out[i, c], s = _tank(v[i, c], budget[i, c], level, seen, i, c, cap[i, c], dt)
            if s:
                scaled[i, c] += 1


@_jit
def servo_plant_steps(
    sp: Array,
    integ: Array,
    speed: Array,
    steer: Array,
    x_r: Array,
    rows: Array,
    integrating: BoolArray,
    dt: float,
) -> None:  # pragma: no cover - compiled
    """The vehicle termination alone (the law's servo, then the plant model) for every element
    under command ``x_r`` ``(B, 2)``: what the vehicle port sees as ``x_r -> y_r``."""
    for i in range(speed.shape[0]):
        servo_plant_row(sp, integ, speed, steer, i, x_r[i, 0], x_r[i, 1], rows, integrating[i], dt)


def entry_for(dispatcher: Any, *args: Any) -> Callable[..., None]:
    """The compiled machine code of ``dispatcher`` for exactly the types of ``args`` (loaded from
    the cache or compiled now), callable with arguments of those types.

    A live loop calls its step at batch 1 every tick with arguments whose types never change.
    Through the dispatcher each call first resolves the types of about forty arrays in its
    tuples (most of a call's cost, docs/performance.md); the entry point only unboxes them.
    Bind again when an argument is replaced by one of another type (the loops bind again
    whenever they rebuild their parameters).
    """
    sig = tuple(numba.typeof(a) for a in args)  # type: ignore[no-untyped-call]
    dispatcher.compile(sig)
    entry: Callable[..., None] = dispatcher.overloads[sig].entry_point
    return entry


def first_pair(a: NDArray[np.float64]) -> tuple[float, float]:
    """Element 0's two channels of a batch-1 array (``(1, 2)``, or its row) as Python floats:
    what a live loop puts in its message. ``item`` reads them without making numpy scalars
    first, in about half the time of ``float(a[0, c])``."""
    return (a.item(0), a.item(1))


def compile_operator_step() -> None:
    """Compile (or load from the cache) the live loop's step, :func:`operator_steps` over one
    element, so that the first tick does not wait for the compiler. The loop calls it rather
    than the wrapper :func:`operator_step`: each level of compiled calls optimizes again all
    the code it inlines, so one level less is a second less of the first start."""
    p = OperatorParams(
        b=np.ones((1, 2)),
        matched=np.ones(1, dtype=bool),
        wave=np.ones(1, dtype=bool),
        smith=np.ones(1, dtype=bool),
        guard=np.ones(1, dtype=bool),
        tank_cap=np.zeros((1, 2)),
        filter_alpha=np.zeros(1),
        tdpa=np.zeros(1, dtype=bool),
        model=np.ones((1, N_VEHICLE_PARAMS)),
        model_integrating=np.ones(1, dtype=bool),
        pedal=np.ones((1, 2)),
    )
    st = operator_state(1, 4)
    z = np.zeros((1, 2))
    rtt, advance = np.zeros(1), np.ones(1, dtype=np.int64)
    operator_steps(st, p, z, z, z, rtt, advance, 0.01, operator_out(1), 0, 1)
    smith_settle(st, p, z)


def compile_vehicle_step() -> None:
    """Compile (or load from the cache) the live loop's step, :func:`vehicle_steps` over one
    element (as :func:`compile_operator_step`)."""
    p = VehicleLawParams(
        b=np.ones((1, 2)),
        matched=np.ones(1, dtype=bool),
        wave=np.ones(1, dtype=bool),
        guard=np.ones(1, dtype=bool),
        tank_cap=np.zeros((1, 2)),
        filter_alpha=np.zeros(1),
        tdpa=np.zeros(1, dtype=bool),
        predictor=np.full((1, 2), PRED_MJ, dtype=np.int64),
        horizon_cap_s=np.ones(1),
        scale=np.ones((1, 2)),
        servo=np.ones((1, N_VEHICLE_PARAMS)),
        integrating=np.ones(1, dtype=bool),
    )
    z = np.zeros((1, 2))
    st = vehicle_state(1)
    new, stamp = np.ones(1, dtype=bool), np.zeros(1)
    vehicle_steps(st, p, new, stamp, z, z, z, 0.0, 0.01, vehicle_out(1), 0, 1)


@_jit
def plant_steps(
    speed: Array, steer: Array, speed_sp: Array, steer_sp_rad: Array, rows: Array, dt: float
) -> None:  # pragma: no cover - compiled
    """The car alone for every element (:func:`plant_row`): the simulator backend's plant."""
    for i in range(speed.shape[0]):
        plant_row(speed, steer, i, speed_sp[i], steer_sp_rad[i], rows, dt)


@_jit
def servo_steps(
    sp: Array, integ: Array, x_r: Array, rows: Array, integrating: BoolArray, dt: float
) -> None:  # pragma: no cover - compiled
    """The law's servo alone for every element: setpoints ``sp`` from ``x_r`` ``(B, 2)``."""
    for i in range(sp.shape[0]):
        _servo_row(sp, integ, i, x_r[i, 0], x_r[i, 1], rows, integrating[i], dt)


@_jit
def termination_pc(
    energy: Array,
    x_r: Array,
    y_r: Array,
    integ: Array,
    sp: Array,
    rows: Array,
    integrating: BoolArray,
    dt: float,
    out: Array,
) -> None:  # pragma: no cover - compiled
    """The speed termination's passivity controller for a command that does not depend on the
    response (``g = 0``): the response shown to the source, ``(B,)`` into ``out``, given the
    observed ``∫ x_r y_r`` ``energy`` ``(B,)``, the commands and measurements ``(B, 2)`` and the
    servo's state before its step."""
    for i in range(out.shape[0]):
        x, y = x_r[i, 0], y_r[i, 0]
        least = _speed_supply(x, y, integ[i, 0], sp[i, 0], rows, i, integrating[i], dt)
        _, out[i] = _termination_pc(energy[i], least, x, y, 0.0, dt)
