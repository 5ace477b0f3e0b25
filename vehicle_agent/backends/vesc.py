"""VESC drive backend: speed (ERPM) and servo commands, speed read-back, over USB serial.

The car's VESC closes the motor speed loop itself (``COMM_SET_RPM``) and drives the steering servo
(``COMM_SET_SERVO_POS``); the backend converts the agent's setpoints with F1TENTH's linear maps
(``f1tenth_system/vesc`` ``ackermann_to_vesc`` and ``vesc_to_odom``)::

    erpm  = speed_to_erpm_gain * speed_mps + speed_to_erpm_offset
    servo = steering_to_servo_gain * steering_rad + steering_to_servo_offset
    speed = (erpm_measured - speed_to_erpm_offset) / speed_to_erpm_gain

and reports the yaw rate of the kinematic bicycle, ``speed * tan(steering) / wheelbase``.

Wire protocol (VESC firmware ``comm/packet.c`` and ``comm/commands.c``, big-endian)::

    0x02 len:u8 payload crc16:u16 0x03          (payload <= 255 bytes)
    0x03 len:u16 payload crc16:u16 0x03         (longer payloads)

with CRC-16/XMODEM over the payload (poly 0x1021, init 0, the firmware's ``crc16``), and payloads
``[8, erpm:i32]`` SetRPM, ``[12, round(pos*1000):i16]`` SetServoPosition, ``[7, mA:i32]``
SetCurrentBrake, ``[4]`` GetValues. The GetValues reply starts ``[4, temp_fet*10:i16,
temp_motor*10:i16, motor_A*100:i32, input_A*100:i32, id*100:i32, iq*100:i32, duty*1000:i16,
erpm:i32, v_in*10:i16, Ah*1e4:i32, Ah_charged*1e4:i32, Wh*1e4:i32, Wh_charged*1e4:i32,
tacho:i32, tacho_abs:i32, fault:u8, ...]``; the fields after the fault code differ between
firmware versions and are ignored.

Why this module frames the protocol itself instead of importing a VESC library: the protocol
library on the package index, ``pyvesc`` 1.0.5 (2017, the last release), hard-imports
``PyCRC.CRCCCITT`` while declaring a requirement ``PyCRC`` that now resolves to an unrelated
package (the ``pycrc`` C code generator), so it only imports behind a ``sys.modules`` shim; its
``GetValues`` has the pre-3.x firmware layout (six MOSFET temperatures first), so it reads the RPM
from the wrong offset of a current VESC's reply; it has no ``SetServoPosition``; and its message
registry is global, so the reply could not be redefined either. What would remain of it is a
dozen lines of framing. The fork ``pyvesc-fix`` 1.0.3 imports ``pyvesc.protocol``, a package it
does not ship, and fails to import. The framing here is small, follows the firmware source
line for line, uses ``crccheck`` for the CRC, and is tested against an independently written fake
VESC (``tests/vehicle_agent/fake_vesc.py``).

Timing: :meth:`VescBackend.apply` writes the three frames in one write, then waits at most
``reply_timeout_s`` for the GetValues reply. If none arrives it returns the last known speed and
increments ``replies_missed``; a reply that arrives late is read at the start of the next tick
and becomes the last known speed, so a slow VESC degrades to one tick of extra lag rather than
to no measurement.

Limits: a servo position outside ``[servo_min, servo_max]`` is refused with :class:`ValueError`
before anything is sent; it is never clamped. The agent limits steering upstream, so a refusal
means the agent's steering limit and this calibration disagree;
:meth:`VescConfig.steering_range_rad` gives the range the calibration allows, for a start-up check.
"""

from __future__ import annotations

import logging
import math
import os
import select
import struct
import threading
import time
from dataclasses import dataclass
from typing import Final

import serial  # type: ignore[import-untyped]
from crccheck.crc import CrcXmodem  # type: ignore[import-untyped]

from teleop_core.params import WHEELBASE_M
from teleop_runtime.closing import ClosesOnExit
from vehicle_agent.backends.base import Measurement
from vehicle_agent.backends.vesc_calibration import VescCalibration

COMM_GET_VALUES: Final = 4
COMM_SET_CURRENT_BRAKE: Final = 7
COMM_SET_RPM: Final = 8
COMM_SET_SERVO_POS: Final = 12

FRAME_END: Final = 0x03
MAX_PAYLOAD_LEN: Final = 512
"""The firmware's PACKET_MAX_PL_LEN: no VESC sends a longer payload."""
REPLY_MAX_PAYLOAD_LEN: Final = 0xFF
"""Longest reply the backend reads: GetValues replies are short frames (about 75 bytes)."""

_INT32_MIN: Final = -(2**31)
_INT32_MAX: Final = 2**31 - 1
_VALUES_PREFIX: Final = struct.Struct(">BhhiiiihihiiiiiiB")
"""GetValues reply from the command byte to the fault code (54 bytes)."""

log = logging.getLogger(__name__)

TIMEOUT_WARNING = (
    "the VESC's own command timeout cannot be read over this protocol (the firmware reports "
    "it only inside its app configuration, whose layout changes between versions): make sure "
    "App Settings > General > Timeout is set (300 ms, with a brake current), so that the motor "
    "stops by itself if this agent or its USB link dies (docs/vesc.md)"
)


def crc16(payload: bytes) -> int:
    """CRC-16/XMODEM of ``payload``, the VESC firmware's ``crc16`` (poly 0x1021, init 0)."""
    return int(CrcXmodem.calc(payload))


def encode_frame(payload: bytes) -> bytes:
    """Frame a payload as the firmware's ``packet_send_packet`` does."""
    n = len(payload)
    if n == 0:
        raise ValueError("require a non-empty payload")
    if n <= 0xFF:
        header = struct.pack(">BB", 0x02, n)
    elif n <= 0xFFFF:
        header = struct.pack(">BH", 0x03, n)
    else:
        raise ValueError(f"require payload length <= 65535, got {n}")
    return header + payload + struct.pack(">HB", crc16(payload), FRAME_END)


class FrameDecoder:
    """Stream decoder for VESC frames, resynchronising on corruption like ``packet.c``.

    Bytes that cannot start a valid frame (wrong start byte, bad length, terminator or CRC) are
    skipped one at a time; ``bad_frames`` counts frames that were complete but failed the
    terminator or CRC check. The terminator 0x03 is also the long-frame start byte, so after a
    corrupt frame a terminator can pose as a long header that waits for hundreds of bytes;
    ``max_payload_len`` = 255 accepts short frames only and rules that stall out.
    """

    def __init__(self, max_payload_len: int = MAX_PAYLOAD_LEN) -> None:
        if not 1 <= max_payload_len <= 0xFFFF:
            raise ValueError(f"require 1 <= max_payload_len <= 65535, got {max_payload_len}")
        self.max_payload_len = max_payload_len
        self._buffer = bytearray()
        self.bad_frames = 0
        """Complete frames rejected for a bad CRC or terminator."""

    def feed(self, data: bytes) -> list[bytes]:
        """Append received bytes; return the payloads of the frames completed by them."""
        self._buffer.extend(data)
        payloads: list[bytes] = []
        while self._buffer:
            start = self._buffer[0]
            if start == 0x02:
                header_len = 2
            elif start == 0x03:
                header_len = 3
            else:
                del self._buffer[0]
                continue
            if len(self._buffer) < header_len:
                break
            if header_len == 2:
                length = self._buffer[1]
                plausible = 1 <= length <= self.max_payload_len
            else:
                length = (self._buffer[1] << 8) | self._buffer[2]
                # A sender uses the short header for anything shorter (packet.c).
                plausible = 0xFF < length <= self.max_payload_len
            if not plausible:
                del self._buffer[0]
                continue
            frame_len = header_len + length + 3
            if len(self._buffer) < frame_len:
                break
            payload = bytes(self._buffer[header_len : header_len + length])
            (crc_rx,) = struct.unpack_from(">H", self._buffer, header_len + length)
            if self._buffer[frame_len - 1] != FRAME_END or crc_rx != crc16(payload):
                self.bad_frames += 1
                del self._buffer[0]
                continue
            del self._buffer[:frame_len]
            payloads.append(payload)
        return payloads


def set_rpm_payload(erpm: int) -> bytes:
    """``COMM_SET_RPM``: electrical RPM as int32."""
    return struct.pack(">Bi", COMM_SET_RPM, erpm)


def set_servo_payload(position: float) -> bytes:
    """``COMM_SET_SERVO_POS``: servo position in [0, 1] as int16 thousandths."""
    return struct.pack(">Bh", COMM_SET_SERVO_POS, round(position * 1000.0))


def set_current_brake_payload(current_a: float) -> bytes:
    """``COMM_SET_CURRENT_BRAKE``: braking current as int32 milliamperes."""
    return struct.pack(">Bi", COMM_SET_CURRENT_BRAKE, round(current_a * 1000.0))


def get_values_payload() -> bytes:
    """``COMM_GET_VALUES`` request: the command byte alone."""
    return bytes([COMM_GET_VALUES])


@dataclass(frozen=True)
class VescValues:
    """The fields of a GetValues reply that this backend reads."""

    temp_fet_c: float
    """MOSFET temperature, degC."""
    temp_motor_c: float
    """Motor temperature, degC."""
    motor_current_a: float
    """Average motor current, A."""
    input_current_a: float
    """Average battery current, A."""
    duty_cycle: float
    """Duty cycle, -1..1."""
    erpm: float
    """Electrical RPM (mechanical RPM times pole pairs)."""
    input_voltage_v: float
    """Battery voltage, V."""
    tachometer: int
    """Electrical revolutions counted times six (signed)."""
    fault_code: int
    """``mc_fault_code``; 0 is no fault."""


def decode_values(payload: bytes) -> VescValues:
    """Decode a GetValues reply payload (command byte included)."""
    if len(payload) < _VALUES_PREFIX.size:
        raise ValueError(
            f"require a GetValues reply of >= {_VALUES_PREFIX.size} bytes, got {len(payload)}"
        )
    fields = _VALUES_PREFIX.unpack_from(payload)
    cmd, t_fet, t_mot, i_mot, i_in = fields[0:5]
    duty, erpm, v_in = fields[7:10]
    tacho, fault = fields[14], fields[16]
    if cmd != COMM_GET_VALUES:
        raise ValueError(f"require command {COMM_GET_VALUES}, got {cmd}")
    return VescValues(
        temp_fet_c=t_fet / 10.0,
        temp_motor_c=t_mot / 10.0,
        motor_current_a=i_mot / 100.0,
        input_current_a=i_in / 100.0,
        duty_cycle=duty / 1000.0,
        erpm=float(erpm),
        input_voltage_v=v_in / 10.0,
        tachometer=tacho,
        fault_code=fault,
    )


@dataclass(frozen=True, kw_only=True)
class VescConfig(VescCalibration):
    """Serial port, calibration (:class:`VescCalibration`, F1TENTH's ``vesc.yaml`` by default) and
    timing of a VESC-driven car; keyword arguments only."""

    port: str
    """Serial device of the VESC: ``/dev/ttyACM0``, or a udev alias such as ``/dev/vesc``."""
    wheelbase_m: float = WHEELBASE_M.default
    """Axle distance for the kinematic-bicycle yaw rate, m."""
    reply_timeout_s: float = 0.003
    """Longest wait for a GetValues reply inside one ``apply``, s (the loop tick is 5 ms)."""
    write_timeout_s: float = 0.01
    """Longest a write may wait for space in a full output buffer, s."""
    stop_brake_current_a: float = 10.0
    """Braking current commanded by ``stop``, A; 0 sends SetRPM(0) instead (the VESC coasts)."""

    def __post_init__(self) -> None:
        if not isinstance(self.port, str) or not self.port:
            raise ValueError("port: require a non-empty device path")
        if isinstance(self.baudrate, bool) or not isinstance(self.baudrate, int):
            raise ValueError(f"baudrate: require an integer, got {self.baudrate!r}")
        if self.baudrate <= 0:
            raise ValueError(f"baudrate: require > 0, got {self.baudrate}")
        for name in ("speed_to_erpm_gain", "steering_to_servo_gain"):
            value = getattr(self, name)
            if not math.isfinite(value) or value == 0.0:
                raise ValueError(f"{name}: require a finite, nonzero gain, got {value}")
        for name in ("speed_to_erpm_offset", "steering_to_servo_offset"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ValueError(f"{name}: require a finite offset, got {value}")
        for name in ("servo_min", "servo_max"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise ValueError(f"{name}: require a value in [0, 1], got {value}")
        if not self.servo_min < self.servo_max:
            raise ValueError(
                f"servo_min: require servo_min < servo_max, "
                f"got {self.servo_min} >= {self.servo_max}"
            )
        if not self.servo_min <= self.steering_to_servo_offset <= self.servo_max:
            raise ValueError(
                "steering_to_servo_offset: require the centred servo position within "
                f"[{self.servo_min}, {self.servo_max}], got {self.steering_to_servo_offset}"
            )
        if self.erpm_limit is not None and not (
            math.isfinite(self.erpm_limit) and self.erpm_limit > 0.0
        ):
            raise ValueError(f"erpm_limit: require > 0, got {self.erpm_limit}")
        if not (math.isfinite(self.wheelbase_m) and self.wheelbase_m > 0.0):
            raise ValueError(f"wheelbase_m: require > 0, got {self.wheelbase_m}")
        for name in ("reply_timeout_s", "write_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 < value <= 1.0):
                raise ValueError(f"{name}: require a value in (0, 1] s, got {value}")
        if not (math.isfinite(self.stop_brake_current_a) and self.stop_brake_current_a >= 0.0):
            raise ValueError(f"stop_brake_current_a: require >= 0, got {self.stop_brake_current_a}")

    def steering_range_rad(self) -> tuple[float, float]:
        """Steering angles (low, high), rad, whose servo positions lie in [servo_min, servo_max]."""
        a = (self.servo_min - self.steering_to_servo_offset) / self.steering_to_servo_gain
        b = (self.servo_max - self.steering_to_servo_offset) / self.steering_to_servo_gain
        return (min(a, b), max(a, b))

    def max_speed_mps(self) -> float | None:
        """The largest speed, either direction, whose ERPM is within ``erpm_limit`` (None: no
        limit); 0 or less when the offset alone exceeds it."""
        if self.erpm_limit is None:
            return None
        forward = (self.erpm_limit - self.speed_to_erpm_offset) / abs(self.speed_to_erpm_gain)
        backward = (self.erpm_limit + self.speed_to_erpm_offset) / abs(self.speed_to_erpm_gain)
        return min(forward, backward)


def speed_to_erpm(speed_mps: float, config: VescConfig) -> int:
    """ERPM command for a wheel speed, rounded to the int32 the protocol carries."""
    erpm = config.speed_to_erpm_gain * speed_mps + config.speed_to_erpm_offset
    if not (math.isfinite(erpm) and _INT32_MIN <= erpm <= _INT32_MAX):
        raise ValueError(f"require an ERPM representable as int32, got {erpm} for {speed_mps} m/s")
    if config.erpm_limit is not None and abs(erpm) > config.erpm_limit:
        raise ValueError(
            f"speed {speed_mps} m/s maps to {erpm} ERPM, beyond the limit of "
            f"{config.erpm_limit} ERPM (refused, not clamped)"
        )
    return round(erpm)


def erpm_to_speed(erpm: float, config: VescConfig) -> float:
    """Wheel speed, m/s, for a measured ERPM."""
    return (erpm - config.speed_to_erpm_offset) / config.speed_to_erpm_gain


def steering_to_servo(steering_rad: float, config: VescConfig) -> float:
    """Servo position for a steering angle; raises ValueError outside [servo_min, servo_max]."""
    servo = config.steering_to_servo_gain * steering_rad + config.steering_to_servo_offset
    if not (math.isfinite(servo) and config.servo_min <= servo <= config.servo_max):
        low, high = config.steering_range_rad()
        raise ValueError(
            f"steering {steering_rad} rad maps to servo position {servo}, outside "
            f"[{config.servo_min}, {config.servo_max}]; this calibration allows steering in "
            f"[{low:.4f}, {high:.4f}] rad (refused, not clamped)"
        )
    return servo


def bicycle_yaw_rate(speed_mps: float, steering_rad: float, wheelbase_m: float) -> float:
    """Kinematic bicycle yaw rate, rad/s: ``v * tan(delta) / L``."""
    return speed_mps * math.tan(steering_rad) / wheelbase_m


class VescBackend(ClosesOnExit):
    """Drive backend for a VESC on a serial port; opens the port on construction.

    Counters (read them, do not write them): ``requests_sent`` GetValues requests written,
    ``replies_received`` GetValues replies decoded, ``replies_missed`` ticks whose reply did not
    arrive within ``reply_timeout_s``, ``bad_frames`` received frames with a bad CRC or terminator,
    ``write_timeouts`` writes abandoned because the output buffer stayed full.
    ``last_values`` is the most recent decoded reply, or None.
    """

    name = "vesc"

    def __init__(self, config: VescConfig) -> None:
        self.config = config
        self.requests_sent = 0
        self.replies_received = 0
        self.replies_missed = 0
        self.last_values: VescValues | None = None
        self._decoder = FrameDecoder(max_payload_len=REPLY_MAX_PAYLOAD_LEN)
        self._speed_mps = 0.0
        self._lock = threading.Lock()
        self._closed = False
        self.write_timeouts = 0
        self._serial = serial.Serial(
            port=config.port, baudrate=config.baudrate, timeout=0, exclusive=True
        )
        self._fd: int = self._serial.fileno()
        os.set_blocking(self._fd, False)
        self._serial.reset_input_buffer()
        log.warning(TIMEOUT_WARNING)

    @property
    def bad_frames(self) -> int:
        """Received frames rejected for a bad CRC or terminator."""
        return self._decoder.bad_frames

    @property
    def closed(self) -> bool:
        """True once ``close`` has run."""
        return self._closed

    def apply(self, speed_setpoint_mps: float, steering_rad: float, dt: float) -> Measurement:
        """Command speed and steering, request and read back the motor speed.

        ``dt`` is unused: the VESC closes its own speed loop. Raises ValueError, before anything
        is sent, when the steering angle maps outside the servo range or an input is not finite.
        """
        if not math.isfinite(steering_rad):
            raise ValueError(f"require a finite steering angle, got {steering_rad}")
        erpm = speed_to_erpm(speed_setpoint_mps, self.config)
        servo = steering_to_servo(steering_rad, self.config)
        with self._lock:
            if self._closed:
                raise RuntimeError("VescBackend is closed")
            self._ingest(self._serial.read(4096))
            self._write(
                encode_frame(set_servo_payload(servo))
                + encode_frame(set_rpm_payload(erpm))
                + encode_frame(get_values_payload())
            )
            self.requests_sent += 1
            if not self._await_reply(time.monotonic() + self.config.reply_timeout_s):
                self.replies_missed += 1
            speed = self._speed_mps
        return Measurement(
            speed_mps=speed,
            yaw_rate_rps=bicycle_yaw_rate(speed, steering_rad, self.config.wheelbase_m),
            steering_rad=steering_rad,
        )

    def stop(self) -> None:
        """Brake (or SetRPM(0) when ``stop_brake_current_a`` is 0) and centre the servo.

        Safe to repeat; does nothing once the backend is closed.
        """
        if self.config.stop_brake_current_a > 0.0:
            drive = set_current_brake_payload(self.config.stop_brake_current_a)
        else:
            drive = set_rpm_payload(speed_to_erpm(0.0, self.config))
        centre = set_servo_payload(self.config.steering_to_servo_offset)
        with self._lock:
            if self._closed:
                return
            self._write(encode_frame(drive) + encode_frame(centre))

    def close(self) -> None:
        """Stop, then release the port; safe to repeat."""
        try:
            self.stop()
        finally:
            with self._lock:
                if not self._closed:
                    self._closed = True
                    self._serial.close()

    def _write(self, data: bytes) -> None:
        """Write all of ``data``, waiting at most ``write_timeout_s`` for buffer space.

        pyserial's own ``write`` with a write timeout also raises when a write that went through
        returns after the deadline (a thread switch is enough), so the descriptor is written here
        and the deadline only bounds waiting for a full output buffer (a VESC that stopped
        reading). Raises ``serial.SerialTimeoutException`` then, and counts ``write_timeouts``.
        """
        view = memoryview(data)
        deadline = time.monotonic() + self.config.write_timeout_s
        while view:
            try:
                view = view[os.write(self._fd, view) :]
                continue
            except BlockingIOError:
                pass
            remaining = deadline - time.monotonic()
            if remaining <= 0.0 or not select.select([], [self._fd], [], remaining)[1]:
                self.write_timeouts += 1
                raise serial.SerialTimeoutException(
                    f"VESC on {self.config.port}: output buffer full for "
                    f"{self.config.write_timeout_s} s, {len(view)} of {len(data)} bytes unsent"
                )

    def _await_reply(self, deadline: float) -> bool:
        """Read until a GetValues reply arrives or ``deadline`` (monotonic) passes."""
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return False
            select.select([self._fd], [], [], remaining)
            if self._ingest(self._serial.read(4096)):
                return True

    def _ingest(self, data: bytes) -> bool:
        """Decode received bytes; return True when they held at least one GetValues reply."""
        got_reply = False
        for payload in self._decoder.feed(data):
            if payload[0] != COMM_GET_VALUES:
                continue
            try:
                values = decode_values(payload)
            except ValueError:
                self._decoder.bad_frames += 1
                continue
            self.last_values = values
            self._speed_mps = erpm_to_speed(values.erpm, self.config)
            self.replies_received += 1
            got_reply = True
        return got_reply
