"""VESC backend against a fake VESC on a pseudo-terminal (see ``fake_vesc.py``)."""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from collections.abc import Iterator
from dataclasses import replace

import pytest
import serial
from fake_vesc import (
    COMM_GET_VALUES,
    COMM_SET_CURRENT_BRAKE,
    COMM_SET_RPM,
    COMM_SET_SERVO_POS,
    FakeVesc,
    crc16_xmodem,
    frame,
    values_reply,
)
from hypothesis import given
from hypothesis import strategies as st

from vehicle_agent.backends.base import DriveBackend
from vehicle_agent.backends.vesc import (
    FrameDecoder,
    VescBackend,
    VescConfig,
    crc16,
    decode_values,
    encode_frame,
    get_values_payload,
    set_rpm_payload,
    set_servo_payload,
    steering_to_servo,
)

TICK_S = 0.005


@pytest.fixture
def fake() -> Iterator[FakeVesc]:
    with FakeVesc(time_constant_s=0.05) as vesc:
        yield vesc


@pytest.fixture
def config(fake: FakeVesc) -> VescConfig:
    # Generous reply timeout: a loaded CI machine may schedule the fake's thread late.
    return VescConfig(port=fake.port, reply_timeout_s=0.05)


@pytest.fixture
def backend(config: VescConfig) -> Iterator[VescBackend]:
    vesc = VescBackend(config)
    yield vesc
    vesc.close()


def test_is_a_drive_backend(backend: VescBackend) -> None:
    as_protocol: DriveBackend = backend
    assert as_protocol.name == "vesc"


def test_known_frames() -> None:
    # The GetValues request every VESC tool sends, and the CRC-16/XMODEM check value.
    assert encode_frame(get_values_payload()) == bytes.fromhex("02 01 04 40 84 03")
    assert crc16(b"123456789") == 0x31C3 == crc16_xmodem(b"123456789")


@given(st.binary(min_size=1, max_size=300), st.binary(max_size=20))
def test_frame_round_trip_after_garbage(payload: bytes, garbage: bytes) -> None:
    decoder = FrameDecoder()
    out = decoder.feed(garbage.replace(b"\x02", b"").replace(b"\x03", b"") + encode_frame(payload))
    assert out == [payload]
    assert crc16(payload) == crc16_xmodem(payload)


def test_decoder_rejects_bad_crc_and_resyncs() -> None:
    good = encode_frame(set_rpm_payload(1000))
    bad = bytearray(good)
    bad[-2] ^= 0x40
    decoder = FrameDecoder()
    assert decoder.feed(bytes(bad) + good) == [set_rpm_payload(1000)]
    assert decoder.bad_frames == 1
    # Short frames only: a terminator posing as a long header is skipped at once.
    short_only = FrameDecoder(max_payload_len=255)
    long_header = bytes([0x03, 0x01, 0x00])
    assert short_only.feed(long_header + good) == [set_rpm_payload(1000)]


def test_decode_values_reads_firmware_layout() -> None:
    values = decode_values(values_reply(-9228.0, v_in=11.9, fault=3))
    assert values.erpm == -9228.0
    assert values.input_voltage_v == pytest.approx(11.9)
    assert values.temp_fet_c == pytest.approx(35.0)
    assert values.motor_current_a == pytest.approx(1.5)
    assert values.tachometer == 1234
    assert values.fault_code == 3
    with pytest.raises(ValueError, match="GetValues reply"):
        decode_values(values_reply(0.0)[:40])


def test_round_trip_commands(fake: FakeVesc, backend: VescBackend) -> None:
    steering = 0.1
    backend.apply(2.0, steering, TICK_S)
    assert fake.values(COMM_SET_RPM) == [9228.0]
    (servo,) = fake.values(COMM_SET_SERVO_POS)
    assert servo == pytest.approx(-1.2135 * steering + 0.5304, abs=1e-3)
    assert fake.count(COMM_GET_VALUES) == 1
    assert fake.bad_frames == 0
    assert fake.malformed == 0


def test_speed_converges_and_yaw_rate_is_kinematic(fake: FakeVesc, backend: VescBackend) -> None:
    steering = -0.2
    measurement = backend.apply(2.0, steering, TICK_S)
    deadline = time.monotonic() + 2.0
    while abs(measurement.speed_mps - 2.0) > 0.01 and time.monotonic() < deadline:
        time.sleep(TICK_S)
        measurement = backend.apply(2.0, steering, TICK_S)
    assert measurement.speed_mps == pytest.approx(2.0, abs=0.01)
    assert backend.last_values is not None
    assert measurement.speed_mps == pytest.approx(backend.last_values.erpm / 4614.0)
    assert measurement.yaw_rate_rps == pytest.approx(
        measurement.speed_mps * math.tan(steering) / 0.33
    )
    assert measurement.steering_rad == steering
    # A reply later than the timeout counts as a miss and is still received on the next tick.
    assert backend.requests_sent - backend.replies_missed <= backend.replies_received
    assert backend.replies_received <= backend.requests_sent
    assert backend.replies_received > 0
    assert backend.bad_frames == 0


def test_reverse_speed_reads_back_negative(backend: VescBackend) -> None:
    measurement = backend.apply(-1.0, 0.0, TICK_S)
    for _ in range(100):
        time.sleep(TICK_S)
        measurement = backend.apply(-1.0, 0.0, TICK_S)
    assert measurement.speed_mps == pytest.approx(-1.0, abs=0.02)
    assert measurement.yaw_rate_rps == 0.0


def test_stop_brakes_and_centres(fake: FakeVesc, backend: VescBackend) -> None:
    backend.apply(2.0, 0.2, TICK_S)
    backend.stop()
    assert fake.wait_for(lambda: fake.count(COMM_SET_SERVO_POS) == 2)
    assert fake.values(COMM_SET_CURRENT_BRAKE) == [10.0]
    assert fake.values(COMM_SET_SERVO_POS)[-1] == pytest.approx(0.5304, abs=1e-3)


def test_stop_without_brake_current_sends_zero_rpm(fake: FakeVesc, config: VescConfig) -> None:
    with VescBackend(replace(config, stop_brake_current_a=0.0)) as vesc:
        vesc.apply(2.0, 0.0, TICK_S)
        vesc.stop()
        assert fake.wait_for(lambda: fake.count(COMM_SET_SERVO_POS) == 2)
        assert fake.values(COMM_SET_RPM) == [9228.0, 0.0]
        assert fake.values(COMM_SET_SERVO_POS)[-1] == pytest.approx(0.5304, abs=1e-3)
    assert fake.count(COMM_SET_CURRENT_BRAKE) == 0


def test_stop_and_close_are_idempotent(fake: FakeVesc, config: VescConfig) -> None:
    vesc = VescBackend(config)
    vesc.stop()
    vesc.stop()
    vesc.close()
    vesc.close()
    vesc.stop()
    assert vesc.closed
    assert fake.wait_for(lambda: fake.count(COMM_SET_CURRENT_BRAKE) == 3)
    time.sleep(0.05)
    assert fake.count(COMM_SET_CURRENT_BRAKE) == 3
    with pytest.raises(RuntimeError, match="closed"):
        vesc.apply(0.0, 0.0, TICK_S)
    # The port was released: the exclusive lock can be taken again.
    serial.Serial(config.port, exclusive=True).close()


def test_exclusive_port(backend: VescBackend, config: VescConfig) -> None:
    with pytest.raises(serial.SerialException):
        VescBackend(config)


def test_silent_vesc_returns_last_speed_promptly(fake: FakeVesc, config: VescConfig) -> None:
    with VescBackend(replace(config, reply_timeout_s=0.003)) as vesc:
        fake.reply_delay_s = 0.0
        for _ in range(40):
            last = vesc.apply(1.0, 0.0, TICK_S)
            time.sleep(TICK_S)
        assert last.speed_mps > 0.1
        fake.answering = False
        time.sleep(0.02)
        vesc.apply(1.0, 0.0, TICK_S)  # drains any reply still in flight
        held = vesc.apply(1.0, 0.0, TICK_S).speed_mps
        missed = vesc.replies_missed
        durations = []
        for _ in range(10):
            t0 = time.monotonic()
            measurement = vesc.apply(1.0, 0.1, TICK_S)
            durations.append(time.monotonic() - t0)
            assert measurement.speed_mps == held
            assert measurement.yaw_rate_rps == pytest.approx(held * math.tan(0.1) / 0.33)
        assert vesc.replies_missed == missed + 10
        # 3 ms reply timeout; the margins are for a loaded machine's scheduling.
        assert sorted(durations)[5] < 0.02
        assert max(durations) < 0.1
        # Commands still go out while the replies are missing.
        assert fake.values(COMM_SET_RPM)[-1] == 4614.0


def test_late_reply_is_used_on_the_next_tick(fake: FakeVesc, config: VescConfig) -> None:
    with VescBackend(replace(config, reply_timeout_s=0.003)) as vesc:
        fake.reply_delay_s = 0.03
        vesc.apply(1.0, 0.0, TICK_S)
        assert vesc.replies_missed == 1
        assert vesc.replies_received == 0
        time.sleep(0.06)
        fake.reply_delay_s = 0.0
        vesc.apply(1.0, 0.0, TICK_S)
        assert vesc.replies_received >= 1


def test_full_output_buffer_times_out(fake: FakeVesc, config: VescConfig) -> None:
    with VescBackend(replace(config, write_timeout_s=0.02)) as vesc:
        fake.reading = False
        time.sleep(0.05)  # let the fake's thread leave its read
        fd = os.open(fake.port, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            # The kernel moves queued bytes on to the reader's buffer asynchronously: fill until
            # a pass after a pause gets nothing in.
            for _ in range(100):
                written = 0
                with contextlib.suppress(BlockingIOError):
                    while True:
                        written += os.write(fd, bytes(256))
                if written == 0:
                    break
                time.sleep(0.02)
            t0 = time.monotonic()
            with pytest.raises(serial.SerialTimeoutException, match="buffer full"):
                vesc.apply(1.0, 0.0, TICK_S)
            assert time.monotonic() - t0 < 0.5
            assert vesc.write_timeouts == 1
        finally:
            os.close(fd)
            fake.reading = True


def test_corrupt_reply_is_rejected(fake: FakeVesc, config: VescConfig) -> None:
    with VescBackend(replace(config, reply_timeout_s=0.02)) as vesc:
        fake.corrupt_replies = True
        measurement = vesc.apply(2.0, 0.0, TICK_S)
        assert vesc.bad_frames >= 1
        assert vesc.replies_missed == 1
        assert measurement.speed_mps == 0.0


def test_fake_flags_bad_crc(fake: FakeVesc) -> None:
    good = frame(bytes([COMM_SET_RPM]) + (1500).to_bytes(4, "big", signed=True))
    bad = bytearray(good)
    bad[3] ^= 0xFF
    fd = os.open(fake.port, os.O_RDWR | os.O_NOCTTY)
    try:
        os.write(fd, bytes(bad) + good)
        assert fake.wait_for(lambda: fake.count(COMM_SET_RPM) == 1)
    finally:
        os.close(fd)
    assert fake.bad_frames == 1
    assert fake.values(COMM_SET_RPM) == [1500.0]


def test_out_of_range_servo_is_refused_not_clamped(fake: FakeVesc, backend: VescBackend) -> None:
    low, high = backend.config.steering_range_rad()
    assert low == pytest.approx((0.85 - 0.5304) / -1.2135)
    assert high == pytest.approx((0.15 - 0.5304) / -1.2135)
    backend.apply(0.5, high - 1e-9, TICK_S)
    backend.apply(0.5, low + 1e-9, TICK_S)
    before = len(fake.received)
    for steering in (high + 0.01, low - 0.01, 0.5):
        with pytest.raises(ValueError, match="outside"):
            backend.apply(0.5, steering, TICK_S)
    time.sleep(0.02)
    assert len(fake.received) == before
    with pytest.raises(ValueError, match="finite"):
        backend.apply(0.5, math.nan, TICK_S)
    with pytest.raises(ValueError, match="ERPM"):
        backend.apply(math.inf, 0.0, TICK_S)


def test_servo_mapping_matches_f1tenth() -> None:
    config = VescConfig(port="/dev/null")
    assert steering_to_servo(0.0, config) == pytest.approx(0.5304)
    assert steering_to_servo(0.25, config) == pytest.approx(0.5304 - 1.2135 * 0.25)
    assert set_servo_payload(0.5304) == bytes([COMM_SET_SERVO_POS]) + (530).to_bytes(2, "big")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("port", ""),
        ("baudrate", 0),
        ("speed_to_erpm_gain", 0.0),
        ("speed_to_erpm_gain", math.nan),
        ("speed_to_erpm_offset", math.inf),
        ("steering_to_servo_gain", 0.0),
        ("steering_to_servo_gain", -math.inf),
        ("steering_to_servo_offset", 0.9),
        ("servo_min", -0.1),
        ("servo_max", 1.5),
        ("servo_min", 0.9),
        ("wheelbase_m", 0.0),
        ("reply_timeout_s", 0.0),
        ("write_timeout_s", math.nan),
        ("stop_brake_current_a", -1.0),
    ],
)
def test_invalid_config_names_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        VescConfig(**{"port": "/dev/ttyACM0", field: value})  # type: ignore[arg-type]


def test_defaults_are_f1tenth() -> None:
    config = VescConfig(port="/dev/ttyACM0")
    assert (config.speed_to_erpm_gain, config.speed_to_erpm_offset) == (4614.0, 0.0)
    assert (config.steering_to_servo_gain, config.steering_to_servo_offset) == (-1.2135, 0.5304)
    assert (config.servo_min, config.servo_max) == (0.15, 0.85)
    assert config.baudrate == 115200
    assert config.wheelbase_m == 0.33


def test_open_warns_to_set_the_vescs_own_timeout(
    fake: FakeVesc, config: VescConfig, caplog: pytest.LogCaptureFixture
) -> None:
    with (
        caplog.at_level(logging.WARNING, logger="vehicle_agent.backends.vesc"),
        VescBackend(config),
    ):
        pass
    assert any(
        "Timeout" in r.getMessage() and "docs/vesc.md" in r.getMessage() for r in caplog.records
    )
