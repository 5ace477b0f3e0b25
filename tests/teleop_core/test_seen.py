"""The pose the operator sees, through the simulator's law and link (teleop_core.seen)."""

from __future__ import annotations

import numpy as np
import pytest

from teleop_core.modes import Mode
from teleop_core.sim import ClosedLoop, SimCase
from teleop_core.vehicle import VehicleParams

DT = 0.001
DELAY = 0.3
COMMAND = np.array([0.5, 0.25])  # steady throttle and a left turn: the pose moves on an arc


def _drive(mode: Mode, model: VehicleParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """True and seen poses at every step of 3 s of a constant command, from the oval's start."""
    case = SimCase(
        "seen", scenario="course", mode=mode, delay_s=DELAY, duration_s=3.0, dt_s=DT,
        model=model or VehicleParams(),
    )  # fmt: skip
    loop = ClosedLoop([case])
    true, seen = [], []
    for _ in range(3000):
        true.append(loop.pose[0].copy())
        loop.advance(1, COMMAND[None, :])
        seen.append(loop.seen.seen[0].copy())  # what the operator was shown at that step
    return np.array(true), np.array(seen)


@pytest.mark.parametrize("mode", [Mode.RAW, Mode.WAVE])
def test_without_smith_the_operator_sees_the_pose_a_back_delay_old(mode: Mode) -> None:
    true, seen = _drive(mode)
    lag = round(DELAY / DT)
    assert np.ptp(true[:, 0]) > 2.0  # the car moved
    np.testing.assert_allclose(seen[lag + 5 :], true[5:-lag], atol=1e-12)


def test_with_smith_the_operator_sees_where_the_car_will_be_when_the_command_arrives() -> None:
    """Perfect model: the received pose composed with the ghost's motion over the round trip
    is the car's pose a forward delay ahead (to the link's step)."""
    true, seen = _drive(Mode.WAVE_SMITH)
    lead = round(DELAY / DT)
    err = np.abs(seen[1000:-lead, :2] - true[1000 + lead :, :2]).max()
    behind = np.abs(seen[1000:-lead, :2] - true[1000:-lead, :2]).max()
    assert err < 0.02, err  # within 2 cm while it moves about 1 m in the delay
    assert behind > 0.5  # and this is not just the pose now


def test_a_model_error_stays_bounded_in_the_seen_pose() -> None:
    """A model 40% slower than the car: the seen pose is off by what the error does over one
    round trip, not by its integral since the start."""
    slow = VehicleParams(time_constant_s=0.7)
    true, seen = _drive(Mode.WAVE_SMITH, model=slow)
    lead = round(DELAY / DT)
    late = np.abs(seen[2000:-lead, :2] - true[2000 + lead :, :2]).max()
    early = np.abs(seen[800:1200, :2] - true[800 + lead : 1200 + lead, :2]).max()
    assert late < 0.15
    assert late <= early + 0.02  # not growing with time
