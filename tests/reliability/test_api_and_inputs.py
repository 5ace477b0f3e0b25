"""Reliability tests 8, 10 and 12 (docs/reliability.md): the token on every mutating route and
both WebSockets, hostile zenoh payloads on every key, and the G29 unplugged during a drive."""

from __future__ import annotations

import json
import time
from typing import Any

import httpx
import pytest
import zenoh
from evdev import ecodes
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from station.inputs.g29 import G29Wheel
from teleop_core.keys import vehicle_keys
from teleop_core.wire import MAGIC, WIRE_VERSION
from tests.reliability.conftest import System
from tests.reliability.helpers import STOPPED_MPS, TOKEN, state, wait_speed
from tests.station.live import wait_until
from tests.station.test_g29 import FakeG29Device

MUTATING = {"POST", "PATCH", "PUT", "DELETE"}


def _mutating_routes(s: System) -> list[tuple[str, str]]:
    """Every mutating operation in the station's OpenAPI schema."""
    schema = httpx.get(s.station.url + "/openapi.json", timeout=10).json()
    out = []
    for path, ops in schema["paths"].items():
        for method in ops:
            if method.upper() in MUTATING:
                out.append(
                    (method.upper(), path.replace("{run_id}", "x").replace("{fault_id}", "1"))
                )
    return sorted(out)


def test_8_token_on_every_mutating_route_and_both_websockets(system: System) -> None:
    """8. With a token configured: every mutating route answers 401 without it and with a wrong
    one (and changes nothing); both WebSockets refuse a missing or wrong token (401) and a
    foreign ``Origin`` even with the right token (403)."""
    s = system
    routes = _mutating_routes(s)
    assert ("POST", "/api/faults") in routes and ("PATCH", "/api/config") in routes
    version = s.station.runtime.store.version
    with httpx.Client(base_url=s.station.url, timeout=10) as anon:
        for method, path in routes:
            for headers in ({}, {"Authorization": "Bearer wrong-token-123"}):
                r = anon.request(method, path, headers=headers, json={})
                assert r.status_code == 401, (method, path, headers, r.status_code)
    assert s.station.runtime.store.version == version
    assert not s.station.runtime.faults.active(time.monotonic())
    ws = s.station.url.replace("http://", "ws://")
    for path in ("/ws/telemetry", "/ws/input"):
        for query, origin, code in (
            ("", None, 401),
            ("?token=wrong-token-123", None, 401),
            (f"?token={TOKEN}", "http://evil.example", 403),
        ):
            with pytest.raises(InvalidStatus) as exc:
                connect(ws + path + query, origin=origin, open_timeout=5)  # type: ignore[arg-type]
            assert exc.value.response.status_code == code, (path, query, origin)
        with connect(f"{ws}{path}?token={TOKEN}", open_timeout=5):
            pass
    print(f"\n[8] {len(routes)} mutating routes x 2 and 2 WebSockets x 3 refused as required")


def _garbage() -> list[bytes]:
    header = MAGIC + bytes([WIRE_VERSION, 1, 4]) + b"car0"
    return [
        b"",
        b"\x00",
        b"TW",
        header,
        header + b"\x00" * 78,
        header + b"\xff" * 80,
        MAGIC + bytes([WIRE_VERSION, 9, 4]) + b"car0" + b"\x00" * 79,
        MAGIC + bytes([WIRE_VERSION, 1, 200]) + b"car0",
        b"\xff" * 1_000_000,
        b"{",
        b"[" * 100_000,
        json.dumps({"schema": 1}).encode(),
        json.dumps({"schema": 1, "vehicle_id": "car0", "version": 1, "faults": [{}]}).encode(),
        json.dumps({"schema": 1, "vehicle_id": "car0", "version": 1, "faults": "x"}).encode(),
        b'{"schema": 1, "vehicle_id": "car0", "delay_s": NaN}',
        "ünïcode".encode() * 1000,
    ]


def _counters(s: System) -> tuple[int, int, int]:
    rt = s.station.runtime
    wait_until(lambda: rt.link.status_at > time.monotonic() - 0.05, 3, "a fresh status")
    st = rt.link.status
    assert st is not None
    return st["dropped"]["malformed"], rt.controller.dropped["malformed"], rt.link.status_dropped


def test_10_malformed_and_oversized_payloads_are_dropped_and_counted(sys_: System) -> None:
    """10. Malformed and oversized payloads on every key of the vehicle (command, config,
    faults, feedback, status, and queries on time): each one dropped and counted where it is
    received; both processes keep running and the car still obeys."""
    s = sys_
    k = vehicle_keys("car0")
    bad = _garbage()
    v0, st0, status0 = _counters(s)
    session = s.tap.session
    for key in (k.command, k.config, k.faults, k.feedback, k.status):
        for data in bad:
            # blocking rather than dropped when zenoh's queue is full: the test counts what the
            # receivers do with every payload, not what a burst on a loaded machine loses
            session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
    for data in bad[:4]:
        list(session.get(k.time, payload=data, timeout=1.0))
    n = len(bad)
    expected = (v0 + 3 * n, st0 + n, status0 + n)
    # each key's receiver counts as it takes the payloads in, and the car's count reaches the
    # station in its next status: on a loaded machine that can take more than a second
    deadline = time.monotonic() + 10.0
    while True:
        got = _counters(s)
        if all(c >= e for c, e in zip(got, expected, strict=True)):
            break
        assert time.monotonic() < deadline, f"counted {got} of {expected} after 10 s"
        time.sleep(0.1)
    time.sleep(0.5)  # then nothing is counted twice, or late
    v1, st1, status1 = _counters(s)
    assert v1 - v0 == 3 * n, (v1 - v0, 3 * n)
    assert st1 - st0 == n
    assert status1 - status0 == n
    assert s.vehicle.p.poll() is None
    assert s.station.runtime.loop.running
    c = s.api
    assert c.get("/api/health").json()["vehicle"]["connected"]
    assert c.patch("/api/config", json={"mode": "raw"}).status_code == 200
    from tests.reliability.helpers import Constant

    c.post("/api/arm")
    s.station.runtime.switch_input(Constant(0.1), wait_for_neutral=False)
    wait_speed(s.tap, 0.5)
    print(
        f"\n[10] {n} hostile payloads on each of 5 keys (+ time queries): vehicle counted "
        f"{v1 - v0} malformed, station {st1 - st0} feedback and {status1 - status0} status; "
        "both alive, the car drives"
    )


PRESSED = 186
"""ABS_Z for about 27 % throttle (255 released)."""


def _axes(throttle: int) -> dict[int, int]:
    return {ecodes.ABS_X: 32768, ecodes.ABS_Z: throttle, ecodes.ABS_RZ: 255, ecodes.ABS_Y: 255}


def test_12_g29_unplugged_mid_drive(sys_: System) -> None:
    """12. The G29 unplugged while driving (the fake raises ENODEV like evdev): the command is
    neutral on the next tick, the warning is in ``/api/state``, the station disarms so the car
    brakes to a stop; the wheel reconnects by itself, and the car stays stopped (pedal still
    pressed) until the operator arms again."""
    s, c, tap = sys_, sys_.api, sys_.tap
    rt = s.station.runtime
    devices: list[FakeG29Device] = []

    def opener(path: str) -> FakeG29Device:
        dev = FakeG29Device(path=path, axes=_axes(255 if not devices else PRESSED))
        devices.append(dev)
        return dev

    wheel = G29Wheel("/dev/input/event7", opener=opener, reconnect_s=0.2)
    assert c.patch("/api/config", json={"mode": "raw"}).status_code == 200
    rt.switch_input(wheel)
    # switching goes through neutral: let the loop read the released wheel once before the
    # pedal goes down (on a busy machine no tick may run between these lines otherwise)
    wait_until(
        lambda: (i := state(c)["input"])["connected"] and i["warning"] is None, 5, "the wheel"
    )
    c.post("/api/arm")
    # an arm holds the car until the input reads neutral: the released wheel, once
    wait_until(lambda: not rt.inputs.waiting_neutral, 5, "the wheel to read neutral")
    devices[0].feed([(0, 0, ecodes.EV_ABS, ecodes.ABS_Z, PRESSED), (0, 0, ecodes.EV_SYN, 0, 0)])
    wait_speed(tap, 1.5)
    snaps: list[Any] = []
    rt.listeners.append(snaps.append)
    devices[0].unplug()
    t_unplug = time.monotonic()  # a tick that started after this reads the unplugged device
    st = wait_until(lambda: (x := state(c))["input"]["connected"] is False and x, 2, "unplug")
    assert "disconnected" in st["input"]["warning"]
    first = [x for x in snaps if x.t >= t_unplug][:2]
    rt.listeners.remove(snaps.append)
    assert first and first[0].x_o == (0.0, 0.0) and not first[0].armed
    assert rt.controller.input_disarms >= 1 and st["armed"] is False
    wait_until(lambda: abs(tap.speed()) < STOPPED_MPS, 3, "the car to stop")
    t_stop = time.monotonic() - t_unplug
    wait_until(lambda: state(c)["input"]["connected"] is True, 3, "the wheel to reconnect")
    t_back = time.monotonic()
    time.sleep(0.5)
    assert all(abs(x.fb.y_r[0]) < STOPPED_MPS and not x.fb.armed for x in tap.since(t_back))
    # the pedal reads pressed; the station, not armed, sends no command and the car stands
    assert rt.inputs.source.read(time.monotonic()).throttle > 0.2
    assert state(c)["x_o"] == [0.0, 0.0]
    c.post("/api/arm")
    # the arm with the pedal still pressed: the car holds still until the pedal is released
    t_arm = time.monotonic()
    time.sleep(0.5)
    assert state(c)["x_o"] == [0.0, 0.0] and rt.inputs.waiting_neutral
    assert all(abs(x.fb.y_r[0]) < STOPPED_MPS for x in tap.since(t_arm))
    devices[-1].feed([(0, 0, ecodes.EV_ABS, ecodes.ABS_Z, 255), (0, 0, ecodes.EV_SYN, 0, 0)])
    wait_until(lambda: not rt.inputs.waiting_neutral, 3, "the released pedal to be read")
    devices[-1].feed([(0, 0, ecodes.EV_ABS, ecodes.ABS_Z, PRESSED), (0, 0, ecodes.EV_SYN, 0, 0)])
    wait_speed(tap, 1.0)
    print(
        f"\n[12] unplugged: neutral on the next tick, station disarmed, car stopped after "
        f"{t_stop:.2f} s, reconnected, stayed stopped until armed"
    )
