"""One definition of each parameter: default, unit, bounds and meaning (MATH.md's reference
parameters).

The core's dataclasses take their defaults and checks from here; the REST configuration, the
wire's ``LinkConfig``, the bench's case schema and both processes' settings build their
validation from the same entries (``teleop_runtime.params``), so a bound changes in one place.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Param:
    """One parameter: its default, unit and bounds (``gt``/``ge`` below, ``lt``/``le`` above;
    None: unbounded on that side). Values must be finite."""

    default: float
    unit: str
    doc: str
    gt: float | None = None
    ge: float | None = None
    lt: float | None = None
    le: float | None = None
    infinite_ok: bool = False
    """``+inf`` is a valid value (a limit that is off)."""

    def bounds_text(self) -> str:
        parts = []
        if self.gt is not None:
            parts.append(f"> {self.gt:g}")
        if self.ge is not None:
            parts.append(f">= {self.ge:g}")
        if self.lt is not None:
            parts.append(f"< {self.lt:g}")
        if self.le is not None:
            parts.append(f"<= {self.le:g}")
        return " and ".join(parts) or "finite"

    def ok(self, value: float) -> bool:
        return (
            (math.isfinite(value) or (self.infinite_ok and value == math.inf))
            and (self.gt is None or value > self.gt)
            and (self.ge is None or value >= self.ge)
            and (self.lt is None or value < self.lt)
            and (self.le is None or value <= self.le)
        )

    @property
    def upper(self) -> float:
        """The largest value allowed (the parameter must have an inclusive upper bound)."""
        if self.le is None:
            raise ValueError("require an inclusive upper bound")
        return self.le

    def check(self, name: str, value: float) -> None:
        """Raise ``ValueError("require NAME ...")`` unless ``value`` is within the bounds."""
        if not self.ok(value):
            raise ValueError(f"require {name} {self.bounds_text()} and finite, got {value!r}")


# the link (one direction each; the station's configuration and the bench's cases)
DELAY_S = Param(0.0, "s", "one-way delay", ge=0.0, le=5.0)
JITTER_S = Param(
    0.0, "s", "standard deviation of the extra per-sample delay (cut at 6 sigma)", ge=0, le=0.5
)
LOSS = Param(0.0, "", "probability that a sample is lost", ge=0.0, le=0.9)

# the wave channel
B_SPEED = Param(7.5, "", "wave impedance b of the speed channel", gt=0.0, le=100.0)
B_STEERING = Param(5.0, "", "wave impedance b of the steering channel", gt=0.0, le=100.0)

WAVE_FILTER_HZ = Param(
    1.0, "Hz", "cutoff of the received waves' first-order low-pass (mode wave+filter)", gt=0.0
)

# the vehicle (and the Smith predictor's model of it)
V_MAX = Param(7.5, "m/s", "speed at full command and the setpoint clamp", gt=0.0)
TIME_CONSTANT_S = Param(0.5, "s", "speed loop time constant T_v", gt=0.0)
SERVO_GAIN = Param(15.0, "m/s per s per unit x_r", "speed servo integral gain k_i", gt=0.0)
WHEELBASE_M = Param(0.33, "m", "wheelbase of the kinematic bicycle", gt=0.0)
MAX_STEER_RAD = Param(0.4189, "rad", "steering angle at full steering command", gt=0.0)
STEER_TIME_CONSTANT_S = Param(0.1, "s", "steering actuator time constant T_delta", gt=0.0)
STEER_GAIN = Param(8.0, "1/s per unit x_r", "steering servo integral gain k_s", gt=0.0)
SERVO_KP = Param(
    SERVO_GAIN.default * TIME_CONSTANT_S.default,  # the least gain that keeps the servo passive
    "m/s per unit x_r",
    "speed servo proportional gain k_p (passive for k_p >= k_i T_v)",
    ge=0.0,
)
MAX_ACCEL_MPS2 = Param(
    math.inf,
    "m/s^2",
    "speed setpoint rate limit (inf: none; the agent's max_accel on the car)",
    gt=0.0,
    infinite_ok=True,
)
STEER_KP = Param(
    0.8, "per unit x_r", "steering servo proportional gain (passive for >= k_s T_delta)", ge=0.0
)

# the operator models (bench scenarios and scripted live runs)
TRACKING_KP = Param(0.15, "per m/s", "PI speed tracker's proportional gain", ge=0.0)
TRACKING_KI = Param(0.25, "per m", "PI speed tracker's integral gain", ge=0.0)
TARGET_SPEED = Param(
    V_MAX.default / 2, "m/s", "the tracker's target speed", ge=-V_MAX.default, le=V_MAX.default
)
STEP = Param(0.5, "", "the step scenario's command (normalized)", ge=-1.0, le=1.0)

# the live loops
LOOP_RATE_HZ = Param(200.0, "Hz", "control loop rate", gt=0.0, le=2000.0)
