"""The steering driver model (docs/course.md) and the pose integration it drives."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.driver import (
    PREVIEW_SAMPLES,
    Driver,
    DriverBatch,
    DriverParams,
    delay_margin_s,
    lookahead_m,
    pure_pursuit_steer,
    speed_target,
)
from teleop_core.track import oval
from teleop_core.world import Pose, integrate_path, pose_between, pose_compose, pose_step

OVAL = oval()


def batch(**kw: float) -> DriverBatch:
    return DriverBatch.of([DriverParams(**kw)])


# --- parameters --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("lookahead_min_m", 0.0),
        ("lookahead_time_s", -0.1),
        ("lateral_accel_mps2", 0.0),
        ("reaction_s", 3.5),
        ("steer_rate_per_s", math.inf),
        ("speed_kp", math.nan),
        ("max_steer_rad", 2.0),
    ],
)
def test_params_out_of_bounds_are_refused(name: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"require .*{name}"):
        DriverParams(**{name: value})


def test_params_min_speed_above_max_refused() -> None:
    with pytest.raises(ValueError, match="require min_speed_mps <= max_speed_mps"):
        DriverParams(min_speed_mps=4.0, max_speed_mps=3.0)


def test_batch_columns() -> None:
    b = DriverBatch.of([DriverParams(), DriverParams(reaction_s=0.5)])
    assert len(b) == 2
    np.testing.assert_array_equal(b.reaction_s, [DriverParams().reaction_s, 0.5])
    assert {f.name for f in dataclasses.fields(DriverBatch)} == {
        f.name for f in dataclasses.fields(DriverParams)
    }
    with pytest.raises(ValueError, match="require at least one driver"):
        DriverBatch.of([])


# --- pure pursuit ------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(st.floats(1.0, 50.0), st.floats(0.05, 1.5), st.booleans(), st.floats(-math.pi, math.pi))
def test_pure_pursuit_is_exact_on_an_arc(radius: float, arc: float, left: bool, rot: float) -> None:
    """Coulter 1992: the arc through the goal, tangent to the heading, has curvature
    ``2 y_g / d²``; for a car on a circle aimed at a point of the same circle that is the circle,
    so ``δ = atan(L / R)`` whatever the look-ahead (and the frame's orientation)."""
    p = batch(max_steer_rad=1.5)
    sign = 1.0 if left else -1.0
    # Car at the origin heading +x; circle centre at (0, ±R).
    phi = arc  # angle swept to the goal
    goal = np.array([radius * math.sin(phi), sign * radius * (1 - math.cos(phi))])
    c, s = math.cos(rot), math.sin(rot)
    goal_w = np.array([[c * goal[0] - s * goal[1], s * goal[0] + c * goal[1]]])
    delta = pure_pursuit_steer(p, Pose.of(0.0, 0.0, rot), goal_w)
    assert delta[0] == pytest.approx(sign * math.atan(0.33 / radius), rel=1e-9, abs=1e-12)


def test_pure_pursuit_signs_and_clip() -> None:
    p = batch()
    pose = Pose.of(0.0, 0.0, 0.0)
    assert pure_pursuit_steer(p, pose, [[5.0, 0.0]])[0] == 0.0
    assert pure_pursuit_steer(p, pose, [[5.0, 1.0]])[0] > 0
    assert pure_pursuit_steer(p, pose, [[5.0, -1.0]])[0] < 0
    assert pure_pursuit_steer(p, pose, [[0.0, -0.2]])[0] == -DriverParams().max_steer_rad


def test_lookahead_grows_with_speed() -> None:
    p = batch(lookahead_min_m=1.2, lookahead_time_s=0.7)
    np.testing.assert_allclose(lookahead_m(p, [0.0, 2.0, -1.0]), [1.2, 2.6, 1.2])


# --- speed target ------------------------------------------------------------------------------


@pytest.mark.parametrize("lead_s", [0.0, 0.7])
def test_speed_target_on_straight_arc_and_before_the_arc(lead_s: float) -> None:
    """On the oval (arcs of radius 6 m after 10 m of straight from the start): the arc's limit
    ``sqrt(a_lat R)`` on the arc, and before it the braking envelope
    ``sqrt(a_lat R + 2 decel (d - lead))``, d the distance to the arc and ``lead = lead_s v``,
    up to one preview sample."""
    a_lat, decel, vmax, r, v = 2.0, 1.5, 6.0, 6.0, 3.0
    p = DriverBatch.of(
        [
            DriverParams(
                lateral_accel_mps2=a_lat, decel_mps2=decel, max_speed_mps=vmax, brake_lead_s=lead_s
            )
        ]
    )
    ld, lead = 2.0, lead_s * v
    horizon = ld + lead + vmax**2 / (2 * decel)
    on_arc = 10.0 + 0.5 * math.pi * r
    v_arc = speed_target(p, OVAL, [on_arc], [ld], [v])[0]
    assert v_arc == pytest.approx(math.sqrt(a_lat * r), rel=1e-3)
    for d in (1.0, 3.0, 6.0):
        target = speed_target(p, OVAL, [10.0 - d], [ld], [v])[0]
        # the polygon's curvature is 1e-5 above 1/R (chord), hence the factor
        lo = (1 - 1e-4) * math.sqrt(a_lat * r + 2 * decel * max(d - lead - 0.1, 0.0))
        # one preview sample, plus the vertex over which the curvature ramps into the arc
        hi = math.sqrt(
            a_lat * r + 2 * decel * max(d - lead + horizon / (PREVIEW_SAMPLES - 1) + 0.2, 0)
        )
        assert lo <= target <= hi
    # Far from any turn and well within braking distance: the straight's speed.
    long_oval = oval(straight_m=80.0)
    assert speed_target(p, long_oval, [1.0], [ld], [v])[0] == vmax


def test_speed_target_floor() -> None:
    p = batch(lateral_accel_mps2=0.1, min_speed_mps=1.5)
    assert speed_target(p, OVAL, [20.0], [1.0], [2.0])[0] == 1.5


# --- the delay margin --------------------------------------------------------------------------


@settings(max_examples=30, deadline=None)
@given(st.floats(0.5, 8.0), st.floats(0.2, 5.0), st.floats(0.0, 2.0))
def test_delay_margin_is_where_the_linear_loop_loses_stability(
    v: float, lmin: float, ltime: float
) -> None:
    """The linearized lateral loop ``ë = -ω_n² e(t-τ) - 2ζω_n ė(t-τ)`` simulated with the
    margin's delay ×0.8 decays and ×1.25 grows (the margin is where it neither decays nor
    grows)."""
    p = batch(lookahead_min_m=lmin, lookahead_time_s=ltime)
    tau = float(delay_margin_s(p, v)[0])
    ld = float(lookahead_m(p, v)[0])
    wn, two_zeta_wn = math.sqrt(2) * v / ld, 2 * v / ld
    for factor, grows in ((0.8, False), (1.25, True)):
        dt = min(tau, 1 / wn) / 200
        n_delay = round(factor * tau / dt)
        steps = round(40 / (wn * dt))
        e = np.zeros(steps)
        de = np.zeros(steps)
        e[: n_delay + 1] = 1e-3
        for k in range(n_delay, steps - 1):
            acc = -(wn**2) * e[k - n_delay] - two_zeta_wn * de[k - n_delay]
            de[k + 1] = de[k] + acc * dt
            e[k + 1] = e[k] + de[k + 1] * dt
        first, last = np.abs(e[: steps // 4]).max(), np.abs(e[-steps // 4 :]).max()
        assert (last > first) == grows


# --- the driver's dynamics ---------------------------------------------------------------------


def drive_seen_sequence(driver: Driver, steps: int) -> np.ndarray:
    """Feed the driver a seen car moving along the oval's first straight at 3 m/s with a lateral
    drift, so that both channels change over time."""
    out = []
    for k in range(steps):
        t = k * driver.dt
        seen = Pose.of(3.0 * t, -6.0 + 0.4 * math.sin(2 * t), 0.3 * math.cos(2 * t))
        out.append(driver.step(seen, 3.0 + math.sin(t)))
    return np.array(out)


def test_reaction_time_delays_the_decisions_exactly() -> None:
    """The command with a reaction time equals the command without one, ``reaction_s`` later
    (and zeros before): the driver acts on what it saw then."""
    dt, reaction = 0.01, 0.25
    fast = dict(steer_rate_per_s=100.0, reaction_s=0.0)
    both = Driver(
        DriverBatch.of([DriverParams(**fast), DriverParams(**(fast | {"reaction_s": reaction}))]),
        OVAL,
        dt,
    )
    both.reset(Pose.of(0.0, -6.0, 0.0, batch=2))
    out = drive_seen_sequence(both, 300)
    n = round(reaction / dt)
    np.testing.assert_array_equal(out[:n, 1], 0.0)
    np.testing.assert_allclose(out[n:, 1], out[:-n, 0], atol=1e-12)
    assert np.abs(out[:, 0]).max() > 0.1


def test_steering_rate_limit_and_ranges() -> None:
    dt, rate = 0.005, 1.5
    d = Driver(batch(steer_rate_per_s=rate, reaction_s=0.0, lookahead_min_m=0.5), OVAL, dt)
    d.reset(Pose.of(0.0, -6.0, 0.0))
    # Seen car pointing far off the track: the pursuit wants full lock at once.
    cmds = np.array([d.step(Pose.of(0.0, -6.0, -1.2), 0.0) for _ in range(200)])
    steer = cmds[:, 0, 1]
    assert np.abs(np.diff(np.concatenate([[0.0], steer]))).max() <= rate * dt + 1e-12
    assert steer[-1] == pytest.approx(1.0)
    k_full = int(np.argmax(steer >= 1.0 - 1e-12))
    assert k_full == pytest.approx(1.0 / (rate * dt), abs=1)
    assert np.abs(cmds).max() <= 1.0


def test_speed_pi_conditional_integration() -> None:
    """Seen at rest with a target above what full throttle asks: the throttle saturates at 1 and
    the integral stops growing (conditional integration), so it unwinds at once when the speed
    is reached."""
    d = Driver(batch(reaction_s=0.0, speed_ki=1.0, speed_kp=0.5), OVAL, 0.01)
    d.reset(Pose.of(0.0, -6.0, 0.0))
    for _ in range(300):
        cmd = d.step(Pose.of(0.0, -6.0, 0.0), 0.0)
    assert cmd[0, 0] == 1.0
    assert d.integral[0] < 0.1


def test_driver_refuses_bad_dt() -> None:
    with pytest.raises(ValueError, match="require dt > 0"):
        Driver(batch(), OVAL, 0.0)


# --- the world ---------------------------------------------------------------------------------


def test_pose_step_circle_closes() -> None:
    """Constant speed and yaw rate: a circle of radius v/ω; explicit Euler closes it to O(dt)."""
    v, w, dt = 2.0, 0.5, 1e-4
    pose = Pose.of(0.0, 0.0, 0.0)
    steps = round(2 * math.pi / w / dt)
    path = integrate_path(pose, np.full((steps, 1), v), np.full((steps, 1), w), dt)
    assert path[-1, 0, 2] == pytest.approx(steps * dt * w, rel=1e-9)
    assert np.hypot(path[-1, 0, 0], path[-1, 0, 1]) < 1e-3
    radius = np.hypot(path[:, 0, 0], path[:, 0, 1] - v / w)
    np.testing.assert_allclose(radius, v / w, rtol=1e-3)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 50), st.integers(1, 4), st.integers(0, 2**31))
def test_integrate_path_equals_looped_pose_step(steps: int, b: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    v = rng.uniform(-2, 8, (steps, b))
    w = rng.uniform(-3, 3, (steps, b))
    pose = Pose.of(rng.normal(size=b), rng.normal(size=b), rng.normal(size=b))
    path = integrate_path(pose, v, w, 0.01)
    p = pose
    for k in range(steps):
        p = pose_step(p, v[k], w[k], 0.01)
        np.testing.assert_allclose(path[k + 1], p.as_array(), atol=1e-12)


def test_integrate_path_shapes() -> None:
    with pytest.raises(ValueError, match=r"require speed and yaw_rate of shape \(T, 2\)"):
        integrate_path(Pose.of(0, 0, 0, batch=2), np.zeros((3, 1)), np.zeros((3, 1)), 0.01)


finite = st.floats(-50.0, 50.0)


@settings(max_examples=50, deadline=None)
@given(finite, finite, finite, finite, finite, finite)
def test_pose_between_and_compose_are_inverse(
    ax: float, ay: float, ah: float, bx: float, by: float, bh: float
) -> None:
    a, b = Pose.of(ax, ay, ah), Pose.of(bx, by, bh)
    back = pose_compose(a, pose_between(a, b))
    np.testing.assert_allclose(back.as_array(), b.as_array(), atol=1e-9)
    ident = pose_between(a, a)
    np.testing.assert_allclose(ident.as_array(), 0.0, atol=1e-12)


def test_pose_between_is_in_the_first_pose_frame() -> None:
    """Heading +90°: a point 1 m up in the world is 1 m forward."""
    m = pose_between(Pose.of(1.0, 1.0, math.pi / 2), Pose.of(1.0, 2.0, math.pi))
    np.testing.assert_allclose(m.as_array(), [[1.0, 0.0, math.pi / 2]], atol=1e-12)


def test_smith_pose_correction_is_exact_for_a_perfect_model() -> None:
    """With a model that moves like the car, the corrected seen pose is the car's pose now
    (the delayed pose plus the model's motion over the delay), for any delay."""
    v, w, dt, n_delay = 3.0, 0.4, 0.01, 70
    steps = 300
    path = integrate_path(
        Pose.of(2.0, -1.0, 0.3), np.full((steps, 1), v), np.full((steps, 1), w), dt
    )
    ghost = integrate_path(
        Pose.of(0.0, 0.0, 0.0), np.full((steps, 1), v), np.full((steps, 1), w), dt
    )
    k = steps

    def at(p: np.ndarray, i: int) -> Pose:
        return Pose(p[i, :, 0], p[i, :, 1], p[i, :, 2])

    seen = pose_compose(at(path, k - n_delay), pose_between(at(ghost, k - n_delay), at(ghost, k)))
    np.testing.assert_allclose(seen.as_array(), at(path, k).as_array(), atol=1e-9)
