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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from teleop_core.driver import Driver, DriverBatch, DriverParams
from teleop_core.law import servo_plant_steps, vehicle_rows
from teleop_core.modes import Encoder
from teleop_core.params import LOOP_RATE_HZ
from teleop_core.sim import CaseOutcome, ClosedLoop, SimCase, outcomes_of
from teleop_core.track import Track, load_track, project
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


def lap_metrics(
    lap_time: Array,
    completed: BoolArray,
    n_active: Array,
    sum_lat2: Array,
    max_lat: Array,
    off_track_s: Array,
    sum_head2: Array,
) -> LapMetrics:
    """The lap metrics from a run's per-case sums over the ``n_active`` samples it drove."""
    n = np.maximum(n_active, 1)
    return LapMetrics(
        lap_time_s=lap_time,
        completed=completed,
        lateral_rms_m=np.sqrt(sum_lat2 / n),
        lateral_max_m=max_lat,
        off_track_s=off_track_s,
        heading_rms_rad=np.sqrt(sum_head2 / n),
    )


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

    metrics = lap_metrics(
        lap_time, completed, n_active, sum_lat2, max_lat, off_steps * dt, sum_head2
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


# ------------------------------------------------------------------------------------------
# the bench's course scenario: the same models through each mode's law and channel

DRIVER_PERIOD_S = 1.0 / LOOP_RATE_HZ.default
"""The driver model and the projection run at the live loops' period (a human does not act at
1 kHz); the law, the link and the plant run at the case's ``dt_s`` with the command held."""
RECORD_PERIOD_S = 0.05
"""The driven paths are recorded this often."""
MARGIN_M = 0.15
"""The car's half width for the off-track test, m (an F1TENTH chassis is about 0.3 m wide)."""
ABANDON_M = 5.0
"""A case whose car is further than this from the centreline is lost, m."""


@dataclass
class CoursePath:
    """One course case's recorded run every :data:`RECORD_PERIOD_S`: ``t`` ``(T,)`` s; ``pose``
    and ``seen`` ``(T, 3)`` the car's true pose and the pose the driver saw [x m, y m, rad];
    ``progress``, ``lateral`` ``(T,)`` m; ``active`` ``(T,)`` the case was still driving."""

    t: Array
    pose: Array
    seen: Array
    progress: Array
    lateral: Array
    active: BoolArray


@dataclass
class CourseResult:
    """A course case's lap metrics (:meth:`LapMetrics.case`) and its path."""

    metrics: dict[str, float | bool]
    path: CoursePath
    lap_length_m: float


def steering_is_yaw_rate(case: SimCase) -> bool:
    """In the matched wave modes the steering channel's servo integrates until the port's DC
    relation holds, ``y_r = b_steering · x_o``: the steering command is a yaw-rate demand
    (rad/s per unit), as the speed command is a speed demand. Elsewhere (raw, the reflecting
    encoder) it is the steering angle, ``δ = x_r δ_max``."""
    return case.mode.uses_waves and case.encoder is Encoder.MATCHED


def simulate_course(
    cases: Sequence[SimCase], progress: Callable[[int], None] | None = None
) -> list[CaseOutcome]:
    """Run course cases (one ``dt_s``) as one batch: every :data:`DRIVER_PERIOD_S` the driver
    of each case acts on what its mode shows it (:mod:`teleop_core.seen`: the car's pose as
    received, or Smith-corrected) and on the speed feedback ``y_o``, and its command is held
    through the law's steps until the next; the car's true pose is projected on its track for
    the lap metrics. Stops when every case has completed, been lost or reached its
    ``duration_s`` (the time limit)."""
    if not cases or any(c.scenario != "course" for c in cases):
        raise ValueError("require course cases")
    loop = ClosedLoop(cases)
    dt, B = loop.dt, loop.batch
    hold = max(1, round(DRIVER_PERIOD_S / dt))
    period = hold * dt
    tracks: dict[str, Track] = {}
    groups: dict[str, list[int]] = {}
    for i, c in enumerate(cases):
        tracks.setdefault(c.track, load_track(c.track))
        groups.setdefault(c.track, []).append(i)
    idx = {k: np.array(v) for k, v in groups.items()}
    drivers = {
        k: Driver(DriverBatch.of([cases[i].driver for i in v]), tracks[k], period)
        for k, v in groups.items()
    }
    for key, d in drivers.items():
        p = loop.seen.seen[idx[key]]
        d.reset(Pose(p[:, 0], p[:, 1], p[:, 2]), s0=np.zeros(len(idx[key])))
    yaw_cmd = np.array([steering_is_yaw_rate(c) for c in cases])
    b_steer = loop.b[:, 1]
    max_steer = np.array([c.driver.max_steer_rad for c in cases])
    wheelbase = np.array([c.driver.wheelbase_m for c in cases])
    length = np.array([tracks[c.track].length for c in cases])
    limit = np.array([round(c.duration_s / period) for c in cases])

    s_true = np.zeros(B)
    active = np.ones(B, dtype=bool)
    completed = np.zeros(B, dtype=bool)
    lap_time = np.full(B, np.nan)
    n_active, sum_lat2, max_lat = np.zeros(B), np.zeros(B), np.zeros(B)
    sum_head2, off_ticks = np.zeros(B), np.zeros(B)
    lateral = np.zeros(B)
    rec: dict[str, list[Array]] = {k: [] for k in ("t", "pose", "seen", "s", "lat", "act")}
    every = max(1, round(RECORD_PERIOD_S / period))
    x_o = np.zeros((B, 2))
    tick = 0
    while active.any():
        seen = loop.seen.seen
        v_seen = loop.obs.y_o[:, 0]
        for key, d in drivers.items():
            ii = idx[key]
            x_o[ii] = d.step(Pose(seen[ii, 0], seen[ii, 1], seen[ii, 2]), v_seen[ii])
        # the pure-pursuit arc's yaw rate at the seen speed, where the command is a yaw rate
        curvature = np.tan(x_o[:, 1] * max_steer) / wheelbase
        x_o[:, 1] = np.where(yaw_cmd, np.clip(v_seen * curvature / b_steer, -1.0, 1.0), x_o[:, 1])
        if tick % every == 0:
            rec["t"].append(np.array(loop.n * dt))
            rec["pose"].append(loop.pose.copy())
            rec["seen"].append(seen.copy())
            rec["s"].append(s_true.copy())
            rec["lat"].append(lateral.copy())
            rec["act"].append(active.copy())
        loop.advance(hold, x_o)
        if progress is not None:
            progress(hold)
        tick += 1
        for key, ii in idx.items():
            p = loop.pose[ii]
            proj = project(
                tracks[key], p[:, 0], p[:, 1], p[:, 2], s_prev=s_true[ii], margin_m=MARGIN_M
            )
            s_true[ii] = proj.s
            lateral[ii] = proj.lateral
            sum_head2[ii] += np.where(active[ii], proj.heading_error**2, 0.0)
            off_ticks[ii] += active[ii] & proj.off_track
        lat = np.abs(lateral)
        n_active += active
        sum_lat2 += np.where(active, lat**2, 0.0)
        max_lat = np.where(active, np.maximum(max_lat, lat), max_lat)
        done = active & (s_true >= length)
        lap_time = np.where(done, tick * period, lap_time)
        completed |= done
        active &= ~(done | (lat > ABANDON_M) | (tick >= limit))
    rec["t"].append(np.array(loop.n * dt))
    rec["pose"].append(loop.pose.copy())
    rec["seen"].append(loop.seen.seen.copy())
    rec["s"].append(s_true.copy())
    rec["lat"].append(lateral.copy())
    rec["act"].append(active.copy())

    metrics = lap_metrics(
        lap_time, completed, n_active, sum_lat2, max_lat, off_ticks * period, sum_head2
    )
    arr = {key: np.array(v) for key, v in rec.items()}
    n_run = np.minimum(loop.n_steps, np.maximum(n_active.astype(np.int64) * hold, 1))
    outcomes = outcomes_of(loop, n_run)
    for i, o in enumerate(outcomes):
        o.course = CourseResult(
            metrics=metrics.case(i),
            path=CoursePath(
                t=arr["t"],
                pose=arr["pose"][:, i],
                seen=arr["seen"][:, i],
                progress=arr["s"][:, i],
                lateral=arr["lat"][:, i],
                active=arr["act"][:, i].astype(bool),
            ),
            lap_length_m=float(length[i]),
        )
    return outcomes
