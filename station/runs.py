"""Scripted runs through the real link: ``POST /api/runs`` and friends.

A run arms the car, waits until the car stands armed and both emulated delays have reached their
configured values, switches the input to a scripted operator (the bench's step, tracking or
maneuver model), records everything to MCAP, and when the script ends computes the bench's metrics:
``operator`` from ``y_o`` as the operator saw it at each tick, ``vehicle`` from the vehicle's own
time-stamped ``y_r`` (every feedback sample as it arrived, before the back-link emulation), mapped
onto the station clock with the measured offset. Time zero is the script's first tick.
"""

from __future__ import annotations

import itertools
import math
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from station.inputs.course import CourseInput
from station.inputs.script import ScriptedInput, ScriptSpec
from station.recording import Recorder
from teleop_core import params
from teleop_core.metrics import ResponseMetrics, response_metrics
from teleop_runtime.params import limits
from teleop_runtime.specs import DriverSpec, ManeuverSpec, OperatorSpec


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class RunRequest(_Strict):
    """A scripted run: the bench's scenario fields (BENCH.md), plus an optional configuration
    change applied first (same rules as ``PATCH /api/config``)."""

    scenario: Literal["step", "tracking", "maneuver", "course"] = "step"
    duration_s: Annotated[float, Field(gt=1, le=600)] = 15.0
    step: Annotated[float, limits(params.STEP)] = params.STEP.default
    target_speed: Annotated[float, limits(params.TARGET_SPEED)] = params.TARGET_SPEED.default
    operator: OperatorSpec = OperatorSpec()
    maneuver: ManeuverSpec = ManeuverSpec()
    driver: DriverSpec = DriverSpec()
    """Scenario course: the driver model (docs/course.md), on the track the car reports."""
    seed: Annotated[int, Field(ge=0)] = 0
    config: dict[str, Any] | None = None

    def spec(self) -> ScriptSpec:
        return ScriptSpec(
            scenario=self.scenario,
            duration_s=self.duration_s,
            step=self.step,
            target_speed=self.target_speed,
            kp=self.operator.kp,
            ki=self.operator.ki,
            maneuver=self.maneuver.to_core(),
            seed=self.seed,
        )

    def target(self, v_max: float) -> float:
        if self.scenario == "course":
            return self.driver.max_speed_mps
        return self.target_speed if self.scenario == "tracking" else v_max * self.step


@dataclass
class Run:
    id: str
    request: RunRequest
    config: dict[str, Any]
    recording: Path
    script: ScriptedInput | CourseInput
    status: Literal["running", "done", "failed"] = "running"
    error: str | None = None
    t0: float | None = None
    operator_samples: list[tuple[float, float]] = field(default_factory=list)
    vehicle_samples: list[tuple[float, float]] = field(default_factory=list)
    metrics: dict[str, Any] | None = None
    course_samples: list[tuple[float, float, bool]] = field(default_factory=list)
    """Scenario course: ``(t, progress_m, off_track)`` from each status during the run."""
    lap_length_m: float | None = None
    recorder: Recorder | None = None
    requested_at: float = 0.0
    started: bool = False
    """The script started (the link was settled and the car armed and standing)."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "status": self.status,
            "config": {
                "run": self.request.model_dump(mode="json", exclude={"config"}),
                "live": self.config,
            },
            "metrics": self.metrics,
            "error": self.error,
            "recording": {
                "mcap": f"/api/runs/{self.id}/recording.mcap",
                "csv": f"/api/runs/{self.id}/recording.csv",
            },
        }


def _metrics(
    samples: list[tuple[float, float]], duration_s: float, dt: float, target: float
) -> ResponseMetrics | None:
    """Resample ``(t from run start, y)`` onto a uniform grid and apply the bench's metrics."""
    if len(samples) < 2 or target == 0:
        return None
    t = np.array([s[0] for s in samples])
    y = np.array([s[1] for s in samples])
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    grid = np.arange(0.0, min(duration_s, float(t[-1])) + 1e-9, dt)
    if grid.size < 2:
        return None
    return response_metrics(np.interp(grid, t, y), dt, target)


def course_metrics(run: Run) -> dict[str, Any]:
    """A course run's lap figures from the car's statuses: ``progress_m`` driven along the
    centreline, ``completed`` (a whole lap), ``lap_time_s`` (null if not), ``off_track_s``
    (statuses off the track times their spacing)."""
    samples = run.course_samples
    if not samples or run.lap_length_m is None:
        return {"progress_m": 0.0, "completed": False, "lap_time_s": None, "off_track_s": 0.0}
    t = np.array([x[0] for x in samples])
    s = np.array([x[1] for x in samples]) - samples[0][1]
    off = np.array([x[2] for x in samples])
    spacing = np.diff(t, prepend=t[0])
    done = np.nonzero(s >= run.lap_length_m)[0]
    return {
        "progress_m": float(s.max()),
        "completed": bool(done.size),
        "lap_time_s": float(t[done[0]]) if done.size else None,
        "off_track_s": float(spacing[off].sum()),
        "lap_length_m": run.lap_length_m,
    }


def run_metrics(run: Run, dt: float, v_max: float) -> dict[str, Any]:
    target = run.request.target(v_max)
    out: dict[str, Any] = {"target": target}
    if run.request.scenario == "course":
        out["course"] = course_metrics(run)
    for key, samples in (("operator", run.operator_samples), ("vehicle", run.vehicle_samples)):
        m = _metrics(samples, run.request.duration_s, dt, target)
        out[key] = (
            None
            if m is None
            else {
                k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                for k, v in m.as_dict().items()
            }
        )
    return out


class RunRegistry:
    """Runs by id; one runs at a time."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._runs: dict[str, Run] = {}
        self._ids = itertools.count(1)
        self.active: Run | None = None

    def new_id(self) -> str:
        return f"run-{next(self._ids)}"

    def add(self, run: Run) -> None:
        with self._lock:
            self._runs[run.id] = run
            self.active = run

    def get(self, run_id: str) -> Run | None:
        with self._lock:
            return self._runs.get(run_id)

    def all(self) -> list[Run]:
        with self._lock:
            return list(self._runs.values())
