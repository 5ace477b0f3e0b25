"""The agent refuses a servo that would not be passive for the lag it is told the car has."""

from __future__ import annotations

import pytest

from vehicle_agent.cli import load_settings


def test_a_proportional_gain_below_the_lag_bound_exits_2_naming_both(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with pytest.raises(SystemExit) as exc:
        load_settings(["--servo-kp", "5", "--servo-gain", "15", "--time-constant-s", "0.5"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "servo_kp" in err and "servo_gain" in err and "time_constant_s" in err


def test_a_longer_lag_needs_a_larger_gain(capsys: pytest.CaptureFixture[str]) -> None:
    settings, _ = load_settings(["--time-constant-s", "0.4"])  # within 7.5 / 15 = 0.5 s
    assert settings.vehicle_params().lag_bound_s() >= 0.4
    with pytest.raises(SystemExit):
        load_settings(["--time-constant-s", "0.6"])
    assert "servo_kp" in capsys.readouterr().err
    settings, _ = load_settings(["--time-constant-s", "0.6", "--servo-kp", "9"])
    assert settings.servo_kp == 9.0


def test_the_steering_servo_is_held_to_its_own_bound(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        load_settings(["--steer-kp", "0.1"])  # < 2.0 * 0.1
    assert "steer_kp" in capsys.readouterr().err
