"""Vehicle model: speed servo and speed loop, steering servo, kinematic bicycle (MATH.md).

Longitudinal channel: a setpoint ``s`` (m/s) that the servo drives from ``x_r``, and a first-order
speed loop ``dv/dt = (s - v)/T_v``. In wave modes with the matched encoder the servo integrates,
``ds/dt = k_i x_r``, because eq. 8's vehicle port drives ``x_r -> 0`` at rest; otherwise (raw, and
the DC-transparent reflecting encoder) the setpoint is proportional, ``s = v_max x_r``. ``s`` is
clamped to ``±v_max`` either way.

Steering channel, the same two servo kinds on a normalized steering setpoint ``sigma`` in [-1, 1]
(``dsigma/dt = k_s x_r`` or ``sigma = x_r``), a first-order steering actuator
``dδ/dt = (sigma δ_max - δ)/T_δ``, and the kinematic bicycle's yaw rate ``ω = v tan(δ)/L``.

The functions are pure (state in, state out); :class:`Vehicle` is the thin stateful adapter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core import params

Array = NDArray[np.float64]

VEHICLE_PARAMS = {
    "v_max": params.V_MAX,
    "time_constant_s": params.TIME_CONSTANT_S,
    "servo_gain": params.SERVO_GAIN,
    "wheelbase_m": params.WHEELBASE_M,
    "max_steer_rad": params.MAX_STEER_RAD,
    "steer_time_constant_s": params.STEER_TIME_CONSTANT_S,
    "steer_gain": params.STEER_GAIN,
    "servo_kp": params.SERVO_KP,
    "steer_kp": params.STEER_KP,
    "max_accel_mps2": params.MAX_ACCEL_MPS2,
}
"""The parameter table's entry of each :class:`VehicleParams` field."""


@dataclass(frozen=True)
class VehicleParams:
    """Parameters of one vehicle (or of the Smith predictor's model of it). Units in the names."""

    v_max: float = params.V_MAX.default
    """Speed at full command and the setpoint clamp, m/s."""
    time_constant_s: float = params.TIME_CONSTANT_S.default
    """Speed loop time constant ``T_v``, s."""
    servo_gain: float = params.SERVO_GAIN.default
    """Integrating speed servo gain ``k_i``, m/s per second per unit ``x_r``."""
    wheelbase_m: float = params.WHEELBASE_M.default
    max_steer_rad: float = params.MAX_STEER_RAD.default
    steer_time_constant_s: float = params.STEER_TIME_CONSTANT_S.default
    """Steering actuator time constant ``T_δ``, s."""
    steer_gain: float = params.STEER_GAIN.default
    """Integrating steering servo gain ``k_s``, per second per unit ``x_r``."""
    servo_kp: float = params.SERVO_KP.default
    """Speed servo proportional gain ``k_p``, m/s per unit ``x_r``: the PI servo is positive
    real for every speed lag ``T_v <= k_p / k_i`` (MATH.md)."""
    steer_kp: float = params.STEER_KP.default
    """Steering servo proportional gain, per unit ``x_r`` (positive real for
    ``T_δ <= steer_kp / steer_gain``)."""
    max_accel_mps2: float = params.MAX_ACCEL_MPS2.default
    """Speed setpoint rate limit, m/s² (inf: none): the car's agent applies one
    (``max_accel``), so the bench can model it."""

    def lag_bound_s(self) -> float:
        """The largest speed-loop lag ``T_v`` for which the servo is passive, s."""
        return self.servo_kp / self.servo_gain

    def __post_init__(self) -> None:
        for f in fields(self):
            VEHICLE_PARAMS[f.name].check(f.name, getattr(self, f.name))


@dataclass(frozen=True)
class VehicleBatch:
    """:class:`VehicleParams` of ``B`` vehicles as ``(B,)`` arrays."""

    v_max: Array
    time_constant_s: Array
    servo_gain: Array
    wheelbase_m: Array
    max_steer_rad: Array
    steer_time_constant_s: Array
    steer_gain: Array
    servo_kp: Array
    steer_kp: Array
    max_accel_mps2: Array

    @staticmethod
    def of(params: Sequence[VehicleParams]) -> VehicleBatch:
        cols = {
            f.name: np.array([getattr(p, f.name) for p in params], dtype=np.float64)
            for f in fields(VehicleParams)
        }
        return VehicleBatch(**cols)

    def __len__(self) -> int:
        return int(self.v_max.shape[0])


@dataclass
class VehicleState:
    """State of ``B`` vehicles: setpoints ``(B, 2)`` [m/s, normalized], speed ``(B,)`` m/s,
    steering angle ``(B,)`` rad."""

    setpoint: Array
    speed: Array
    steer: Array = field(default_factory=lambda: np.zeros(0))

    @staticmethod
    def zeros(batch: int) -> VehicleState:
        return VehicleState(np.zeros((batch, 2)), np.zeros(batch), np.zeros(batch))


def yaw_rate(speed: ArrayLike, steer: ArrayLike, wheelbase_m: ArrayLike) -> Array:
    """Kinematic bicycle: ``ω = v tan(δ) / L``, rad/s."""
    v, d = np.asarray(speed, dtype=np.float64), np.asarray(steer, dtype=np.float64)
    out: Array = v * np.tan(d) / np.asarray(wheelbase_m, dtype=np.float64)
    return out


def vehicle_output(state: VehicleState, p: VehicleBatch) -> Array:
    """Measurement ``y_r``: ``(B, 2)`` = [speed m/s, yaw rate rad/s]."""
    return np.stack([state.speed, yaw_rate(state.speed, state.steer, p.wheelbase_m)], axis=-1)


def servo_step(
    setpoint: ArrayLike, x_r: ArrayLike, p: VehicleBatch, integrating: ArrayLike, dt: float
) -> Array:
    """The servo alone: command ``x_r`` ``(B, 2)`` -> setpoints ``(B, 2)`` = [speed m/s, steering
    normalized to [-1, 1]], clamped to ``±v_max`` and ``±1``.

    Integrating (``integrating`` ``(B,)`` true, the matched wave modes): ``ds/dt = k_i x_r`` and
    ``dsigma/dt = k_s x_r`` from ``setpoint`` (explicit Euler over ``dt``); proportional otherwise:
    ``s = v_max x_r``, ``sigma = x_r`` (``setpoint`` unused).
    """
    sp = np.asarray(setpoint, dtype=np.float64)
    x = np.asarray(x_r, dtype=np.float64)
    integ = np.asarray(integrating, dtype=bool)
    s_int = sp[:, 0] + p.servo_gain * x[:, 0] * dt
    sig_int = sp[:, 1] + p.steer_gain * x[:, 1] * dt
    s = np.clip(np.where(integ, s_int, p.v_max * x[:, 0]), -p.v_max, p.v_max)
    sig = np.clip(np.where(integ, sig_int, x[:, 1]), -1.0, 1.0)
    return np.stack([s, sig], axis=-1)


def plant_step(
    speed: ArrayLike,
    steer: ArrayLike,
    speed_setpoint: ArrayLike,
    steer_setpoint_rad: ArrayLike,
    p: VehicleBatch,
    dt: float,
) -> tuple[Array, Array]:
    """The plant alone over ``dt`` (explicit Euler): first-order speed loop
    ``dv/dt = (s - v)/T_v`` and steering actuator ``dδ/dt = (δ* - δ)/T_δ``, ``(B,)`` arrays in
    m/s and rad. Returns ``(speed, steer)``; the yaw rate is :func:`yaw_rate`."""
    v = np.asarray(speed, dtype=np.float64)
    d = np.asarray(steer, dtype=np.float64)
    new_v = v + dt / p.time_constant_s * (np.asarray(speed_setpoint, dtype=np.float64) - v)
    new_d = d + dt / p.steer_time_constant_s * (
        np.asarray(steer_setpoint_rad, dtype=np.float64) - d
    )
    return new_v, new_d


def vehicle_step(
    state: VehicleState, x_r: ArrayLike, p: VehicleBatch, integrating: ArrayLike, dt: float
) -> VehicleState:
    """Advance ``dt`` seconds (explicit Euler) under command ``x_r`` ``(B, 2)``:
    :func:`servo_step` then :func:`plant_step`.

    ``integrating`` ``(B,)`` selects the integrating servo (matched wave modes) per vehicle.
    """
    sp = servo_step(state.setpoint, x_r, p, integrating, dt)
    speed, steer = plant_step(state.speed, state.steer, sp[:, 0], sp[:, 1] * p.max_steer_rad, p, dt)
    return VehicleState(sp, speed, steer)


class Vehicle:
    """Stateful adapter around :func:`vehicle_step` for ``B`` vehicles."""

    def __init__(self, params: VehicleBatch, integrating: ArrayLike) -> None:
        self.params = params
        self.integrating = np.broadcast_to(
            np.asarray(integrating, dtype=bool), (len(params),)
        ).copy()
        self.state = VehicleState.zeros(len(params))

    def reset(self) -> None:
        self.state = VehicleState.zeros(len(self.params))

    def output(self) -> Array:
        return vehicle_output(self.state, self.params)

    def step(self, x_r: ArrayLike, dt: float) -> None:
        self.state = vehicle_step(self.state, x_r, self.params, self.integrating, dt)
