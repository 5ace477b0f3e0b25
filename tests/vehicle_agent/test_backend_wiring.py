"""``--backend vesc`` and ``VEHICLE_VESC_*`` reach the VESC backend's config; its servo
calibration can only tighten the steering limit."""

from __future__ import annotations

import dataclasses

import pytest

from vehicle_agent.agent import limits_from
from vehicle_agent.backends import SimBackend, make_backend, vesc, vesc_config
from vehicle_agent.backends.vesc_calibration import VescCalibration
from vehicle_agent.cli import load_settings, main
from vehicle_agent.settings import VehicleSettings


def test_cli_and_environment_reach_the_vesc_config(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("VEHICLE_VESC_SPEED_TO_ERPM_GAIN", "3000")
    monkeypatch.setenv("VEHICLE_VESC_SERVO_MAX", "0.8")
    settings, _ = load_settings(["--backend", "vesc", "--serial", "/dev/ttyFAKE"])
    cfg = vesc_config(settings)
    assert isinstance(cfg, vesc.VescConfig)
    assert cfg.port == "/dev/ttyFAKE"
    assert cfg.speed_to_erpm_gain == 3000.0
    assert cfg.servo_max == 0.8
    assert cfg.steering_to_servo_offset == 0.5304
    assert cfg.wheelbase_m == settings.wheelbase_m


def test_the_settings_defaults_are_the_backends_calibration() -> None:
    """Every calibration field reaches the backend, and unset the agent's settings give the
    calibration's own defaults (one definition, :mod:`vehicle_agent.backends.vesc_calibration`)."""
    cfg = vesc_config(VehicleSettings(backend="vesc", serial="/dev/ttyFAKE"))
    assert cfg == vesc.VescConfig(port="/dev/ttyFAKE")
    changed = {f.name: f.default for f in dataclasses.fields(VescCalibration)}
    changed = {k: (v * 2 if isinstance(v, int | float) else 2000.0) for k, v in changed.items()}
    changed["servo_min"], changed["servo_max"], changed["steering_to_servo_offset"] = 0.2, 0.9, 0.6
    settings = VehicleSettings(
        backend="vesc", serial="/dev/ttyFAKE", **{f"vesc_{k}": v for k, v in changed.items()}
    )
    got = vesc_config(settings)
    assert {k: getattr(got, k) for k in changed} == changed


def test_vesc_calibration_tightens_the_steering_limit_never_loosens_it() -> None:
    s = VehicleSettings(backend="vesc", serial="/dev/null", max_steer_rad=0.4189)
    low, high = vesc_config(s).steering_range_rad()
    lim = limits_from(s)
    assert (lim.steer_min_rad, lim.steer_max_rad) == (max(low, -0.4189), min(high, 0.4189))
    tight = limits_from(VehicleSettings(backend="vesc", serial="/dev/null", max_steer_rad=0.1))
    assert (tight.steer_min_rad, tight.steer_max_rad) == (-0.1, 0.1)
    sim = limits_from(VehicleSettings(max_steer_rad=0.3))
    assert (sim.steer_min_rad, sim.steer_max_rad) == (-0.3, 0.3)


def test_sim_is_the_default_backend() -> None:
    assert isinstance(make_backend(VehicleSettings()), SimBackend)


def test_missing_serial_port_fails_to_start(caplog: pytest.LogCaptureFixture) -> None:
    rc = main(["--backend", "vesc", "--serial", "/dev/does-not-exist", "--listen",
               "tcp/127.0.0.1:0"])  # fmt: skip
    assert rc == 1
    assert "cannot open the vesc backend" in caplog.text
