"""The command lines generated from the settings: every setting of every entry point is a flag
whose help names its environment variable and default; bad values exit 2 naming the setting."""

from __future__ import annotations

import subprocess
import sys

import pytest
from pydantic_settings import BaseSettings

from station.settings import StationSettings
from teleop_runtime.cli import env_var, flag
from vehicle_agent.settings import VehicleSettings

ENTRY_POINTS: list[tuple[str, type[BaseSettings]]] = [
    ("station", StationSettings),
    ("vehicle_agent.cli", VehicleSettings),
]


def _help(module: str) -> str:
    out = subprocess.run(
        [sys.executable, "-m", module, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"COLUMNS": "400", "PATH": ""},
    )
    assert out.returncode == 0, out.stderr
    return out.stdout


def _entries(text: str) -> dict[str, str]:
    """Option -> its help entry (the option line and its continuation lines, joined)."""
    entries: dict[str, str] = {}
    current: list[str] = []
    for line in text.splitlines():
        if line.startswith("  -"):
            current = [line.strip()]
            entries[line.split()[0].rstrip(",")] = ""
        elif current and line.startswith("   "):
            current.append(line.strip())
        else:
            current = []
            continue
        entries[current[0].split()[0].rstrip(",")] = " ".join(current)
    return entries


@pytest.mark.parametrize(("module", "model"), ENTRY_POINTS)
def test_help_lists_every_setting_with_its_variable_and_default(
    module: str, model: type[BaseSettings]
) -> None:
    entries = _entries(_help(module))
    for name, info in model.model_fields.items():
        assert info.description, f"{name} has no docstring"
        option = flag(name)
        line = entries.get(option)
        assert line is not None, f"{option} missing from {module} --help"
        assert f"env {env_var(model, name)})" in line, line
        assert "(default: " in line, line
        first_words = " ".join(info.description.replace("``", "").split()[:3])
        assert first_words in line, (first_words, line)


def test_help_text_is_the_docstring_with_units() -> None:
    text = _help("vehicle_agent.cli")
    assert "--watchdog-s X" in text
    line = _entries(text)["--ros-odom-timeout-s"]
    assert "reported stale in the status, s." in line
    assert "default: 0.2; env VEHICLE_ROS_ODOM_TIMEOUT_S" in line


@pytest.mark.parametrize(
    ("module", "argv", "name", "variable"),
    [
        ("station", ["--rate", "fast"], "rate", "STATION_RATE"),
        ("station", ["--telemetry-rate", "0"], "telemetry_rate", "STATION_TELEMETRY_RATE"),
        ("station", ["--ws-queue", "-3"], "ws_queue", "STATION_WS_QUEUE"),
        ("vehicle_agent.cli", ["--ros-domain-id", "300"], "ros_domain_id", "VEHICLE_ROS_DOMAIN_ID"),
        ("vehicle_agent.cli", ["--bumpless-s", "nan"], "bumpless_s", "VEHICLE_BUMPLESS_S"),
        ("vehicle_agent.cli", ["--backend", "warp"], "backend", "--backend"),
    ],
)
def test_bad_values_exit_2_naming_the_setting(
    module: str, argv: list[str], name: str, variable: str
) -> None:
    out = subprocess.run(
        [sys.executable, "-m", module, *argv], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2, out
    assert variable in out.stderr
    if not variable.startswith("--"):
        assert f"invalid setting {name} ({flag(name)} / {variable})" in out.stderr


def test_booleans_take_a_negative_flag_and_lists_repeat() -> None:
    from station.cli import build_parser, settings_from

    args = build_parser().parse_args(
        ["--no-viser", "--listen", "tcp/127.0.0.1:1", "--listen", "tcp/127.0.0.1:2"]
    )
    s = settings_from(args)
    assert s.viser is False
    assert s.listen == ["tcp/127.0.0.1:1", "tcp/127.0.0.1:2"]
    assert settings_from(build_parser().parse_args([])).viser is True
