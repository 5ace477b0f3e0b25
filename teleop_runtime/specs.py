"""Validated parameter groups shared by the bench's case files and the station's scripted runs:
the operator model, the vehicle (and its model), the random maneuvers and the course driver
(pydantic, strict).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

from teleop_core import params
from teleop_core.driver import DriverParams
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

    @model_validator(mode="after")
    def _consistent(self) -> ManeuverSpec:
        ManeuverParams(**self.model_dump())  # its ValueError names the fields (min <= max)
        return self

    def to_core(self) -> ManeuverParams:
        return ManeuverParams(**self.model_dump())


class DriverSpec(Strict):
    """The course scenario's driver model (:class:`teleop_core.driver.DriverParams`: fields,
    defaults, units and bounds; a value out of bounds is refused naming the field)."""

    lookahead_min_m: float = DriverParams.lookahead_min_m
    lookahead_time_s: float = DriverParams.lookahead_time_s
    lateral_accel_mps2: float = DriverParams.lateral_accel_mps2
    decel_mps2: float = DriverParams.decel_mps2
    brake_lead_s: float = DriverParams.brake_lead_s
    max_speed_mps: float = DriverParams.max_speed_mps
    min_speed_mps: float = DriverParams.min_speed_mps
    reaction_s: float = DriverParams.reaction_s
    steer_rate_per_s: float = DriverParams.steer_rate_per_s
    speed_kp: float = DriverParams.speed_kp
    speed_ki: float = DriverParams.speed_ki
    throttle_per_mps: float = DriverParams.throttle_per_mps
    wheelbase_m: float = DriverParams.wheelbase_m
    max_steer_rad: float = DriverParams.max_steer_rad

    @model_validator(mode="after")
    def _bounds(self) -> DriverSpec:
        DriverParams(**self.model_dump())  # its ValueError names the field and the bounds
        return self

    def to_core(self) -> DriverParams:
        return DriverParams(**self.model_dump())
