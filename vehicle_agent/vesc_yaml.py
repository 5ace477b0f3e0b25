"""``--vesc-config vesc.yaml``: the VESC calibration from an ``f1tenth_system`` parameter file.

``f1tenth_stack/config/vesc.yaml`` is a ROS 2 parameter file: one or more node entries (``/**``,
``vesc_driver``, ...) with ``ros__parameters``, whose names map to this project's settings::

    speed_to_erpm_gain               -> vesc_speed_to_erpm_gain
    speed_to_erpm_offset             -> vesc_speed_to_erpm_offset
    steering_angle_to_servo_gain     -> vesc_steering_to_servo_gain
    steering_angle_to_servo_offset   -> vesc_steering_to_servo_offset
    servo_min, servo_max             -> vesc_servo_min, vesc_servo_max
    speed_min, speed_max (ERPM)      -> vesc_erpm_limit = min(-speed_min, speed_max)
    wheelbase                        -> wheelbase_m
    port                             -> serial

Parameters may sit directly under ``ros__parameters`` or in a nested table (``vesc_driver:``);
other names (smoother rates, current limits) are not used here and are ignored. A setting given
on the command line or in the environment wins over the file; the file wins over the defaults.
A value of the wrong type, a name given twice with different values, or a file that is not such a
parameter file is an error naming ``vesc_config``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import yaml

from vehicle_agent.settings import VehicleSettings

NAMES: Final[dict[str, str]] = {
    "speed_to_erpm_gain": "vesc_speed_to_erpm_gain",
    "speed_to_erpm_offset": "vesc_speed_to_erpm_offset",
    "steering_angle_to_servo_gain": "vesc_steering_to_servo_gain",
    "steering_angle_to_servo_offset": "vesc_steering_to_servo_offset",
    "servo_min": "vesc_servo_min",
    "servo_max": "vesc_servo_max",
    "wheelbase": "wheelbase_m",
    "port": "serial",
}


def _parameters(doc: Any, path: Path) -> list[dict[str, Any]]:
    if not isinstance(doc, dict):
        raise ValueError(f"vesc_config: {path} is not a ROS 2 parameter file (no node entries)")
    found = [
        entry["ros__parameters"]
        for entry in doc.values()
        if isinstance(entry, dict) and isinstance(entry.get("ros__parameters"), dict)
    ]
    if not found:
        raise ValueError(f"vesc_config: {path} has no ros__parameters")
    return found


def _flatten(params: dict[str, Any], out: dict[str, Any], path: Path) -> None:
    for key, value in params.items():
        if isinstance(value, dict):
            _flatten(value, out, path)
            continue
        name = str(key).rsplit("/", 1)[-1]
        if name in out and out[name] != value:
            raise ValueError(f"vesc_config: {path} sets {name} twice ({out[name]} and {value})")
        out[name] = value


def read_vesc_yaml(path: Path) -> dict[str, Any]:
    """The settings (this project's names) that ``path`` gives; raises ValueError."""
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as e:
        raise ValueError(f"vesc_config: cannot read {path}: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"vesc_config: {path} is not YAML: {e}") from None
    flat: dict[str, Any] = {}
    for params in _parameters(doc, path):
        _flatten(params, flat, path)
    values: dict[str, Any] = {}
    for theirs, ours in NAMES.items():
        if theirs not in flat:
            continue
        value = flat[theirs]
        want_str = ours == "serial"
        if want_str != isinstance(value, str) or isinstance(value, bool):
            kind = "a path" if want_str else "a number"
            raise ValueError(f"vesc_config: {theirs} in {path} must be {kind}, got {value!r}")
        values[ours] = value
    if "speed_min" in flat or "speed_max" in flat:
        low, high = flat.get("speed_min"), flat.get("speed_max")
        for name, v in (("speed_min", low), ("speed_max", high)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | float)):
                raise ValueError(f"vesc_config: {name} in {path} must be a number, got {v!r}")
        limits = [abs(float(v)) for v in (low, high) if v is not None]
        if min(limits) == 0.0:
            raise ValueError(f"vesc_config: {path} allows no speed (speed_min/speed_max 0)")
        values["vesc_erpm_limit"] = min(limits)
    return values


def apply_vesc_file(settings: VehicleSettings) -> VehicleSettings:
    """``settings`` with the calibration from ``settings.vesc_config`` where the command line and
    the environment left the default; unchanged without a file. Raises ValueError or pydantic's
    ValidationError."""
    if settings.vesc_config is None:
        return settings
    from_file = read_vesc_yaml(settings.vesc_config)
    explicit = settings.model_fields_set
    merged = settings.model_dump()
    merged.update({k: v for k, v in from_file.items() if k not in explicit})
    return VehicleSettings(**merged)
