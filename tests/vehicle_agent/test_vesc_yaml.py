"""``--vesc-config``: f1tenth_system's vesc.yaml names become the VESC settings, with its ERPM
limit; the command line and the environment win over the file; a bad file exits 2."""

from __future__ import annotations

from pathlib import Path

import pytest

from vehicle_agent.backends import vesc_config
from vehicle_agent.cli import load_settings

# the layout of f1tenth_stack/config/vesc.yaml (values changed so that none is a default)
VESC_YAML = """\
/**:
  ros__parameters:
    speed_to_erpm_gain: 5000.0
    speed_to_erpm_offset: 10.0
    tachometer_ticks_to_meters_gain: 0.00225
    max_servo_speed: 3.2
    steering_angle_to_servo_gain: -1.1
    steering_angle_to_servo_offset: 0.51
    wheelbase: 0.3302
    vesc_driver:
      port: /dev/sensors/vesc
      current_max: 100.0
      speed_min: -20010.0
      speed_max: 25000.0
      servo_min: 0.2
      servo_max: 0.8
"""


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "vesc.yaml"
    p.write_text(text)
    return p


def test_the_file_sets_the_calibration_and_the_erpm_limit_narrows_the_speed(
    tmp_path: Path,
) -> None:
    path = _write(tmp_path, VESC_YAML)
    settings, _ = load_settings(["--backend", "vesc", "--vesc-config", str(path)])
    assert settings.vesc_speed_to_erpm_gain == 5000.0
    assert settings.vesc_speed_to_erpm_offset == 10.0
    assert settings.vesc_steering_to_servo_gain == -1.1
    assert settings.vesc_steering_to_servo_offset == 0.51
    assert (settings.vesc_servo_min, settings.vesc_servo_max) == (0.2, 0.8)
    assert settings.wheelbase_m == 0.3302
    assert settings.serial == "/dev/sensors/vesc"
    assert settings.vesc_erpm_limit == 20010.0
    config = vesc_config(settings)
    # backwards: (20010 + 10) / 5000; forwards (20010 - 10) / 5000 = 4.0 m/s, the smaller
    assert config.max_speed_mps() == pytest.approx(4.0)
    from vehicle_agent.agent import limits_from

    assert limits_from(settings).max_speed_mps == pytest.approx(4.0)
    vesc = pytest.importorskip("vehicle_agent.backends.vesc")
    with pytest.raises(ValueError, match="beyond the limit"):
        vesc.speed_to_erpm(4.1, config)
    assert vesc.speed_to_erpm(4.0, config) == 20010


def test_flags_and_environment_win_over_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = _write(tmp_path, VESC_YAML)
    monkeypatch.setenv("VEHICLE_VESC_SERVO_MAX", "0.75")
    settings, _ = load_settings(
        ["--vesc-config", str(path), "--vesc-speed-to-erpm-gain", "4614", "--serial", "/dev/x"]
    )
    assert settings.vesc_speed_to_erpm_gain == 4614.0
    assert settings.serial == "/dev/x"
    assert settings.vesc_servo_max == 0.75
    assert settings.vesc_servo_min == 0.2  # from the file


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("speed_to_erpm_gain: 1\n", "not a ROS 2 parameter file|no ros__parameters"),
        ("/**:\n  ros__parameters:\n    speed_to_erpm_gain: fast\n", "must be a number"),
        ("/**:\n  ros__parameters:\n    speed_max: 0\n", "allows no speed"),
        ("/**:\n  ros__parameters:\n    servo_min: 0.9\n", "vesc_servo_min"),
        ("/**: [unclosed\n", "not YAML"),
        (
            "a:\n  ros__parameters:\n    servo_min: 0.2\n"
            "b:\n  ros__parameters:\n    servo_min: 0.3\n",
            "twice",
        ),
    ],
)
def test_a_bad_file_exits_2_naming_the_setting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, why: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(SystemExit) as e:
        load_settings(["--vesc-config", str(path)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "invalid setting" in err
    assert "vesc_config" in err or "vesc_servo_min" in err
    import re

    assert re.search(why, err), err


def test_a_missing_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        load_settings(["--vesc-config", str(tmp_path / "absent.yaml")])
    assert e.value.code == 2
    assert "vesc_config: cannot read" in capsys.readouterr().err
