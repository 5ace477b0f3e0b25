"""Bench case files: validation (pydantic) and conversion to the core's :class:`SimCase`.

A case file is ``{"cases": [case, ...]}``; every field of a case except ``name`` has a default
(MATH.md's reference parameters). Unknown fields, wrong types (no string-to-number coercion),
negative delays, ``b <= 0`` and NaN or infinite numbers are errors that name the case and the
field.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError

from teleop_core import params
from teleop_core.delaytrace import ramp, read_trace
from teleop_core.modes import (
    PREDICTOR_DEFAULT,
    STEERING_PREDICTOR_DEFAULT,
    Encoder,
    Mode,
    Predictor,
)
from teleop_core.sim import SimCase
from teleop_core.track import load_track
from teleop_runtime.params import limits
from teleop_runtime.specs import (
    DriverSpec,
    ManeuverSpec,
    OperatorSpec,
    Strict,
    VehicleSpec,
)

PAPER_CASES = "paper_cases.json"
ROBUSTNESS_CASES = "robustness_cases.json"
PASSIVITY_CASES = "passivity_cases.json"
COURSE_CASES = "course_cases.json"
"""The course matrix (every mode x 5 delays x 3 tracks): its own file, not in the default run."""


TRACES = "traces"
"""Shipped delay traces, ``teleop_bench/cases/traces/<name>.csv``."""


class DelayRampSpec(Strict):
    """A delay held at ``from_s`` until ``start_s``, then linear to ``to_s`` over ``over_s``."""

    from_s: Annotated[float, limits(params.DELAY_S)]
    to_s: Annotated[float, limits(params.DELAY_S)]
    start_s: Annotated[float, Field(ge=0, le=3600)] = 0.0
    over_s: Annotated[float, Field(ge=0, le=3600)] = 5.0


class CaseSpec(Strict):
    """One bench case, as BENCH.md documents it."""

    name: Annotated[str, Field(min_length=1)]
    scenario: Literal["step", "tracking", "maneuver", "course"] = "step"
    mode: Annotated[Mode, Field(strict=False)] = Mode.WAVE
    encoder: Annotated[Encoder, Field(strict=False)] = Encoder.MATCHED
    delay_s: Annotated[float, limits(params.DELAY_S)] = params.DELAY_S.default
    delay_back_s: Annotated[float, limits(params.DELAY_S)] | None = None
    jitter_s: Annotated[float, limits(params.JITTER_S)] = params.JITTER_S.default
    loss: Annotated[float, limits(params.LOSS)] = params.LOSS.default
    energy_guard: bool | None = None
    pedal_coupled: bool = False
    delay_ramp: DelayRampSpec | None = None
    delay_trace: Annotated[str, Field(min_length=1)] | None = None
    """A shipped trace's name (``cellular``) or a file: one one-way delay (s) per line."""
    delay_trace_rate_hz: Annotated[float, Field(gt=0, le=10000)] = 10.0
    passivity: Literal["tank", "budget"] = "tank"
    tank: Annotated[float, Field(ge=0, le=1000)] | None = None
    duration_s: Annotated[float, Field(gt=0, le=3600)] = 30.0
    dt_s: Annotated[float, Field(gt=0, le=0.1)] = 0.001
    b: Annotated[float, limits(params.B_SPEED)] = params.B_SPEED.default
    b_steering: Annotated[float, limits(params.B_STEERING)] = params.B_STEERING.default
    step: Annotated[float, limits(params.STEP)] = params.STEP.default
    target_speed: Annotated[float, limits(params.TARGET_SPEED)] = params.TARGET_SPEED.default
    operator: OperatorSpec = OperatorSpec()
    vehicle: VehicleSpec = VehicleSpec()
    model: VehicleSpec = VehicleSpec()
    maneuver: ManeuverSpec = ManeuverSpec()
    predictor: Annotated[Predictor, Field(strict=False)] = PREDICTOR_DEFAULT
    """The vehicle-side predictor of the speed channel."""
    steering_predictor: Annotated[Predictor, Field(strict=False)] | None = None
    """The vehicle-side predictor of the steering channel; by default hold (``zoh``), but in
    scenario ``maneuver``, whose movements are of the steering channel, ``predictor`` (the
    predictor under test)."""
    seed: Annotated[int, Field(ge=0)] = 0
    track: Annotated[str, Field(min_length=1)] = "oval"
    """Scenario course: a shipped track (oval, figure_eight, circuit) or a track CSV file."""
    driver: DriverSpec = DriverSpec()
    seen_pose: Literal["feedback", "integrated"] = "feedback"

    def course_track(self) -> None:
        """Refuse a course case whose track cannot be loaded, naming the field."""
        if self.scenario == "course":
            try:
                load_track(self.track)
            except (ValueError, OSError) as exc:
                raise ValueError(f"field 'track': {exc}") from None

    def steering_predictor_in_effect(self) -> Predictor:
        """The steering channel's predictor: as given, else the maneuver's predictor under test,
        else the project's default (hold)."""
        if self.steering_predictor is not None:
            return self.steering_predictor
        return self.predictor if self.scenario == "maneuver" else STEERING_PREDICTOR_DEFAULT

    def to_core(self) -> SimCase:
        return SimCase(
            name=self.name,
            scenario=self.scenario,
            mode=self.mode,
            encoder=self.encoder,
            delay_s=self.delay_s,
            delay_back_s=self.delay_back_s,
            jitter_s=self.jitter_s,
            loss=self.loss,
            energy_guard=self.energy_guard,
            pedal_coupled=self.pedal_coupled,
            delay_schedule=self.schedule(),
            delay_schedule_rate_hz=self.schedule_rate_hz(),
            passivity=self.passivity,
            tank=self.tank,
            duration_s=self.duration_s,
            dt_s=self.dt_s,
            b=self.b,
            b_steering=self.b_steering,
            step=self.step,
            target_speed=self.target_speed,
            kp=self.operator.kp,
            ki=self.operator.ki,
            vehicle=self.vehicle.to_core(),
            model=self.model.to_core(),
            maneuver=self.maneuver.to_core(),
            predictor=self.predictor,
            steering_predictor=self.steering_predictor_in_effect(),
            seed=self.seed,
            track=self.track,
            driver=self.driver.to_core(),
            seen_pose=self.seen_pose,
        )

    def schedule(self) -> tuple[float, ...] | None:
        """The ramp or the trace as the core's delay schedule (None: a constant delay)."""
        if self.delay_ramp is not None and self.delay_trace is not None:
            raise ValueError("field 'delay_trace': give a delay_ramp or a delay_trace, not both")
        if self.delay_ramp is not None:
            r = self.delay_ramp
            rate = self.schedule_rate_hz()
            return tuple(float(v) for v in ramp(r.from_s, r.to_s, r.start_s, r.over_s, rate))
        if self.delay_trace is not None:
            shipped = resources.files("teleop_bench").joinpath(
                "cases", TRACES, f"{self.delay_trace}.csv"
            )
            path = Path(str(shipped)) if shipped.is_file() else Path(self.delay_trace)
            try:
                return tuple(float(v) for v in read_trace(path))
            except OSError as exc:
                raise ValueError(
                    f"field 'delay_trace': cannot read {self.delay_trace!r}: {exc.strerror}"
                ) from None
            except ValueError as exc:
                raise ValueError(f"field 'delay_trace': {exc}") from None
        return None

    def schedule_rate_hz(self) -> float:
        """Samples per second of the schedule (a ramp is sampled at 100 Hz)."""
        return 100.0 if self.delay_ramp is not None else self.delay_trace_rate_hz


class CaseError(ValueError):
    """A case file that cannot be run; the message names the case and the field."""


def _loc(loc: tuple[int | str, ...]) -> str:
    return ".".join(str(p) for p in loc) or "(case)"


def parse_cases(data: Any, source: str = "cases") -> list[CaseSpec]:
    """Validate a decoded case file; raises :class:`CaseError` naming case and field."""
    if not isinstance(data, dict) or set(data) != {"cases"} or not isinstance(data["cases"], list):
        raise CaseError(f"{source}: expected an object with exactly one field 'cases' (a list)")
    specs: list[CaseSpec] = []
    names: set[str] = set()
    for i, raw in enumerate(data["cases"]):
        label = f"case {i}"
        if isinstance(raw, dict) and isinstance(raw.get("name"), str):
            label = f"case {i} ({raw['name']!r})"
        try:
            spec = CaseSpec.model_validate(raw)
            spec.to_core()
            spec.course_track()
        except ValidationError as exc:
            first = exc.errors()[0]
            raise CaseError(
                f"{source}: {label}: field '{_loc(first['loc'])}': {first['msg']}"
            ) from exc
        except ValueError as exc:
            raise CaseError(f"{source}: {label}: {exc}") from exc
        if spec.name in names:
            raise CaseError(f"{source}: {label}: field 'name': duplicate name {spec.name!r}")
        names.add(spec.name)
        specs.append(spec)
    if not specs:
        raise CaseError(f"{source}: field 'cases': no cases")
    return specs


def _check_finite_json(text: str, source: str) -> Any:
    def refuse(token: str) -> float:
        raise CaseError(f"{source}: {token} is not a valid number (NaN and infinities are refused)")

    return json.loads(text, parse_constant=refuse)


def load_cases(path: Path) -> list[CaseSpec]:
    """Read and validate a case file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CaseError(f"{path}: cannot read: {exc.strerror}") from exc
    try:
        data = _check_finite_json(text, str(path))
    except json.JSONDecodeError as exc:
        raise CaseError(f"{path}: not valid JSON: {exc}") from exc
    return parse_cases(data, str(path))


def builtin_cases(name: str) -> list[CaseSpec]:
    """A case file shipped with the package (:data:`PAPER_CASES`, :data:`ROBUSTNESS_CASES`)."""
    text = resources.files("teleop_bench").joinpath("cases", name).read_text(encoding="utf-8")
    return parse_cases(_check_finite_json(text, name), name)


COURSE_MODES = tuple(Mode)
COURSE_DELAYS = (0.0, 0.25, 0.5, 1.0, 2.0)
COURSE_TRACKS = ("oval", "figure_eight", "circuit")


def course_case_file() -> dict[str, Any]:
    """The course matrix as a case file (``teleop_bench/cases/course_cases.json`` is this)."""
    cases = []
    for track in COURSE_TRACKS:
        for mode in COURSE_MODES:
            for d in COURSE_DELAYS:
                cases.append(
                    {
                        "name": f"course-{track}-{mode}-{d:g}s",
                        "scenario": "course",
                        "track": track,
                        "mode": str(mode),
                        "delay_s": d,
                        "duration_s": 45.0,
                    }
                )
    return {"cases": cases}


def default_cases() -> list[CaseSpec]:
    """The paper matrix, the robustness rows (mismatch, jitter, loss, asymmetry) and the
    passivity comparison (each predictor case unguarded, budget guard, energy tank)."""
    return (
        builtin_cases(PAPER_CASES)
        + builtin_cases(ROBUSTNESS_CASES)
        + builtin_cases(PASSIVITY_CASES)
    )
