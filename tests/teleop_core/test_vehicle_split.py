"""The servo/plant split of ``teleop_core.vehicle`` keeps ``vehicle_step`` bit for bit."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.vehicle import (
    Vehicle,
    VehicleBatch,
    VehicleParams,
    VehicleState,
    plant_step,
    servo_step,
    vehicle_output,
    vehicle_step,
    yaw_rate,
)


def reference_step(
    state: VehicleState, x_r: np.ndarray, p: VehicleBatch, integ: np.ndarray, dt: float
) -> VehicleState:
    """``vehicle_step`` as it was before the split (commit b2f6a41), verbatim."""
    x = np.asarray(x_r, dtype=np.float64)
    integ = np.asarray(integ, dtype=bool)
    s_int = state.setpoint[:, 0] + p.servo_gain * x[:, 0] * dt
    sig_int = state.setpoint[:, 1] + p.steer_gain * x[:, 1] * dt
    s = np.clip(np.where(integ, s_int, p.v_max * x[:, 0]), -p.v_max, p.v_max)
    sig = np.clip(np.where(integ, sig_int, x[:, 1]), -1.0, 1.0)
    speed = state.speed + dt / p.time_constant_s * (s - state.speed)
    steer = state.steer + dt / p.steer_time_constant_s * (sig * p.max_steer_rad - state.steer)
    return VehicleState(np.stack([s, sig], axis=-1), speed, steer)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-3, 5e-3, 0.02]))
def test_vehicle_step_is_bit_identical(seed: int, dt: float) -> None:
    rng = np.random.default_rng(seed)
    params = [
        VehicleParams(),
        VehicleParams(v_max=3.0, time_constant_s=0.2, servo_gain=5.0, steer_gain=1.0),
    ]
    p = VehicleBatch.of(params * 2)
    integ = np.array([True, True, False, False])
    a = VehicleState.zeros(4)
    b = VehicleState.zeros(4)
    for _ in range(200):
        x = rng.uniform(-1.5, 1.5, size=(4, 2))
        a = vehicle_step(a, x, p, integ, dt)
        b = reference_step(b, x, p, integ, dt)
        assert np.array_equal(a.setpoint, b.setpoint)
        assert np.array_equal(a.speed, b.speed)
        assert np.array_equal(a.steer, b.steer)
    assert np.array_equal(vehicle_output(a, p)[:, 1], yaw_rate(a.speed, a.steer, p.wheelbase_m))


def test_servo_then_plant_is_vehicle_step_and_vehicle_adapter_agrees() -> None:
    p = VehicleBatch.of([VehicleParams()])
    v = Vehicle(p, True)
    state = VehicleState.zeros(1)
    x = np.array([[0.3, -0.2]])
    for _ in range(100):
        sp = servo_step(state.setpoint, x, p, np.array([True]), 0.005)
        speed, steer = plant_step(
            state.speed, state.steer, sp[:, 0], sp[:, 1] * p.max_steer_rad, p, 0.005
        )
        state = VehicleState(sp, speed, steer)
        v.step(x, 0.005)
    assert np.array_equal(v.state.speed, state.speed)
    assert np.array_equal(v.state.steer, state.steer)


def test_servo_kinds() -> None:
    p = VehicleBatch.of([VehicleParams()] * 2)
    sp = servo_step(np.zeros((2, 2)), np.array([[0.5, 0.5], [0.5, 0.5]]), p, [True, False], 0.1)
    # integrating: k_i x dt = 15 * 0.5 * 0.1; proportional: v_max x
    np.testing.assert_allclose(sp, [[0.75, 0.1], [3.75, 0.5]])
    assert np.all(np.abs(servo_step(sp, np.full((2, 2), 9.0), p, [True, False], 1.0)) <= 7.5)
