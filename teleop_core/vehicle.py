"""Vehicle parameters (MATH.md) and the kinematic bicycle's yaw rate.

The servo (PI in the matched wave modes, proportional otherwise) and the plant (first-order speed
loop ``dv/dt = (s - v)/T_v``, first-order steering actuator ``dδ/dt = (σ δ_max - δ)/T_δ``) are
computed in one place, :mod:`teleop_core.law` (``servo_plant_steps``, ``plant_steps``), for the
vehicle step, the Smith model, the bench's plant, the simulator backend and the lap harness.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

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


def yaw_rate(speed: ArrayLike, steer: ArrayLike, wheelbase_m: ArrayLike) -> Array:
    """Kinematic bicycle: ``ω = v tan(δ) / L``, rad/s."""
    v, d = np.asarray(speed, dtype=np.float64), np.asarray(steer, dtype=np.float64)
    out: Array = v * np.tan(d) / np.asarray(wheelbase_m, dtype=np.float64)
    return out
