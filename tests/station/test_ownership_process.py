"""Who drives the car, with real processes over zenoh on loopback: a vehicle agent process, a
station process (``A``, killable) and a station in a real uvicorn server in this process
(``B``, so the test can look inside it). One set of processes serves the whole module, in
order: B is an observer of A's car; A hands the car over to B at standstill and refuses while
driving; B hands it back; A dies while driving, and B takes the car after the watchdog time,
latched until B arms."""

from __future__ import annotations

import json
import signal
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from tests.reliability.helpers import AUTH, STOPPED_MPS, TOKEN, VEHICLE_ENV
from tests.reliability.procs import Station, Throttle
from tests.station.live import (
    LiveStation,
    Proc,
    free_port,
    live_station,
    viser_client,
    wait_until,
)

WATCHDOG_S = 1.0
"""The lab car's watchdog. An owner silent for this long loses the car to the next station that
speaks, by design; the reliability tests' 0.3 s is a stall a loaded test machine gives the owner
station now and then, and B, whose commands the car drops while A speaks, would then take the
car for the rest of the module."""


@dataclass
class Lab:
    endpoint: str
    car: Proc
    a: Station
    b: LiveStation
    ca: httpx.Client
    cb: httpx.Client


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    car = Proc(
        [
            sys.executable, "-m", "vehicle_agent.cli", "--backend", "sim", "--listen", endpoint,
            "--seed", "0", "--watchdog-s", str(WATCHDOG_S),
        ],
        env=VEHICLE_ENV,
    )  # fmt: skip
    a = Station(endpoint, tmp_path_factory.mktemp("a"), extra=("--station-name", "station-a"))
    try:
        a.wait_ready()
        ca = a.client()
        wait_until(lambda: ca.get("/api/control").json()["role"] == "owner", 10, "A to own")
        with (
            live_station(
                connect=[endpoint],
                record_dir=tmp_path_factory.mktemp("b"),
                station_name="station-b",
                token=TOKEN,
                viser=True,
                viser_port=free_port(),
            ) as b,
            b.client(headers=AUTH) as cb,
        ):
            wait_until(lambda: cb.get("/api/control").json()["role"] == "observer", 10, "B")
            yield Lab(endpoint, car, a, b, ca, cb)
            ca.close()
    finally:
        a.proc.close()
        car.close()


def _arm(throttle: Throttle, c: httpx.Client) -> None:
    """Arm through neutral (the car holds still until the input was neutral once)."""
    held, throttle.value = throttle.value, 0.0
    time.sleep(0.1)
    r = c.post("/api/arm")
    assert r.status_code == 200, r.text
    time.sleep(0.2)
    throttle.value = held


def _state(c: httpx.Client) -> dict[str, Any]:
    out: dict[str, Any] = c.get("/api/state").json()
    return out


def _status(c: httpx.Client) -> dict[str, Any]:
    status: dict[str, Any] = _state(c)["vehicle"]["status"]
    return status


def _observing(c: httpx.Client) -> None:
    """Wait until the station sees itself as the car's observer. A station that has heard
    nothing from the car for ``vehicle_timeout_s`` (a stall on the loaded test machine) does not
    know who owns it and refuses nothing itself (the car still drops its commands)."""
    seen: list[dict[str, Any]] = []

    def observing() -> bool:
        seen[:] = [_state(c)]
        return bool(seen[0]["control"]["role"] == "observer")

    try:
        wait_until(observing, 10, "B to observe")
    except AssertionError as e:
        last = seen[0] if seen else {}
        raise AssertionError(
            f"{e}; B's last control {last.get('control')}, loop {last.get('loop')}, "
            f"link {last.get('link')}, vehicle_flags {last.get('vehicle_flags')}"
        ) from None


def _refused_input(lab: Lab, cb: httpx.Client) -> dict[str, Any]:
    """B's operator's pedal through B's ``/ws/input``: the refusal B answers with (sent again
    each second until one comes, so that a moment in which B lost sight of the car does not
    swallow the only message)."""
    _observing(cb)
    with connect(f"{lab.b.url.replace('http', 'ws')}/ws/input?token={TOKEN}") as ws:
        deadline = time.monotonic() + 10
        while True:
            ws.send(json.dumps({"throttle": 1.0, "steering": 0.5}))
            try:
                answer: dict[str, Any] = json.loads(ws.recv(timeout=1))
                return answer
            except TimeoutError:
                assert time.monotonic() < deadline, "B never refused its operator's input"


def test_a_second_station_is_an_observer_with_409s_and_no_ghost(lab: Lab) -> None:
    ca, cb = lab.ca, lab.cb
    throttle = Throttle(lab.a, 0.5)
    try:
        _arm(throttle, ca)
        wait_until(lambda: _status(cb)["speed"] > 1.0, 15, "A's car to drive")
        # B's operator pushes the pedal too: nothing of it reaches the car
        refused = _refused_input(lab, cb)
        assert refused["status"] == 409 and "car0 is driven by station-a since" in refused["error"]
        version = lab.b.runtime.store.version
        r = cb.post("/api/arm")
        assert r.status_code == 409, r.text
        assert r.json()["detail"].startswith("car0 is driven by station-a since ")
        r = cb.post("/api/runs", json={"scenario": "step", "duration_s": 2.0})
        assert r.status_code == 409 and "driven by station-a" in r.json()["detail"], r.text
        assert lab.b.runtime.store.version == version and not lab.b.runtime.controller.armed
        # B's configuration stays B's: the car keeps the owner's
        a_version = _state(ca)["config_version"]
        assert cb.patch("/api/config", json={"delay_s": 0.25}).status_code == 200
        time.sleep(0.6)  # more than one re-publication period of every station
        assert _status(cb)["config_version"] == a_version
        assert cb.patch("/api/config", json={"delay_s": 0.0}).status_code == 200
        # everywhere: REST state, health, telemetry
        state = _state(cb)
        assert state["control"]["role"] == "observer" and state["observer"] is True
        assert state["control"]["owner"]["station"] == "station-a"
        assert cb.get("/api/health").json()["vehicle"]["role"] == "observer"
        with connect(f"{lab.b.url.replace('http', 'ws')}/ws/telemetry?token={TOKEN}") as ws:
            frame = json.loads(ws.recv(timeout=5))
        assert frame["control"]["role"] == "observer" and frame["observer"] is True
        # no ghost: B's prediction is the car as measured, and shows the car's real speed
        for _ in range(20):
            s = _state(cb)
            assert s["yhat"] == s["y_r"] and s["y_o"] == s["y_r"] and s["x_o"] == [0.0, 0.0]
            time.sleep(0.02)
        assert s["y_r"][0] > 1.0
        # and the viser view: its status line says so, and it hides the ghost (the mode runs
        # the Smith predictor, whose ghost an owner shows)
        view = lab.b.view
        assert lab.b.runtime.controller.smith_on
        assert "observer: car0 is driven by station-a since" in view._status_text()
        with viser_client(view):  # the view draws while a browser watches
            wait_until(lambda: view.ghost.visible is False, 2, "the view's next frame")
            wait_until(lambda: view.pose.x > 0.5, 2, "the car moving in the view")
        # a third station comes and goes: an observer's shutdown does not e-stop A's car
        with (
            live_station(
                connect=[lab.endpoint], record_dir=lab.b.settings.record_dir, station_name="c"
            ) as c,
            c.client() as cc,
        ):
            wait_until(lambda: cc.get("/api/control").json()["role"] == "observer", 10, "C")
        time.sleep(0.2)
        car = _status(ca)
        assert car["armed"] and not car["estop"], car
        assert car["control"]["owner"]["station"] == "station-a"
        assert car["armed"] and car["dropped"]["session"] > 0
        assert _state(ca)["control"]["role"] == "owner"
    finally:
        throttle.close()


def test_handover_refused_while_driving_then_done_at_standstill(lab: Lab) -> None:
    ca, cb = lab.ca, lab.cb
    throttle = Throttle(lab.a, 0.4)
    try:
        if not _status(ca)["armed"]:
            _arm(throttle, ca)
        wait_until(lambda: _status(ca)["speed"] > 0.5, 15, "A driving")
        _observing(cb)
        assert cb.post("/api/control/request").status_code == 200
        assert ca.post("/api/control/request").status_code == 409  # A drives it already
        wait_until(
            lambda: [r["station"] for r in _state(ca)["control"]["requests"]] == ["station-b"],
            5,
            "A to see B's request",
        )
        r = ca.post("/api/control/release")
        assert r.status_code == 409 and "armed" in r.json()["detail"], r.text
        assert cb.post("/api/control/release").status_code == 409  # B does not own it
        time.sleep(0.3)
        assert _state(cb)["control"]["role"] == "observer"  # nothing changed hands
        assert ca.post("/api/disarm").status_code == 200
        throttle.value = 0.0
        wait_until(lambda: abs(_status(ca)["speed"]) < STOPPED_MPS, 10, "the car to stop")
        r = ca.post("/api/control/release")
        assert r.status_code == 200, r.text
        wait_until(lambda: _state(cb)["control"]["role"] == "owner", 5, "B to own the car")
        wait_until(lambda: _state(ca)["control"]["role"] == "observer", 5, "A to observe")
        wait_until(
            lambda: _status(cb)["control"]["owner"]["station"] == "station-b", 2, "the status"
        )
        assert not _status(cb)["armed"]
        # the new owner must arm; the old owner cannot
        assert ca.post("/api/arm").status_code == 409
        assert cb.post("/api/arm").status_code == 200
        wait_until(lambda: _status(cb)["armed"], 5, "B's arm to reach the car")
        events = [e["action"] for e in ca.get("/api/events").json()]
        assert "control_release" in events and "control" in events
        b_events = cb.get("/api/events").json()
        assert any(e["action"] == "control_request" for e in b_events)
        assert any(e["action"] == "control" and "drives car0" in e["detail"] for e in b_events)
        wait_until(lambda: "audit handover on car0" in lab.car.output, 5, "the car's audit")
        # and back to A, so that A can die while driving
        assert cb.post("/api/disarm").status_code == 200
        assert ca.post("/api/control/request").status_code == 200
        wait_until(lambda: _state(cb)["control"]["requests"], 5, "B to see A's request")
        wait_until(lambda: abs(_status(cb)["speed"]) < STOPPED_MPS, 10, "the car to stand")
        assert cb.post("/api/control/release").status_code == 200
        wait_until(lambda: _state(ca)["control"]["role"] == "owner", 5, "A to own again")
    finally:
        throttle.close()


def test_a_dead_owner_loses_the_car_latched_until_the_new_owner_arms(lab: Lab) -> None:
    ca, cb = lab.ca, lab.cb
    throttle = Throttle(lab.a, 0.5)
    _arm(throttle, ca)
    wait_until(lambda: _status(cb)["speed"] > 1.0, 15, "A driving")
    lab.a.proc.p.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    throttle.close()
    wait_until(lambda: _state(cb)["control"]["role"] == "owner", 5, "B to take the car")
    took = time.monotonic() - killed
    wait_until(lambda: _status(cb)["control"]["owner"]["station"] == "station-b", 2, "the status")
    status = _status(cb)
    assert status["watchdog_tripped"] and not status["armed"], status
    assert took >= WATCHDOG_S, took  # not before the owner was silent for the watchdog time
    wait_until(lambda: abs(_status(cb)["speed"]) < STOPPED_MPS, 10, "the car to stop")
    # latched: no run, no motion until B arms
    r = cb.post("/api/runs", json={"scenario": "step", "duration_s": 2.0})
    assert r.status_code == 409, r.text
    time.sleep(0.3)
    assert _status(cb)["watchdog_tripped"]
    assert cb.post("/api/arm").status_code == 200
    wait_until(lambda: _status(cb)["armed"] and not _status(cb)["watchdog_tripped"], 5, "armed")
    assert cb.post("/api/disarm").status_code == 200
    print(f"\nB took the car {took:.2f} s after A was killed (watchdog {WATCHDOG_S} s)")
