"""The lap harness: the driver model drives the vehicle model around the shipped tracks, with no
delay and with a pure delay of what it sees (docs/course.md)."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from teleop_core.course import CourseCase, LapRun, drive_lap
from teleop_core.driver import DriverBatch, DriverParams, delay_margin_s, lookahead_m, speed_target
from teleop_core.track import SHIPPED, Track, load_track
from teleop_core.vehicle import VehicleParams

DT = 0.01
BIG_DELAY_S = 1.0
TRACKS = sorted(SHIPPED)


@functools.cache
def run(name: str) -> tuple[Track, LapRun]:
    """Zero delay (case 0) and a 1 s pure delay (case 1) on one track, in one batch."""
    track = load_track(name)
    cases = [CourseCase(), CourseCase(delay_s=BIG_DELAY_S)]
    return track, drive_lap(track, cases, dt=DT, time_limit_s=60.0, record_every=1)


def speed_profile(track: Track, p: DriverParams) -> np.ndarray:
    """The driver's own speed target along the centreline every 5 cm, at the look-ahead and
    braking lead of full speed (the longest preview: the lowest target)."""
    s = np.arange(0.0, track.length, 0.05)
    b = DriverBatch.of([p] * len(s))
    v = np.full(len(s), p.max_speed_mps)
    return speed_target(b, track, s, lookahead_m(b, v), v)


def loop_delay_s(p: DriverParams, v: VehicleParams, network_s: float) -> float:
    """Everything between what the car does and the driver's answer reaching the wheels: the
    network delay, the reaction time and (as a delay) the steering actuator's lag."""
    return network_s + p.reaction_s + v.steer_time_constant_s


@pytest.mark.parametrize("name", TRACKS)
def test_zero_delay_lap_on_track_at_the_planned_pace(name: str) -> None:
    track, lap = run(name)
    p, v = DriverParams(), VehicleParams()
    # Physics first: pure pursuit's lateral loop is stable at every speed the driver plans.
    assert loop_delay_s(p, v, 0.0) < float(delay_margin_s(DriverBatch.of([p]), p.max_speed_mps)[0])
    m = lap.metrics.case(0)
    assert m["completed"]
    assert m["off_track_s"] == 0.0
    half = float(np.minimum(track.w_left, track.w_right).min())
    assert m["lateral_max_m"] < half - 0.15
    # The lap takes the time of the driver's speed plan over the centreline, within 10%
    # (it starts from rest and cuts corners a little).
    planned = float(np.sum(0.05 / speed_profile(track, p)))
    assert 0.9 * planned < m["lap_time_s"] < 1.1 * planned
    assert m["heading_rms_rad"] < 0.1


@pytest.mark.parametrize("name", TRACKS)
def test_zero_delay_lap_keeps_the_planned_limits(name: str) -> None:
    """The driver plans for a lateral acceleration and a top speed; the closed loop (reaction,
    speed lag, steering lag) keeps them within 20% and 5%: the braking lead works."""
    _, lap = run(name)
    p = DriverParams()
    act = lap.active[:, 0]
    v = lap.speed[act, 0]
    yaw_rate = np.diff(lap.pose[act, 0, 2]) / np.diff(lap.t[act])
    assert np.abs(v[1:] * yaw_rate).max() < 1.2 * p.lateral_accel_mps2
    assert v.max() < 1.05 * p.max_speed_mps


@pytest.mark.parametrize("name", TRACKS)
def test_big_pure_delay_without_prediction_leaves_the_track(name: str) -> None:
    """At 1 s the loop delay exceeds pure pursuit's delay margin at every speed the driver
    plans on the track (its slowest is where the margin is largest): the lateral loop is
    unstable, so the car weaves off the track (or is lost, or runs out of time)."""
    track, lap = run(name)
    p, v = DriverParams(), VehicleParams()
    v_slowest = float(speed_profile(track, p).min())
    margin = float(delay_margin_s(DriverBatch.of([p]), v_slowest)[0])
    assert loop_delay_s(p, v, BIG_DELAY_S) > margin
    m0, m1 = lap.metrics.case(0), lap.metrics.case(1)
    assert (not m1["completed"]) or m1["off_track_s"] > 0
    assert m1["lateral_max_m"] > 2 * m0["lateral_max_m"]
    assert m1["lateral_rms_m"] > 2 * m0["lateral_rms_m"]


@pytest.mark.parametrize("name", TRACKS)
def test_metrics_are_consistent_with_the_traces(name: str) -> None:
    """Including progress that never falls back, through the figure-eight's crossing too."""
    track, lap = run(name)
    m = lap.metrics
    for i in range(2):
        assert m.lateral_rms_m[i] <= m.lateral_max_m[i]
        assert math.isnan(m.lap_time_s[i]) == (not m.completed[i])
    act = lap.active[:, 0]
    assert (np.diff(lap.progress[act, 0]) > -1e-9).all()
    assert lap.progress[-1, 0] >= track.length
    assert np.abs(lap.lateral[act, 0]).max() <= m.lateral_max_m[0] + 1e-12
    assert np.abs(lap.command).max() <= 1.0
    assert lap.pose.shape == (len(lap.t), 2, 3)


def test_a_case_alone_equals_the_same_case_in_a_batch() -> None:
    track, lap = run("oval")
    alone = drive_lap(track, [CourseCase()], dt=DT, time_limit_s=60.0).metrics.case(0)
    assert alone == lap.metrics.case(0)


def test_step_size_does_not_change_the_lap() -> None:
    """The live loops' 5 ms step and the 10 ms of these tests give the same lap to 2%."""
    track, lap = run("oval")
    fine = drive_lap(track, [CourseCase()], dt=0.005, time_limit_s=60.0).metrics.case(0)
    assert fine["completed"]
    assert fine["lap_time_s"] == pytest.approx(lap.metrics.case(0)["lap_time_s"], rel=0.02)


def test_time_limit_stops_an_unfinished_lap() -> None:
    track = load_track("oval")
    lap = drive_lap(track, [CourseCase()], dt=DT, time_limit_s=3.0)
    assert not lap.metrics.completed[0] and math.isnan(lap.metrics.lap_time_s[0])
    assert lap.t[-1] <= 3.0 + DT


def test_bad_arguments_are_refused() -> None:
    track = load_track("oval")
    with pytest.raises(ValueError, match="require 0 <= delay_s"):
        CourseCase(delay_s=-0.1)
    with pytest.raises(ValueError, match="require at least one case"):
        drive_lap(track, [])
    with pytest.raises(ValueError, match="require dt > 0"):
        drive_lap(track, [CourseCase()], dt=0.0)
