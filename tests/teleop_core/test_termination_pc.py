"""The vehicle termination is passive through the servo's saturation and the setpoint rate limit,
in discrete time as the law steps it (docs/math.md, "The termination's passivity controller").

The PI servo and the speed lag are passive in the linear range; the clamp and the rate limit
between them are not (the cascade's energy dips by thousandths through the clamp and by up to
several joules against a rate limit). The law's passivity controller shows the port a damper,
``y' = y + α x_r``, when the coming period could take ``∫ x_r y_r`` below zero. Tested two ways:

- the termination alone, driven by a command that does not depend on its response (the
  controller's ``g = 0`` form, :func:`teleop_core.law.termination_pc`), its energy summed here
  independently of the law: the trapezoid of the measured speed plus the damper's rectangle;
- the law's vehicle step (matched port, PI servo; reflecting port, proportional servo) driven by
  random incoming waves, the plant stepped as the bench does: the law's own ``termination`` and
  a sum recomputed from the step's outputs, and the port's own balance.

Each hypothesis example asserts that the input really saturated the servo or hit the rate limit,
and fixed seeds show that the same inputs without the controller do go negative.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import law
from teleop_core.modes import Encoder, Mode
from teleop_core.sim import PLOT_KEYS, ClosedLoop, SimCase
from teleop_core.vehicle import VehicleBatch, VehicleParams

DT = 0.001
TOL = 1e-9


def multisine(seed: int, seconds: float, amplitude: float) -> np.ndarray:
    """``(n, 2)``: five random sines on the speed channel scaled to ``amplitude``, steering 0."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(seconds / DT)) * DT
    x = np.zeros((t.size, 2))
    for _ in range(5):
        w = rng.uniform(0.2, 20.0)
        x[:, 0] += rng.uniform(0.2, 1.0) * np.sin(w * t + rng.uniform(0, 2 * np.pi))
    x[:, 0] *= amplitude / np.abs(x[:, 0]).max()
    return x


class Run:
    """What a run measured: the energy after every step and how the servo was driven."""

    def __init__(
        self,
        energy: np.ndarray,
        setpoints: np.ndarray,
        damped: int,
        commands: np.ndarray | None = None,
        speeds: np.ndarray | None = None,
    ) -> None:
        self.energy = energy
        self.setpoints = setpoints
        self.damped = damped
        self.commands = commands
        """``(n, 2)`` the command the servo acted on (the law's ``command``), if recorded."""
        self.speeds = speeds

    def saturated(self, v_max: float) -> bool:
        return bool(np.any(np.abs(self.setpoints) >= v_max * (1 - 1e-12)))

    def rate_limited(self, accel: float) -> bool:
        steps = np.abs(np.diff(self.setpoints, prepend=0.0))
        return bool(np.any(steps >= accel * DT * (1 - 1e-9)))


def alone(servo: VehicleParams, car: VehicleParams, x: np.ndarray, controlled: bool = True) -> Run:
    """The servo (rows of ``servo``) and the car (rows of ``car``, its own lag) under command
    ``x``, with or without the passivity controller. Energy: ``x_n (y_n + y_{n+1}) dt / 2``
    (the car's speed, the command held over the step) plus the damper's ``x_n (y'_n - y_n) dt``."""
    servo_rows = law.vehicle_rows(VehicleBatch.of([servo]))
    car_rows = law.vehicle_rows(VehicleBatch.of([car]))
    sp, integ = np.zeros((1, 2)), np.zeros((1, 2))
    speed, steer = np.zeros(1), np.zeros(1)
    xr, y, shown = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1)
    integrating = np.ones(1, dtype=bool)
    energy, setpoints = np.zeros(len(x)), np.zeros(len(x))
    total, damped = 0.0, 0
    for n, xn in enumerate(x):
        xr[0] = xn
        y[0, 0] = before = speed[0]
        shown[0] = before
        if controlled:
            seen = np.array([total])
            law.termination_pc(seen, xr, y, integ, sp, servo_rows, integrating, DT, shown)
        damped += shown[0] != before
        total += xn[0] * (shown[0] - before) * DT
        law.servo_steps(sp, integ, xr, servo_rows, integrating, DT)
        law.plant_steps(speed, steer, sp[:, 0].copy(), sp[:, 1] * car.max_steer_rad, car_rows, DT)
        total += xn[0] * (before + speed[0]) * 0.5 * DT
        energy[n] = total
        setpoints[n] = sp[0, 0]
    return Run(energy, setpoints, damped)


def law_params(car: VehicleParams, b: float, matched: bool) -> law.VehicleLawParams:
    one = np.ones(1, dtype=bool)
    return law.VehicleLawParams(
        b=np.full((1, 2), b),
        matched=one if matched else ~one,
        wave=one,
        guard=~one,
        tank_cap=np.zeros((1, 2)),
        filter_alpha=np.zeros(1),
        tdpa=~one,
        predictor=np.full((1, 2), law.PRED_NONE, dtype=np.int64),
        horizon_cap_s=np.ones(1),
        scale=np.ones((1, 2)),
        servo=law.vehicle_rows(VehicleBatch.of([car])),
        integrating=one if matched else ~one,
    )


def through_the_port(
    car: VehicleParams, waves: np.ndarray, matched: bool = True, channel: int = 0
) -> Run:
    """The law's vehicle step fed ``waves`` ``(n, 2)`` as the received wave, the plant stepped
    from its setpoints (as the bench does). Asserts at every step, on both channels, that the
    law's termination balance equals the one recomputed from the step's outputs (the trapezoid
    of the measured response plus ``x_r (y'_r - y_r) dt``, ``y'`` the response the port was
    shown, recovered from its wave ``u_r``), that the port still dissipates, and that the wave
    energy the port took, ``Σ (v_r² - u_r²)/2 dt``, never goes below zero. The run's energy
    and setpoints are those of ``channel``."""
    b = 7.5
    p = law_params(car, b, matched)
    rows = p.servo
    st_, out = law.vehicle_state(1), law.vehicle_out(1)
    speed, steer, y = np.zeros(1), np.zeros(1), np.zeros((1, 2))
    new, zero = np.ones(1, dtype=bool), np.zeros((1, 2))
    energy, setpoints = np.zeros(len(waves)), np.zeros(len(waves))
    commands, speeds = np.zeros((len(waves), 2)), np.zeros(len(waves))
    mine, prev_x, prev_y, taken = np.zeros(2), np.zeros(2), np.zeros(2), np.zeros(2)
    for n, vn in enumerate(waves):
        y[0, 0] = speed[0]
        y[0, 1] = speed[0] * math.tan(steer[0]) / car.wheelbase_m
        law.vehicle_step(st_, p, new, np.array([n * DT]), vn[None, :], zero, y, n * DT, DT, out)
        for c in range(2):
            x, u, v = out.x_r[0, c], out.u_r[0, c], out.v_r[0, c]
            shown = u * math.sqrt(2 * b) if matched else (u + v) * math.sqrt(b / 2)
            mine[c] += prev_x[c] * (prev_y[c] + y[0, c]) * 0.5 * DT + x * (shown - y[0, c]) * DT
            prev_x[c], prev_y[c] = x, y[0, c]
            assert st_.termination[0, c] == pytest.approx(mine[c], abs=1e-9)
            assert st_.dissipation[0, c] >= -TOL
            taken[c] += 0.5 * (v * v - u * u) * DT
            assert taken[c] >= -TOL
        law.plant_steps(
            speed, steer, st_.setpoint[:, 0].copy(), st_.setpoint[:, 1] * car.max_steer_rad,
            rows, DT,
        )  # fmt: skip
        energy[n] = st_.termination[0, channel]
        setpoints[n] = st_.setpoint[0, channel]
        commands[n] = st_.command[0]
        speeds[n] = speed[0]
    return Run(energy, setpoints, int(st_.damped[0, channel]), commands, speeds)


# the termination alone


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([3.0, 10.0]))
def test_through_the_clamp_the_controlled_termination_is_passive(seed: int, amp: float) -> None:
    p = VehicleParams()
    run = alone(p, p, multisine(seed, 10.0, amp))
    assert run.saturated(p.v_max)
    assert run.energy.min() >= -TOL


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([1.0, 3.0]), st.sampled_from([2.0, 8.0]))
def test_against_the_rate_limit_the_controlled_termination_is_passive(
    seed: int, amp: float, accel: float
) -> None:
    p = VehicleParams(max_accel_mps2=accel)
    run = alone(p, p, multisine(seed, 10.0, amp))
    assert run.rate_limited(accel)
    assert run.energy.min() >= -TOL


def test_without_the_controller_the_cascade_generates_energy() -> None:
    """The same inputs, uncontrolled: the clamp alone (seed 20, ±3) and the rate limit."""
    p = VehicleParams()
    x = multisine(20, 20.0, 3.0)
    assert alone(p, p, x, controlled=False).energy.min() < -1e-3
    controlled = alone(p, p, x)
    assert controlled.energy.min() >= -TOL
    assert 0 < controlled.damped < 100  # a few steps through the clamp, not a damped run
    limited = VehicleParams(max_accel_mps2=5.0)
    assert alone(limited, limited, multisine(0, 10.0, 1.0), controlled=False).energy.min() < -0.1


@pytest.mark.parametrize("lag", [0.05, 0.2, 0.5])
def test_one_controller_for_every_lag_within_the_bound(lag: float) -> None:
    """The controller is configured with the largest lag (the servo's row, 0.5 s: the bound);
    the car's own lag is anything up to it, and the controller does not know it."""
    servo = VehicleParams(max_accel_mps2=4.0)
    assert servo.time_constant_s == servo.lag_bound_s()
    car = VehicleParams(time_constant_s=lag, max_accel_mps2=4.0)
    run = alone(servo, car, multisine(7, 10.0, 3.0))
    assert run.saturated(servo.v_max) or run.rate_limited(4.0)
    assert run.energy.min() >= -TOL


def test_in_the_linear_range_the_controller_never_acts() -> None:
    p = VehicleParams()
    x = multisine(3, 10.0, 0.3)
    run = alone(p, p, x)
    assert run.damped == 0
    assert not run.saturated(p.v_max)
    np.testing.assert_array_equal(run.energy, alone(p, p, x, controlled=False).energy)


# the law's vehicle step: port, controller, servo


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([2.0, 5.0]), st.booleans())
def test_the_law_keeps_its_termination_passive_against_the_rate_limit(
    seed: int, accel: float, matched: bool
) -> None:
    car = VehicleParams(max_accel_mps2=accel)
    run = through_the_port(car, 3.0 * multisine(seed, 8.0, 1.0), matched)
    assert run.rate_limited(accel)
    assert run.energy.min() >= -TOL


def test_the_law_through_the_clamp_and_the_port_reflecting_the_wave() -> None:
    """Large waves saturate the servo; the balance holds, and with the controller's help only
    where it is needed (the matched port's own ``-y_r/(2b)`` feedback absorbs most of it)."""
    car = VehicleParams()
    run = through_the_port(car, multisine(11, 8.0, 30.0))
    assert run.saturated(car.v_max)
    assert run.energy.min() >= -TOL


# the balance the channel sees


def test_the_reflecting_port_gives_back_no_more_than_it_took_at_zero_delay() -> None:
    """The car's balance pairs each held command with the response over its period (the
    trapezoid) and is passive; the port pairs each command with the measurement it was
    computed from, one sample older than the response to it. At zero delay the reflecting
    encoder's loop (the operator's port reflects the returned wave whole) then has a mode at
    the sampling's Nyquist frequency in which that pairing generates energy: without the
    controller's second balance the waves grow without bound (the port's balance -0.37 after
    12 s, the operator shown +-180 m/s) while the car's stays at +0.72."""
    case = SimCase("r", mode=Mode.WAVE, encoder=Encoder.REFLECTING, delay_s=0.0, duration_s=20.0)
    loop = ClosedLoop([case])
    loop.run()
    assert loop.obs.port_energy_min[0].min() >= -TOL
    assert loop.obs.vehicle_energy_min[0].min() >= -TOL
    assert loop.veh.damped[0, 0] > 0
    # the waves stop growing once the operator's energy is spent (without the balance they
    # grow linearly)
    shown = np.abs(loop.obs.plots[0, PLOT_KEYS.index("y_o"), :, 0])
    half = len(shown) // 2
    assert shown[-len(shown) // 4 :].max() <= 1.01 * shown[half : -len(shown) // 4].max()


# the steering channel: its response is the yaw rate v tan(δ) / L


def steering_waves(seed: int, seconds: float) -> np.ndarray:
    """Random waves on both channels: a speed that varies and reverses, steering that swings."""
    waves = 3.0 * multisine(seed, seconds, 1.0)
    waves[:, 1] = 2.0 * multisine(seed + 1, seconds, 1.0)[:, 0]
    return waves


@settings(max_examples=4, deadline=None)
@given(st.integers(0, 2**31), st.booleans())
def test_the_steering_termination_is_passive_whatever_the_speed(seed: int, matched: bool) -> None:
    car = VehicleParams(max_accel_mps2=6.0)
    run = through_the_port(car, steering_waves(seed, 8.0), matched, channel=1)
    assert run.energy.min() >= -TOL


def test_the_steering_controller_acts_in_the_bench_maneuvers() -> None:
    """The bench's own loop (a maneuver: minimum-jerk steering at 3.75 m/s): the yaw-rate
    balance went to -0.003 there before the steering channel had its controller."""
    case = SimCase("m", scenario="maneuver", mode=Mode.WAVE_MJ, delay_s=0.25, duration_s=12.0)
    loop = ClosedLoop([case])
    loop.run()
    assert loop.veh.damped[0, 1] > 0
    assert loop.veh.damped[0, 0] == 0  # the speed channel never needs it there
    assert loop.obs.vehicle_energy_min[0].min() >= -TOL


def test_the_controller_damps_what_the_port_sees_not_what_the_car_does() -> None:
    """Where it acts, the car still follows the port's undamped command: replayed through the
    servo and the car alone, the recorded commands give the same setpoints and speeds, bit for
    bit. So the controller never jolts an actuator (a proportional servo's setpoint, a
    steering servo): it changes only the wave sent back."""
    car = VehicleParams(max_accel_mps2=3.0)
    run = through_the_port(car, 3.0 * multisine(5, 6.0, 1.0))
    assert run.damped > 0
    assert run.commands is not None and run.speeds is not None
    rows = law.vehicle_rows(VehicleBatch.of([car]))
    sp, integ, xr = np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2))
    speed, steer = np.zeros(1), np.zeros(1)
    integrating = np.ones(1, dtype=bool)
    for n, command in enumerate(run.commands):
        xr[0] = command
        law.servo_plant_steps(sp, integ, speed, steer, xr, rows, integrating, DT)
        assert sp[0, 0] == run.setpoints[n]
        assert speed[0] == run.speeds[n]


def test_no_command_is_left_alone_whatever_rounding_left_in_the_balance() -> None:
    p = VehicleParams()
    rows = law.vehicle_rows(VehicleBatch.of([p]))
    shown = np.zeros(1)
    y = np.array([[2.0, 0.0]])
    law.termination_pc(
        np.array([-1e-19]), np.zeros((1, 2)), y, np.zeros((1, 2)), np.zeros((1, 2)), rows,
        np.ones(1, dtype=bool), DT, shown,
    )  # fmt: skip
    assert shown[0] == 2.0


def test_a_vanishing_command_does_not_divide_by_zero() -> None:
    """A car left at rest decays towards zero for minutes: a command whose square underflows
    is left alone instead of dividing by zero."""
    for x0 in (1e-160, -1e-170, 5e-324):
        for g in (0.1, 0.0):
            x, y = law._termination_pc(-1e-300, -1e-300, x0, 0.0, g, 0.005)
            assert math.isfinite(x) and math.isfinite(y) and abs(x) <= abs(x0)
    assert law._termination_pc(-1e-300, -1e-300, 1e-170, 0.0, 0.1, 0.005) == (1e-170, 0.0)
