"""The control modes, encoders and vehicle-side predictors (BENCH.md's vocabulary)."""

from __future__ import annotations

from enum import StrEnum


class Mode(StrEnum):
    """What crosses the channel and which predictors run."""

    RAW = "raw"
    WAVE = "wave"
    WAVE_SMITH = "wave+smith"
    WAVE_MJ = "wave+mj"
    WAVE_PREDICTORS = "wave+predictors"
    WAVE_FILTER = "wave+filter"
    """A comparator from the literature: plain waves with each received wave low-pass filtered
    (Niemeyer and Slotine's wave filtering)."""
    RAW_TDPA = "raw+tdpa"
    """A comparator from the literature: power variables with the time-domain passivity observer
    and controller at each port (Ryu and Hannaford; Ryu, Artigas and Preusche for the delayed
    two-port)."""

    @property
    def uses_waves(self) -> bool:
        return self not in (Mode.RAW, Mode.RAW_TDPA)

    @property
    def uses_smith(self) -> bool:
        return self in (Mode.WAVE_SMITH, Mode.WAVE_PREDICTORS)

    @property
    def uses_vehicle_predictor(self) -> bool:
        return self in (Mode.WAVE_MJ, Mode.WAVE_PREDICTORS)

    @property
    def uses_tdpa(self) -> bool:
        return self is Mode.RAW_TDPA

    @property
    def uses_wave_filter(self) -> bool:
        return self is Mode.WAVE_FILTER


class Encoder(StrEnum):
    """Wave transform: matched termination (eq. 8) or the reflecting form (eq. 3/4)."""

    MATCHED = "matched"
    REFLECTING = "reflecting"


class Predictor(StrEnum):
    """Vehicle-side bridge for the forward delay."""

    MJ = "mj"
    ZOH = "zoh"
    LINEAR = "linear"


PREDICTOR_DEFAULT = Predictor.MJ
"""The speed channel's vehicle-side predictor by default (the paper's minimum-jerk predictor)."""

STEERING_PREDICTOR_DEFAULT = Predictor.ZOH
"""The steering channel's by default: hold. The minimum-jerk predictor extrapolates a
rest-to-rest movement; a driver's steering on a course is continuous, and bridging it over the
forward delay makes the car steer otherwise than the Smith model assumes (docs/course.md has the
laps that show it)."""


def check_mode_encoder(mode: Mode, encoder: Encoder) -> None:
    """The Smith predictor's eq. 10 is built on the matched port of eq. 8; with the reflecting
    port the model's wave feeds straight back into ``u_o`` (an algebraic loop), so the
    combination is refused rather than run approximately."""
    if mode.uses_smith and encoder is not Encoder.MATCHED:
        raise ValueError(f"require encoder 'matched' for mode '{mode}' (eq. 10 builds on eq. 8)")


CLOSED_LOOP_SCENARIOS = ("tracking", "course")
"""Scenarios whose operator model closes its loop on the response it is shown (the PI speed
tracker, the course driver's throttle)."""


def check_scenario_encoder(scenario: str, mode: Mode, encoder: Encoder) -> None:
    """The operator models of :data:`CLOSED_LOOP_SCENARIOS` act on the ``y_o`` of the step
    before. Through the reflecting port's direct term ``b x_o`` and the wave it reflects whole,
    that is a one-step loop which alternates and diverges at the sampling's Nyquist frequency
    whatever the delay (docs/math.md, "The tracking operator and the reflecting port"). The
    combination is refused rather than run."""
    if scenario in CLOSED_LOOP_SCENARIOS and mode.uses_waves and encoder is not Encoder.MATCHED:
        raise ValueError(
            f"require encoder 'matched' for scenario '{scenario}' in a wave mode (its operator "
            "model's loop through the reflecting port diverges)"
        )
