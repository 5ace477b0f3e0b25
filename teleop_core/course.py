"""A lap harness for the course models: the driver model drives the vehicle model around a track
with no network in between, optionally seeing the car a pure delay late (docs/course.md).

This tests the track, world and driver models together; it is not the bench's ``course``
scenario (that runs the same models through the ports, predictors and channel of each mode).

Each tick, for ``B`` cases at once:

1. the car's measurement ``(speed, yaw rate)`` (:func:`teleop_core.vehicle.yaw_rate`);
2. what the driver sees: the car's pose and speed ``delay_s`` ago (a ring buffer, exact to the
   step; before that the start pose at rest);
3. the driver's command (:class:`teleop_core.driver.Driver`), applied to the vehicle with the
   proportional servo (``x_r = x_o``: no wave port, ``s = v_max x_r``, ``σ = x_r``);
4. pose and vehicle advanced by the same explicit Euler step (:mod:`teleop_core.world`);
5. the true pose projected on the track for the metrics.

A lap starts at rest at ``s = 0`` on the centreline, heading along it, and is complete when the
true progress reaches the track's length. A case is stopped when it completes, when its car is
further than ``abandon_m`` from the centreline (lost: the projection is no longer meaningful), or
at ``time_limit_s``. Metrics are over the driven time of each case.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from teleop_core.driver import Driver, DriverBatch, DriverParams
from teleop_core.law import servo_plant_steps, vehicle_rows
from teleop_core.track import Track, project
from teleop_core.vehicle import VehicleBatch, VehicleParams, yaw_rate
from teleop_core.world import Pose, pose_step

Array = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class CourseCase:
    """One case: the driver, the car and the pure delay of what the driver sees (s, >= 0)."""

    driver: DriverParams = field(default_factory=DriverParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delay_s) and 0 <= self.delay_s <= 10):
            raise ValueError(f"require 0 <= delay_s <= 10, got {self.delay_s!r}")


@dataclass(frozen=True)
class LapMetrics:
    """Per case, each ``(B,)``.

    ``lap_time_s``: time to complete the lap, s (NaN if not completed); ``completed``: the lap
    was completed before the time limit without the car being lost; ``lateral_rms_m`` and
    ``lateral_max_m``: RMS and largest absolute distance of the car from the centreline, m;
    ``off_track_s``: time spent beyond the track's edges (less the car's half width), s;
    ``heading_rms_rad``: RMS of heading minus centreline heading, rad.
    """

    lap_time_s: Array
    completed: BoolArray
    lateral_rms_m: Array
    lateral_max_m: Array
    off_track_s: Array
    heading_rms_rad: Array

    def case(self, i: int) -> dict[str, float | bool]:
        """Case ``i``'s metrics as a plain dict (JSON-ready; NaN lap time as ``nan``)."""
        return {
            "lap_time_s": float(self.lap_time_s[i]),
            "completed": bool(self.completed[i]),
            "lateral_rms_m": float(self.lateral_rms_m[i]),
            "lateral_max_m": float(self.lateral_max_m[i]),
            "off_track_s": float(self.off_track_s[i]),
            "heading_rms_rad": float(self.heading_rms_rad[i]),
        }


@dataclass(frozen=True)
class LapRun:
    """A run's metrics and its recorded traces: ``t`` ``(T,)`` s; ``pose`` ``(T, B, 3)``
    [x m, y m, heading rad]; ``speed``, ``progress``, ``lateral`` ``(T, B)`` (m/s, m, m);
    ``command`` ``(T, B, 2)`` normalized; ``active`` ``(T, B)`` the case was still driving."""

    metrics: LapMetrics
    t: Array
    pose: Array
    speed: Array
    progress: Array
    lateral: Array
    command: Array
    active: BoolArray


def drive_lap(
    track: Track,
    cases: Sequence[CourseCase],
    dt: float = 0.005,
    time_limit_s: float = 90.0,
    margin_m: float = 0.15,
    abandon_m: float = 5.0,
    record_every: int = 10,
) -> LapRun:
    """Drive one lap of ``track`` for every case at once; see the module docstring.

    ``dt`` s (the live loops' 5 ms by default), ``margin_m`` the car's half width for the
    off-track test (m; an F1TENTH chassis is about 0.3 m wide), ``record_every`` the trace
    decimation in steps (the last step is always recorded).
    """
    if not cases:
        raise ValueError("require at least one case")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"require dt > 0, got {dt!r}")
    if not (math.isfinite(time_limit_s) and time_limit_s > 0):
        raise ValueError(f"require time_limit_s > 0, got {time_limit_s!r}")
    if record_every < 1:
        raise ValueError("require record_every >= 1")
    b = len(cases)
    rows = np.arange(b)
    vehicles = VehicleBatch.of([c.vehicle for c in cases])
    rows_v = vehicle_rows(vehicles)
    # the law's servo (proportional: no waves here) and plant, as the car runs them
    setpoint, integral = np.zeros((b, 2)), np.zeros((b, 2))
    speed, steer = np.zeros(b), np.zeros(b)
    proportional = np.zeros(b, dtype=bool)
    driver = Driver(DriverBatch.of([c.driver for c in cases]), track, dt)
    start = track.point_at(np.zeros(b))
    pose = Pose(start[:, 0].copy(), start[:, 1].copy(), track.heading_at(np.zeros(b)))
    driver.reset(pose, s0=np.zeros(b))

    delay_steps = np.rint(np.array([c.delay_s for c in cases]) / dt).astype(np.int64)
    size = int(delay_steps.max()) + 1
    seen_buf = np.broadcast_to(
        np.stack([pose.x, pose.y, pose.heading, np.zeros(b)], axis=-1)[:, None, :], (b, size, 4)
    ).copy()
    head = 0

    s_true = np.zeros(b)
    active = np.ones(b, dtype=bool)
    completed = np.zeros(b, dtype=bool)
    lap_time = np.full(b, np.nan)
    n_active = np.zeros(b)
    sum_lat2 = np.zeros(b)
    max_lat = np.zeros(b)
    sum_head2 = np.zeros(b)
    off_steps = np.zeros(b)
    rec: dict[str, list[Array]] = {k: [] for k in ("t", "pose", "speed", "s", "lat", "cmd", "act")}

    steps = math.ceil(time_limit_s / dt)
    for k in range(steps):
        y = np.stack([speed, yaw_rate(speed, steer, vehicles.wheelbase_m)], axis=-1)
        seen_buf[:, head] = np.stack([pose.x, pose.y, pose.heading, y[:, 0]], axis=-1)
        seen = seen_buf[rows, (head - delay_steps) % size]
        head = (head + 1) % size
        cmd = driver.step(Pose(seen[:, 0], seen[:, 1], seen[:, 2]), seen[:, 3])
        pose = pose_step(pose, y[:, 0], y[:, 1], dt)
        servo_plant_steps(
            setpoint, integral, speed, steer, np.ascontiguousarray(cmd), rows_v, proportional, dt
        )

        proj = project(track, pose.x, pose.y, pose.heading, s_prev=s_true, margin_m=margin_m)
        s_true = proj.s
        lat = np.abs(proj.lateral)
        n_active += active
        sum_lat2 += np.where(active, lat**2, 0.0)
        max_lat = np.where(active, np.maximum(max_lat, lat), max_lat)
        sum_head2 += np.where(active, proj.heading_error**2, 0.0)
        off_steps += active & proj.off_track
        done = active & (s_true >= track.length)
        lap_time = np.where(done, (k + 1) * dt, lap_time)
        completed |= done
        lost = active & (lat > abandon_m)
        active &= ~(done | lost)

        last = k == steps - 1 or not active.any()
        if k % record_every == 0 or last:
            rec["t"].append(np.array((k + 1) * dt))
            rec["pose"].append(pose.as_array())
            rec["speed"].append(y[:, 0].copy())
            rec["s"].append(s_true.copy())
            rec["lat"].append(proj.lateral.copy())
            rec["cmd"].append(cmd.copy())
            rec["act"].append(active.copy())
        if last:
            break

    n = np.maximum(n_active, 1)
    metrics = LapMetrics(
        lap_time_s=lap_time,
        completed=completed,
        lateral_rms_m=np.sqrt(sum_lat2 / n),
        lateral_max_m=max_lat,
        off_track_s=off_steps * dt,
        heading_rms_rad=np.sqrt(sum_head2 / n),
    )
    return LapRun(
        metrics=metrics,
        t=np.array(rec["t"]),
        pose=np.array(rec["pose"]),
        speed=np.array(rec["speed"]),
        progress=np.array(rec["s"]),
        lateral=np.array(rec["lat"]),
        command=np.array(rec["cmd"]),
        active=np.array(rec["act"]),
    )
