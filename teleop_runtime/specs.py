"""Validated parameter groups shared by the bench's case files and the station's scripted runs:
the operator model, the vehicle (and its model) and the random maneuvers (pydantic, strict).
"""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from teleop_core.operators import ManeuverParams
from teleop_core.vehicle import VehicleParams

Positive = Annotated[float, Field(gt=0)]
NonNegative = Annotated[float, Field(ge=0)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class OperatorSpec(Strict):
    kp: NonNegative = 0.15
    ki: NonNegative = 0.25


class VehicleSpec(Strict):
    v_max: Positive = 7.5
    time_constant_s: Positive = 0.5
    servo_gain: Positive = 15.0
    wheelbase_m: Positive = 0.33
    max_steer_rad: Positive = 0.4189
    steer_time_constant_s: Positive = 0.1
    steer_gain: Positive = 2.0

    def to_core(self) -> VehicleParams:
        return VehicleParams(**self.model_dump())


class ManeuverSpec(Strict):
    min_duration_s: Positive = 0.4
    max_duration_s: Positive = 1.2
    max_amplitude: Annotated[float, Field(gt=0, le=1)] = 0.8
    min_rest_s: Positive = 0.2
    max_rest_s: Positive = 1.0
    sample_s: Positive = 0.01

    def to_core(self) -> ManeuverParams:
        return ManeuverParams(**self.model_dump())
