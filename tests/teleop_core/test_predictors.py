"""Minimum-jerk profile, bounded MJ predictor and its baselines."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.operators import ManeuverParams, maneuver_command
from teleop_core.predictors import (
    HoldPredictor,
    LinearPredictor,
    MinimumJerkPredictor,
    min_jerk,
    min_jerk_profile,
)


def test_profile_boundary_conditions() -> None:
    h = 1e-5
    s = min_jerk_profile
    assert s(0.0) == 0.0 and s(1.0) == 1.0 and np.isclose(s(0.5), 0.5)
    for g in (0.0, 1.0):
        velocity = (s(g + h) - s(g - h)) / (2 * h)
        accel = (s(g + h) - 2 * s(g) + s(g - h)) / h**2
        assert abs(velocity) < 1e-8 and abs(accel) < 1e-3
    # the paper's literal extrapolation explodes past gamma = 1
    assert np.isclose(s(2.0), 32.0) and np.isclose(s(3.0), 513.0)


def test_min_jerk_is_clamped_outside_the_interval() -> None:
    assert min_jerk(0.2, 0.7, 1.0, 2.0, 5.0) == 0.7
    assert min_jerk(0.2, 0.7, 1.0, 2.0, 0.0) == 0.2


def _drive(pred: HoldPredictor, x: np.ndarray, dt: float, delay_steps: int) -> np.ndarray:
    out = np.zeros_like(x)
    for n in range(x.size):
        k = n - delay_steps
        if k >= 0:
            pred.observe(np.array([True]), np.array([k * dt]), np.array([[x[k]]]))
        out[n] = pred.predict(np.array([n * dt]))[0, 0]
    return out


def test_mj_predicts_a_minimum_jerk_movement() -> None:
    dt, delay = 0.001, 250
    t = np.arange(4000) * dt
    x = min_jerk(0.0, 0.6, 1.0, 2.0, t)
    mj = _drive(MinimumJerkPredictor(1, 1, 1.0), x, dt, delay)
    hold = _drive(HoldPredictor(1, 1, 1.0), x, dt, delay)
    late = (t > 1.6) & (t < 2.3)  # most of the movement has been seen
    assert np.abs(mj - x)[late].max() < 0.25 * np.abs(hold - x)[late].max()
    assert np.sqrt(np.mean((mj - x) ** 2)) < 0.5 * np.sqrt(np.mean((hold - x) ** 2))


def test_mj_holds_at_rest_and_after_a_jump() -> None:
    dt = 0.001
    x = np.r_[np.zeros(500), np.full(1500, 0.4)]
    out = _drive(MinimumJerkPredictor(1, 1, 1.0), x, dt, 100)
    assert np.all(out[:600] == 0.0)
    assert np.allclose(out[700:], 0.4)


def test_linear_extrapolates_a_ramp() -> None:
    dt = 0.001
    x = np.linspace(0, 0.5, 2000)
    out = _drive(LinearPredictor(1, 1, 1.0), x, dt, 100)
    assert np.allclose(out[300:], x[300:], atol=1e-9)


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([0.1, 0.5, 1.0]))
def test_predictions_stay_in_range(seed: int, delay: float) -> None:
    dt = 0.002
    x = maneuver_command(8.0, dt, ManeuverParams(max_amplitude=1.0), np.random.default_rng(seed))
    for cls in (LinearPredictor, MinimumJerkPredictor):
        out = _drive(cls(1, 1, 1.0), x, dt, round(delay / dt))
        assert np.all(np.abs(out) <= 1.0 + 1e-12)


def test_mj_beats_hold_on_random_maneuvers() -> None:
    dt = 0.001
    x = maneuver_command(15.0, dt, ManeuverParams(), np.random.default_rng(5))
    for delay in (0.1, 0.5):
        n = round(delay / dt)
        mj = _drive(MinimumJerkPredictor(1, 1, 1.0), x, dt, n)
        hold = _drive(HoldPredictor(1, 1, 1.0), x, dt, n)
        assert np.sqrt(np.mean((mj - x) ** 2)) < 0.9 * np.sqrt(np.mean((hold - x) ** 2))


def test_a_deferred_fit_is_the_same_fit_used_one_sample_later() -> None:
    """``defer_fit`` (the vehicle's live loop): observe() takes the newest value at once but
    fits only at fit_pending(); the fits are bit-identical to the immediate ones, and a
    prediction made between the two uses the previous fit."""
    now_fit = MinimumJerkPredictor(1, 1, 1.0)
    later = MinimumJerkPredictor(1, 1, 1.0, defer_fit=True)
    t = np.arange(0.0, 1.5, 0.005)
    x = np.where(t < 0.3, 0.0, min_jerk(0.0, 0.8, 0.3, 1.1, t))
    fits = 0
    for k, (tk, xk) in enumerate(zip(t, x, strict=True)):
        new, stamp, value = np.array([True]), np.array([tk]), np.array([[xk]])
        previous = (later.fit_a.copy(), later.fit_t0.copy(), later.fit_d.copy())
        now_fit.observe(new, stamp, value)
        later.observe(new, stamp, value)
        assert np.array_equal(later.latest_x, now_fit.latest_x)
        assert np.array_equal(
            np.stack([later.fit_a, later.fit_t0, later.fit_d]), np.stack(previous)
        )
        later.fit_pending()
        for name in ("fit_a", "fit_t0", "fit_d", "moving"):
            assert np.array_equal(getattr(later, name), getattr(now_fit, name)), (k, name)
        fits += int(now_fit.moving.any())
        h = tk + 0.5
        assert np.array_equal(later.predict(np.array([h])), now_fit.predict(np.array([h])))
    assert fits > 50  # the movement was fitted, not held


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31))
def test_every_fit_stays_inside_the_searched_ranges(seed: int) -> None:
    """The local rounds move around the best coarse pair but never out of the ranges MATH.md
    names: start at most ``max_lead_s`` before the origin and not after it, duration in
    ``[min_duration_s, max_duration_s]``."""
    dt = 0.002
    x = maneuver_command(6.0, dt, ManeuverParams(max_amplitude=1.0), np.random.default_rng(seed))
    pred = MinimumJerkPredictor(1, 1, 1.0)
    fitted = 0
    for k, xk in enumerate(x):
        pred.observe(np.array([True]), np.array([k * dt]), np.array([[xk]]))
        if pred.moving[0, 0]:
            fitted += 1
            t1, t0, d = pred.origin_t[0, 0], pred.fit_t0[0, 0], pred.fit_d[0, 0]
            assert t1 - pred.max_lead_s - 1e-12 <= t0 <= t1, (k, t0, t1)
            assert pred.min_duration_s <= d <= pred.max_duration_s, (k, d)
    assert fitted > 100  # the maneuver was fitted, not held
