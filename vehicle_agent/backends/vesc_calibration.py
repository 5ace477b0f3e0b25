"""A VESC-driven car's calibration, with F1TENTH's ``vesc.yaml`` as the defaults.

One definition for the backend's :class:`~vehicle_agent.backends.vesc.VescConfig` (which extends
it with the port and its timeouts) and for the agent's ``VEHICLE_VESC_*`` settings; this module
imports nothing but the standard library, so the settings load without the serial libraries.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class VescCalibration:
    """The linear maps between the agent's setpoints and the VESC's units (``f1tenth_system/vesc``
    ``ackermann_to_vesc`` and ``vesc_to_odom``), and the serial link's baud rate."""

    baudrate: int = 115200
    """Baud rate; the VESC's USB CDC port ignores it, a UART link must match the VESC app config."""
    speed_to_erpm_gain: float = 4614.0
    """ERPM per m/s of wheel speed (pole pairs, gearing and wheel radius in one number)."""
    speed_to_erpm_offset: float = 0.0
    """ERPM commanded at zero speed."""
    steering_to_servo_gain: float = -1.2135
    """Servo position units per rad of steering (negative: servo increases to the right)."""
    steering_to_servo_offset: float = 0.5304
    """Servo position for straight ahead; also the centred position sent by ``stop``."""
    servo_min: float = 0.15
    """Smallest servo position the linkage allows, in [0, 1]."""
    servo_max: float = 0.85
    """Largest servo position the linkage allows, in [0, 1]."""
    erpm_limit: float | None = None
    """Largest ERPM magnitude commanded (f1tenth's ``speed_min``/``speed_max``); a speed beyond
    it is refused. None: only the int32 range."""


DEFAULT = VescCalibration()
"""F1TENTH's calibration."""
