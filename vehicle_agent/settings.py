"""The vehicle agent's one settings object (environment prefix ``VEHICLE_``, overridable from the
command line). Every limit is checked here; an invalid value is an error, never a silent clamp."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator
from pydantic_settings import SettingsConfigDict

from teleop_core.vehicle import VehicleParams
from teleop_runtime.settings import ZenohSettings

Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class VehicleSettings(ZenohSettings):
    """All settings of ``vehicle-agent``; env ``VEHICLE_<NAME>`` (``VEHICLE_LISTEN`` and
    ``VEHICLE_CONNECT`` take comma-separated endpoints)."""

    model_config = SettingsConfigDict(env_prefix="VEHICLE_", extra="forbid", frozen=True)

    backend: Literal["sim", "vesc"] = "sim"
    rate: Annotated[float, Field(gt=0, le=2000, allow_inf_nan=False)] = 200.0
    """Loop rate, Hz."""
    status_rate: Annotated[float, Field(gt=0, le=100, allow_inf_nan=False)] = 10.0
    """Status publication rate, Hz."""
    serial: str = "/dev/ttyACM0"
    """Serial port of the VESC (``--backend vesc``)."""
    seed: int | None = None
    """Seed of the link emulator's jitter and loss draws; None: fresh entropy."""

    watchdog_s: Positive = 0.3
    """No valid command for this long (vehicle clock, after link emulation) trips the watchdog."""
    decel: Positive = 5.0
    """Braking deceleration on watchdog, e-stop and disarm, m/s²."""
    max_speed: Positive = 7.5
    """Speed setpoint limit, m/s (either direction)."""
    max_steer_rad: Positive = 0.4189
    """Steering angle limit, rad (either side)."""
    max_accel: Positive = 10.0
    """Speed setpoint rate limit while driving, m/s²."""
    bumpless_s: Positive = 0.2
    """Time constant over which a proportional servo's offset decays after a mode or ``b`` change
    or a re-arm, s (the actuator command stays continuous)."""
    phase_lock: bool = True
    """Shift the loop's phase so that delayed commands fall due on a tick (teleop_core.phaselock):
    the emulated forward delay is then exact instead of up to half a period off. Undelayed
    commands: the loop ticks ``phase_lock_margin_s`` after they arrive, so they are acted on at
    once (not up to a period later) and never wait for a tick in progress."""
    phase_lock_margin_s: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 3e-4
    """How long after an undelayed command arrives the phase-locked loop ticks, s (room for the
    arrival's own jitter); less than half a period."""

    v_max: Positive = 7.5
    """Speed at full command and servo clamp, m/s (MATH.md)."""
    servo_gain: Positive = 15.0
    steer_gain: Positive = 2.0
    time_constant_s: Positive = 0.5
    """Simulated speed loop time constant, s (sim backend)."""
    steer_time_constant_s: Positive = 0.1
    """Simulated steering actuator time constant, s (sim backend)."""
    wheelbase_m: Positive = 0.33
    plant_max_steer_rad: Positive = 0.4189
    """Steering angle at full normalized steering command, rad."""

    vesc_baudrate: Annotated[int, Field(gt=0)] = 115200
    vesc_speed_to_erpm_gain: Annotated[float, Field(allow_inf_nan=False)] = 4614.0
    vesc_speed_to_erpm_offset: Annotated[float, Field(allow_inf_nan=False)] = 0.0
    vesc_steering_to_servo_gain: Annotated[float, Field(allow_inf_nan=False)] = -1.2135
    vesc_steering_to_servo_offset: Annotated[float, Field(allow_inf_nan=False)] = 0.5304
    vesc_servo_min: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.15
    vesc_servo_max: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.85

    @model_validator(mode="after")
    def _consistent(self) -> VehicleSettings:
        if self.watchdog_s < 2.0 / self.rate:
            raise ValueError("watchdog_s: require watchdog_s >= two loop periods")
        if not self.phase_lock_margin_s < 0.5 / self.rate:
            raise ValueError("phase_lock_margin_s: require less than half a loop period")
        if self.vesc_servo_min >= self.vesc_servo_max:
            raise ValueError("vesc_servo_min: require vesc_servo_min < vesc_servo_max")
        if not math.isfinite(self.max_speed * self.max_accel):
            raise ValueError("max_speed: require finite limits")
        return self

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate

    def vehicle_params(self) -> VehicleParams:
        """The servo's (and the sim backend's) vehicle parameters."""
        return VehicleParams(
            v_max=self.v_max,
            time_constant_s=self.time_constant_s,
            servo_gain=self.servo_gain,
            wheelbase_m=self.wheelbase_m,
            max_steer_rad=self.plant_max_steer_rad,
            steer_time_constant_s=self.steer_time_constant_s,
            steer_gain=self.steer_gain,
        )
