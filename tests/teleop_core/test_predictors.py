"""Minimum-jerk profile, bounded MJ predictor and its baselines."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import law
from teleop_core.operators import ManeuverParams, maneuver_command
from teleop_core.predictors import min_jerk, min_jerk_profile


class Predictor:
    """One element of the law's vehicle-side predictor, channel 0 driven (channel 1 at 0)."""

    def __init__(self, kind: int, scale: float = 1.0, cap_s: float = 2.0) -> None:
        one = np.ones(1, dtype=bool)
        self.p = law.VehicleLawParams(
            b=np.full((1, 2), 7.5),
            matched=one,
            wave=one,
            guard=~one,
            tank_cap=np.zeros((1, 2)),
            filter_alpha=np.zeros(1),
            tdpa=np.zeros(1, dtype=bool),
            predictor=np.array([[kind, kind]], dtype=np.int64),
            horizon_cap_s=np.array([cap_s]),
            scale=np.full((1, 2), scale),
            servo=np.zeros((1, law.N_VEHICLE_PARAMS)),
            integrating=one,
        )
        self.st = law.vehicle_state(1)
        self._out = np.zeros((1, 2))

    def observe(self, new: np.ndarray, stamp: np.ndarray, value: np.ndarray) -> None:
        v = np.zeros((1, 2))
        v[:, 0] = value[:, 0]
        law.predictor_observe(self.st, self.p, new, stamp, v)

    def predict(self, now: np.ndarray) -> np.ndarray:
        law.predictor_predict(self.st, self.p, float(now[0]), self._out)
        return self._out[:, :1].copy()


def zero_order_hold(n: int, c: int, scale: float) -> Predictor:
    return Predictor(law.PRED_ZOH, scale)


def linear(n: int, c: int, scale: float) -> Predictor:
    return Predictor(law.PRED_LINEAR, scale)


def minimum_jerk(n: int, c: int, scale: float) -> Predictor:
    return Predictor(law.PRED_MJ, scale)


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


def _drive(pred: Predictor, x: np.ndarray, dt: float, delay_steps: int) -> np.ndarray:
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
    mj = _drive(minimum_jerk(1, 1, 1.0), x, dt, delay)
    hold = _drive(zero_order_hold(1, 1, 1.0), x, dt, delay)
    late = (t > 1.6) & (t < 2.3)  # most of the movement has been seen
    assert np.abs(mj - x)[late].max() < 0.25 * np.abs(hold - x)[late].max()
    assert np.sqrt(np.mean((mj - x) ** 2)) < 0.5 * np.sqrt(np.mean((hold - x) ** 2))


def test_the_fit_count_counts_the_minimum_jerk_fits_of_a_movement_only() -> None:
    """``fits`` is what the live benchmark tells the fitting ticks by: none at rest or for
    another predictor, some while the command moves."""
    dt = 0.001
    t = np.arange(3000) * dt
    moving = min_jerk(0.0, 0.6, 1.0, 2.0, t)
    counts = {}
    for name, pred, x in (
        ("rest", minimum_jerk(1, 1, 1.0), np.zeros(t.size)),
        ("moving", minimum_jerk(1, 1, 1.0), moving),
        ("linear", linear(1, 1, 1.0), moving),
    ):
        _drive(pred, x, dt, 100)
        counts[name] = int(pred.st.fits[0])
    assert counts["rest"] == 0 and counts["linear"] == 0
    # a sample is recorded every RECORD_PERIOD_S, and a moving channel refits on each
    assert 10 < counts["moving"] <= t.size * dt / law.RECORD_PERIOD_S


def test_mj_holds_at_rest_and_after_a_jump() -> None:
    dt = 0.001
    x = np.r_[np.zeros(500), np.full(1500, 0.4)]
    out = _drive(minimum_jerk(1, 1, 1.0), x, dt, 100)
    assert np.all(out[:600] == 0.0)
    assert np.allclose(out[700:], 0.4)


def test_linear_extrapolates_a_ramp() -> None:
    dt = 0.001
    x = np.linspace(0, 0.5, 2000)
    out = _drive(linear(1, 1, 1.0), x, dt, 100)
    assert np.allclose(out[300:], x[300:], atol=1e-9)


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([0.1, 0.5, 1.0]))
def test_predictions_stay_in_range(seed: int, delay: float) -> None:
    dt = 0.002
    x = maneuver_command(8.0, dt, ManeuverParams(max_amplitude=1.0), np.random.default_rng(seed))
    for cls in (linear, minimum_jerk):
        out = _drive(cls(1, 1, 1.0), x, dt, round(delay / dt))
        assert np.all(np.abs(out) <= 1.0 + 1e-12)


def test_mj_beats_hold_on_random_maneuvers() -> None:
    dt = 0.001
    x = maneuver_command(15.0, dt, ManeuverParams(), np.random.default_rng(5))
    for delay in (0.1, 0.5):
        n = round(delay / dt)
        mj = _drive(minimum_jerk(1, 1, 1.0), x, dt, n)
        hold = _drive(zero_order_hold(1, 1, 1.0), x, dt, n)
        assert np.sqrt(np.mean((mj - x) ** 2)) < 0.9 * np.sqrt(np.mean((hold - x) ** 2))


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31))
def test_every_fit_stays_inside_the_searched_ranges(seed: int) -> None:
    """The local rounds move around the best coarse pair but never out of the ranges MATH.md
    names: start at most ``max_lead_s`` before the origin and not after it, duration in
    ``[min_duration_s, max_duration_s]``."""
    dt = 0.002
    x = maneuver_command(6.0, dt, ManeuverParams(max_amplitude=1.0), np.random.default_rng(seed))
    pred = minimum_jerk(1, 1, 1.0)
    fitted = 0
    for k, xk in enumerate(x):
        pred.observe(np.array([True]), np.array([k * dt]), np.array([[xk]]))
        s = pred.st
        if s.moving[0, 0]:
            fitted += 1
            t1, t0, d = s.origin_t[0, 0], s.fit_t0[0, 0], s.fit_d[0, 0]
            assert t1 - law.MAX_LEAD_S - 1e-12 <= t0 <= t1, (k, t0, t1)
            assert law.MIN_DURATION_S <= d <= law.MAX_DURATION_S, (k, d)
    assert fitted > 100  # the maneuver was fitted, not held
