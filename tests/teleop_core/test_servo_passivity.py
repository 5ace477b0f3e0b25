"""The vehicle termination is passive: the PI servo with ``k_p >= k_i T_v`` and conditional
integration, followed by the speed lag (MATH.md, "The servo must be passive").

The speed channel is the linear one: its map ``x_r -> speed`` is the servo and the lag. The
steering channel's response, the yaw rate ``v tan(δ) / L``, scales with the speed the other
channel sets, so its energy balance depends on how the car is driven (docs/math.md); its servo
gets the same PI form and bound (``steer_kp >= k_s T_δ``), tested here in the frequency domain.
The servo and the car here run without the port's passivity controller (test_termination_pc.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import law
from teleop_core.vehicle import VehicleBatch, VehicleParams

DT = 0.001


def real_part(kp: float, ki: float, lag_s: float, w: np.ndarray) -> np.ndarray:
    """``Re G(jω)`` of ``G(s) = (k_p s + k_i) / (s (T s + 1))``."""
    s = 1j * w
    g: np.ndarray = ((kp * s + ki) / (s * (lag_s * s + 1))).real
    return g


def test_the_default_servo_is_positive_real_over_the_whole_band() -> None:
    p = VehicleParams()
    w = np.logspace(-3, 3, 600)
    assert np.all(real_part(p.servo_kp, p.servo_gain, p.time_constant_s, w) >= -1e-12)
    # any lag up to the bound k_p / k_i, and the steering channel likewise
    for lag in np.linspace(0.01, p.lag_bound_s(), 7):
        assert np.all(real_part(p.servo_kp, p.servo_gain, lag, w) >= -1e-12)
    assert np.all(real_part(p.steer_kp, p.steer_gain, p.steer_time_constant_s, w) >= -1e-12)
    # the integrating servo the design note first prescribed is not: Re G < 0 everywhere
    assert np.all(real_part(0.0, p.servo_gain, p.time_constant_s, w) < 0)


def energy_into_vehicle(params: VehicleParams, x: np.ndarray) -> np.ndarray:
    """``∫ x_r y_r dt`` after every step, the law's servo and the plant driven by ``x`` ``(n, 2)``
    held over each step (zero-order hold, as the car is driven): the response's integral over a
    step is the trapezoid of its values at the step's ends."""
    rows = law.vehicle_rows(VehicleBatch.of([params]))
    sp, integ = np.zeros((1, 2)), np.zeros((1, 2))
    speed, steer = np.zeros(1), np.zeros(1)
    xr = np.zeros((1, 2))
    integrating = np.ones(1, dtype=bool)
    energy = np.zeros(len(x))
    total = 0.0

    def y() -> np.ndarray:
        return np.array([speed[0], speed[0] * np.tan(steer[0]) / params.wheelbase_m])

    for n, xn in enumerate(x):
        before = y()
        xr[0] = xn
        law.servo_plant_steps(sp, integ, speed, steer, xr, rows, integrating, DT)
        total += float(xn @ (before + y())) * 0.5 * DT
        energy[n] = total
    return energy


def multisine(rng: np.random.Generator, seconds: float, amplitude: float) -> np.ndarray:
    t = np.arange(round(seconds / DT)) * DT
    x = np.zeros((t.size, 2))
    for c in range(2):
        for _ in range(5):
            w = rng.uniform(0.2, 20.0)
            x[:, c] += rng.uniform(0.2, 1.0) * np.sin(w * t + rng.uniform(0, 2 * np.pi))
        x[:, c] *= amplitude / np.abs(x[:, c]).max()
    x[:, 1] = 0.0  # the speed channel (see the module docstring)
    return x


def test_the_integrating_servo_generates_energy() -> None:
    """The measurement that prompted the fix: ``x_r = 0.05 sin 2t`` into ``k_i / s`` and the lag."""
    t = np.arange(20_000) * DT
    x = np.stack([0.05 * np.sin(2 * t), np.zeros_like(t)], axis=1)
    integrating = energy_into_vehicle(VehicleParams(servo_kp=0.0, steer_kp=0.0), x)
    assert integrating.min() < -0.05
    assert energy_into_vehicle(VehicleParams(), x).min() >= -1e-9


def energy_into_servo(params: VehicleParams, x: np.ndarray) -> np.ndarray:
    """``∫ x_r s dt`` after every step: the law's servo alone, its setpoint ``s`` as output."""
    rows = law.vehicle_rows(VehicleBatch.of([params]))
    sp, integ, xr = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2))
    integrating = np.ones(1, dtype=bool)
    power = np.zeros(len(x))
    for n, xn in enumerate(x):
        xr[0] = xn
        law.servo_steps(sp, integ, xr, rows, integrating, DT)
        power[n] = float(xn @ sp[0]) * DT
    out: np.ndarray = np.cumsum(power)
    return out


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([0.3, 1.0]))
def test_random_multisines_put_energy_into_the_termination(seed: int, amp: float) -> None:
    """Servo and car: passive for inputs within the servo's linear range."""
    x = multisine(np.random.default_rng(seed), 20.0, amp)
    assert energy_into_vehicle(VehicleParams(), x).min() >= -1e-9


@settings(max_examples=12, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([1.0, 3.0, 10.0]))
def test_the_saturating_servo_stays_passive_with_conditional_integration(
    seed: int, amp: float
) -> None:
    """The PI servo with its clamp: conditional integration keeps ``∫ x_r s dt >= 0`` however
    hard the input saturates it (the cascade with the car's lag is passive in the linear range,
    above; through the clamp and the rate limit it needs the law's passivity controller at the
    port: test_termination_pc.py)."""
    p = VehicleParams()
    x = multisine(np.random.default_rng(seed), 20.0, amp)
    assert energy_into_servo(p, x).min() >= -1e-9
    if amp >= 3.0:
        assert np.abs(p.servo_kp * x[:, 0]).max() > p.v_max  # it did saturate


@pytest.mark.parametrize("lag", [0.2, 0.5])
def test_within_the_bound_any_lag_is_passive(lag: float) -> None:
    p = VehicleParams(time_constant_s=lag)
    assert lag <= p.lag_bound_s()
    x = multisine(np.random.default_rng(3), 20.0, 1.5)
    assert energy_into_vehicle(p, x).min() >= -1e-9
