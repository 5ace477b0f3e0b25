"""The law's servo and plant (``teleop_core.law``): the proportional servo and the plant are bit
for bit the reference formulas; the PI servo with ``k_p = 0`` is the plain integrator while
unsaturated; the two servo kinds and their clamps."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import law
from teleop_core.vehicle import VehicleBatch, VehicleParams, yaw_rate


def reference_step(
    sp: np.ndarray, speed: np.ndarray, steer: np.ndarray, x: np.ndarray, p: VehicleBatch,
    integ: np.ndarray, dt: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The servo (integrating or proportional) and the plant, written out in numpy."""
    s_int = sp[:, 0] + p.servo_gain * x[:, 0] * dt
    sig_int = sp[:, 1] + p.steer_gain * x[:, 1] * dt
    s = np.clip(np.where(integ, s_int, p.v_max * x[:, 0]), -p.v_max, p.v_max)
    sig = np.clip(np.where(integ, sig_int, x[:, 1]), -1.0, 1.0)
    new_speed = speed + dt / p.time_constant_s * (s - speed)
    new_steer = steer + dt / p.steer_time_constant_s * (sig * p.max_steer_rad - steer)
    return np.stack([s, sig], axis=-1), new_speed, new_steer


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-3, 5e-3, 0.02]))
def test_servo_and_plant_match_the_reference(seed: int, dt: float) -> None:
    rng = np.random.default_rng(seed)
    params = [
        VehicleParams(servo_kp=0.0, steer_kp=0.0),
        VehicleParams(
            v_max=3.0, time_constant_s=0.2, servo_gain=5.0, steer_gain=1.0, servo_kp=0.0,
            steer_kp=0.0,
        ),
    ]  # fmt: skip
    p = VehicleBatch.of(params * 2)
    rows = law.vehicle_rows(p)
    integ = np.array([True, True, False, False])
    sp, i_, speed, steer = np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(4), np.zeros(4)
    r_sp, r_speed, r_steer = np.zeros((4, 2)), np.zeros(4), np.zeros(4)
    for _ in range(200):
        # within the integrators' range, where conditional integration never acts
        x = rng.uniform(-1.5, 1.5, size=(4, 2)) * np.array([[0.02], [0.02], [1.0], [1.0]])
        law.servo_plant_steps(sp, i_, speed, steer, x, rows, integ, dt)
        r_sp, r_speed, r_steer = reference_step(r_sp, r_speed, r_steer, x, p, integ, dt)
        assert np.array_equal(sp[2:], r_sp[2:])  # proportional: bit for bit
        assert np.array_equal(speed[2:], r_speed[2:]) and np.array_equal(steer[2:], r_steer[2:])
        np.testing.assert_allclose(sp[:2], r_sp[:2], rtol=0, atol=1e-12)  # PI with k_p = 0
        np.testing.assert_allclose(speed[:2], r_speed[:2], rtol=0, atol=1e-12)
    out = np.zeros(4)
    law.plant_steps(out, np.zeros(4), np.ones(4), np.zeros(4), rows, dt)
    np.testing.assert_allclose(out, dt / p.time_constant_s)  # the plant alone, one step
    assert np.array_equal(
        yaw_rate(speed, steer, p.wheelbase_m),
        speed * np.tan(steer) / 0.33 * 0 + speed * np.tan(steer) / p.wheelbase_m,
    )


def test_servo_kinds() -> None:
    p = VehicleBatch.of([VehicleParams(servo_kp=0.0, steer_kp=0.0)] * 2)
    rows = law.vehicle_rows(p)
    sp, i_ = np.zeros((2, 2)), np.zeros((2, 2))
    kinds = np.array([True, False])
    law.servo_steps(sp, i_, np.array([[0.5, 0.5], [0.5, 0.5]]), rows, kinds, 0.1)
    # integrating: k_i x dt (speed), k_s x dt (steering); proportional: v_max x, x
    k_i, k_s = p.servo_gain[0], p.steer_gain[0]
    np.testing.assert_allclose(sp, [[k_i * 0.5 * 0.1, k_s * 0.5 * 0.1], [3.75, 0.5]])
    law.servo_steps(sp, i_, np.full((2, 2), 9.0), rows, kinds, 1.0)
    assert np.all(np.abs(sp) <= 7.5)
