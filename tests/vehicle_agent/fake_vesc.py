"""A fake VESC speaking the serial protocol on a pseudo-terminal.

It is written from the VESC firmware (``comm/packet.c``, ``comm/commands.c``) independently of
``vehicle_agent.backends.vesc``: its own bitwise CRC-16/XMODEM, its own byte slicing, its own
reply encoder, so a wrong encoding in the backend fails the tests instead of agreeing with itself.

The backend opens ``FakeVesc.port`` (the pty's slave side) like a real ``/dev/ttyACM0``; a thread
reads the master side, decodes frames, records every command in ``received``, simulates the motor
ERPM as a first-order lag toward the commanded ERPM (braking: toward zero) and answers GetValues
with a full firmware 5/6 reply.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

COMM_GET_VALUES = 4
COMM_SET_CURRENT_BRAKE = 7
COMM_SET_RPM = 8
COMM_SET_SERVO_POS = 12

_EXPECTED_LEN = {
    COMM_GET_VALUES: 1,
    COMM_SET_CURRENT_BRAKE: 5,
    COMM_SET_RPM: 5,
    COMM_SET_SERVO_POS: 3,
}


def crc16_xmodem(data: bytes) -> int:
    """Bit-by-bit CRC-16/XMODEM (poly 0x1021, init 0, no reflection)."""
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def frame(payload: bytes) -> bytes:
    """A short (<= 255 byte payload) VESC frame."""
    assert 0 < len(payload) <= 255
    return (
        bytes([0x02, len(payload)]) + payload + crc16_xmodem(payload).to_bytes(2, "big") + b"\x03"
    )


def _i16(value: float) -> bytes:
    return int(value).to_bytes(2, "big", signed=True)


def _i32(value: float) -> bytes:
    return int(value).to_bytes(4, "big", signed=True)


def values_reply(erpm: float, *, v_in: float = 12.3, fault: int = 0) -> bytes:
    """GetValues reply payload in the firmware 5/6 layout (all 22 mask bits)."""
    return b"".join(
        [
            bytes([COMM_GET_VALUES]),
            _i16(35.0 * 10),  # temp_fet
            _i16(28.0 * 10),  # temp_motor
            _i32(1.5 * 100),  # avg motor current
            _i32(0.8 * 100),  # avg input current
            _i32(0.0),  # avg id
            _i32(1.5 * 100),  # avg iq
            _i16(0.1 * 1000),  # duty
            _i32(round(erpm)),
            _i16(v_in * 10),
            _i32(0.01 * 1e4),  # amp hours
            _i32(0.0),  # amp hours charged
            _i32(0.12 * 1e4),  # watt hours
            _i32(0.0),  # watt hours charged
            _i32(1234),  # tachometer
            _i32(5678),  # tachometer abs
            bytes([fault]),
            _i32(0.0),  # pid_pos_now
            bytes([0]),  # controller id
            _i16(35.0 * 10) * 3,  # temp mos 1..3
            _i32(0.0),  # avg vd
            _i32(0.0),  # avg vq
            bytes([0]),  # status
        ]
    )


@dataclass(frozen=True)
class Received:
    """One frame the fake decoded."""

    t: float
    """Monotonic arrival time, s."""
    command: int
    """Command byte, or -1 for a frame rejected by CRC or terminator."""
    value: float | None
    """Decoded argument: ERPM, servo position, brake current in A; None for requests."""
    payload: bytes


class FakeVesc:
    """A VESC on a pty. Use as a context manager; ``port`` is the device to open."""

    def __init__(self, *, time_constant_s: float = 0.05) -> None:
        self.time_constant_s = time_constant_s
        self.answering = True
        """Answer GetValues; set False to simulate a VESC that stops replying."""
        self.reply_delay_s = 0.0
        """Delay before each GetValues reply is written."""
        self.corrupt_replies = False
        """Flip a CRC bit in every reply."""
        self.reading = True
        """Read the port; set False to let the host's output buffer fill up."""
        self.received: list[Received] = []
        self.bad_frames = 0
        self.malformed = 0
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._buffer = bytearray()
        self._erpm = 0.0
        self._target_erpm = 0.0
        self._t_model = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="fake-vesc", daemon=True)

    def __enter__(self) -> FakeVesc:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)

    @property
    def erpm(self) -> float:
        """Simulated motor ERPM now."""
        with self._lock:
            return self._advance(time.monotonic())

    def values(self, command: int) -> list[float | None]:
        """Arguments of the received frames with this command byte, oldest first."""
        with self._lock:
            return [r.value for r in self.received if r.command == command]

    def count(self, command: int) -> int:
        with self._lock:
            return sum(1 for r in self.received if r.command == command)

    def wait_for(self, condition: Callable[[], bool], timeout_s: float = 2.0) -> bool:
        """Poll ``condition`` until it holds or ``timeout_s`` passes."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(0.001)
        return condition()

    def _advance(self, now: float) -> float:
        dt = max(0.0, now - self._t_model)
        self._erpm += (self._target_erpm - self._erpm) * (
            1.0 - math.exp(-dt / self.time_constant_s)
        )
        self._t_model = now
        return self._erpm

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self.reading:
                time.sleep(0.001)
                continue
            ready, _, _ = select.select([self._master], [], [], 0.01)
            if not ready or not self.reading:
                continue
            try:
                data = os.read(self._master, 4096)
            except OSError:
                continue
            self._buffer.extend(data)
            for payload in self._frames():
                self._handle(payload)

    def _frames(self) -> list[bytes]:
        out: list[bytes] = []
        buf = self._buffer
        while buf:
            if buf[0] != 0x02 or (len(buf) >= 2 and buf[1] == 0):
                del buf[0]
                continue
            if len(buf) < 2 or len(buf) < buf[1] + 5:
                break
            n = buf[1]
            payload = bytes(buf[2 : 2 + n])
            crc = (buf[2 + n] << 8) | buf[3 + n]
            if buf[4 + n] != 0x03 or crc != crc16_xmodem(payload):
                with self._lock:
                    self.bad_frames += 1
                    self.received.append(Received(time.monotonic(), -1, None, bytes(buf[: 5 + n])))
                del buf[0]
                continue
            del buf[: 5 + n]
            out.append(payload)
        return out

    def _handle(self, payload: bytes) -> None:
        now = time.monotonic()
        command = payload[0]
        if _EXPECTED_LEN.get(command) != len(payload):
            with self._lock:
                self.malformed += 1
                self.received.append(Received(now, command, None, payload))
            return
        value: float | None = None
        with self._lock:
            self._advance(now)
            if command == COMM_SET_RPM:
                value = float(int.from_bytes(payload[1:5], "big", signed=True))
                self._target_erpm = value
            elif command == COMM_SET_SERVO_POS:
                value = int.from_bytes(payload[1:3], "big", signed=True) / 1000.0
            elif command == COMM_SET_CURRENT_BRAKE:
                value = int.from_bytes(payload[1:5], "big", signed=True) / 1000.0
                self._target_erpm = 0.0
            self.received.append(Received(now, command, value, payload))
            erpm = self._erpm
        if command == COMM_GET_VALUES and self.answering:
            if self.reply_delay_s > 0.0:
                time.sleep(self.reply_delay_s)
            reply = bytearray(frame(values_reply(erpm)))
            if self.corrupt_replies:
                reply[-2] ^= 0x01
            os.write(self._master, bytes(reply))
