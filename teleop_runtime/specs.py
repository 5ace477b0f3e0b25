"""Validated parameter groups shared by the bench's case files and the station's scripted runs:
the operator model, the vehicle (and its model) and the random maneuvers (pydantic, strict).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from teleop_core import params
from teleop_core.operators import ManeuverParams
from teleop_core.vehicle import VehicleParams
from teleop_runtime.params import limits

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class OperatorSpec(Strict):
    kp: Annotated[float, limits(params.TRACKING_KP)] = params.TRACKING_KP.default
    ki: Annotated[float, limits(params.TRACKING_KI)] = params.TRACKING_KI.default


class VehicleSpec(Strict):
    v_max: Annotated[float, limits(params.V_MAX)] = params.V_MAX.default
    time_constant_s: Annotated[float, limits(params.TIME_CONSTANT_S)] = (
        params.TIME_CONSTANT_S.default
    )
    servo_gain: Annotated[float, limits(params.SERVO_GAIN)] = params.SERVO_GAIN.default
    wheelbase_m: Annotated[float, limits(params.WHEELBASE_M)] = params.WHEELBASE_M.default
    max_steer_rad: Annotated[float, limits(params.MAX_STEER_RAD)] = params.MAX_STEER_RAD.default
    steer_time_constant_s: Annotated[float, limits(params.STEER_TIME_CONSTANT_S)] = (
        params.STEER_TIME_CONSTANT_S.default
    )
    steer_gain: Annotated[float, limits(params.STEER_GAIN)] = params.STEER_GAIN.default
    servo_kp: Annotated[float, limits(params.SERVO_KP)] = params.SERVO_KP.default
    steer_kp: Annotated[float, limits(params.STEER_KP)] = params.STEER_KP.default
    max_accel_mps2: Annotated[float, limits(params.MAX_ACCEL_MPS2)] | None = None

    def to_core(self) -> VehicleParams:
        """The core's parameters (``max_accel_mps2`` null: no setpoint rate limit)."""
        given = {k: v for k, v in self.model_dump().items() if v is not None}
        return VehicleParams(**given)


class ManeuverSpec(Strict):
    min_duration_s: Positive = 0.4
    max_duration_s: Positive = 1.2
    max_amplitude: Annotated[float, Field(gt=0, le=1)] = 0.8
    min_rest_s: Positive = 0.2
    max_rest_s: Positive = 1.0
    sample_s: Positive = 0.01

    def to_core(self) -> ManeuverParams:
        return ManeuverParams(**self.model_dump())
