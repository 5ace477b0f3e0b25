"""The station and the demo as real processes: refusing an unsafe bind, stopping the car on
SIGTERM, the token on mutating routes and WebSockets, and teleop-demo's start, serve, Ctrl-C."""

from __future__ import annotations

import json
import signal
import sys
import time

import httpx
import psutil
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from tests.station.live import Proc, free_port, live_station, vehicle_process, wait_until


def test_non_loopback_bind_without_a_token_exits_2() -> None:
    p = Proc([sys.executable, "-m", "station", "--host", "0.0.0.0", "--port", str(free_port())])
    assert p.p.wait(30) == 2
    assert "token" in p.output and "0.0.0.0" in p.output


def test_invalid_setting_exits_2_naming_it() -> None:
    p = Proc([sys.executable, "-m", "station", "--rate", "-5"])
    assert p.p.wait(30) == 2
    assert "rate" in p.output


def test_invalid_loop_priority_exits_2_naming_it() -> None:
    p = Proc([sys.executable, "-m", "station"], env={"STATION_LOOP_PRIORITY": "-1"})
    assert p.p.wait(30) == 2
    assert "loop_priority" in p.output


def test_sigterm_stops_the_car_first_and_exits_within_5_s(tmp_path) -> None:  # type: ignore[no-untyped-def]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_process(endpoint, "--seed", "0")
    port = free_port()
    station = None
    try:
        wait_until(lambda: "ready" in vehicle.output, 20, "the agent")
        station = Proc(
            [
                sys.executable,
                "-m",
                "station",
                "--port",
                str(port),
                "--no-viser",
                "--connect",
                endpoint,
                "--record-dir",
                str(tmp_path),
            ]
        )
        url = f"http://127.0.0.1:{port}"

        def health() -> bool:
            try:
                return bool(
                    httpx.get(f"{url}/api/health", timeout=2).json()["vehicle"]["connected"]
                )
            except httpx.HTTPError:
                return False

        wait_until(health, 30, "the station to see the vehicle")
        httpx.post(f"{url}/api/arm", timeout=5)
        wait_until(
            lambda: httpx.get(f"{url}/api/state", timeout=5).json()["vehicle_flags"]["armed"],
            5,
            "the car to arm",
        )
        took = station.terminate(signal.SIGTERM, timeout_s=10)
        assert took < 5.0
        assert station.p.returncode == 0, station.output
        assert "station stopped: the car was sent an e-stop" in station.output
        # the car heard the stop before the station's session closed: it stays e-stopped; ask it
        # through a new station (the vehicle keeps running)
        with live_station(connect=[endpoint], record_dir=tmp_path / "s2") as st, st.client() as c:
            wait_until(
                lambda: c.get("/api/health").json()["vehicle"]["status"] is not None, 10, "status"
            )
            status = c.get("/api/health").json()["vehicle"]["status"]
            assert status["estop"] is True and status["armed"] is False
            assert abs(status["speed"]) < 0.05
    finally:
        if station is not None:
            station.close()
        vehicle.close()


def test_a_shutdown_longer_than_its_limit_is_cut_off(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """The graceful shutdown takes at least three loop ticks (the e-stop goes out first); with a
    0.01 s limit
    the process must be gone at the limit, exit code 1, saying why."""
    port = free_port()
    station = Proc(
        [sys.executable, "-m", "station", "--port", str(port), "--no-viser",
         "--record-dir", str(tmp_path)],
        env={"STATION_SHUTDOWN_TIMEOUT_S": "0.01"},
    )  # fmt: skip
    try:
        wait_until(lambda: "teleop-station: dashboard" in station.output, 30, "the station")
        took = station.terminate(signal.SIGTERM, timeout_s=10)
        assert station.p.returncode == 1, station.output
        assert "shutdown still running after 0.01 s: exiting now" in station.output
        assert took < 2.0
    finally:
        station.close()


def test_token_guards_mutating_routes_and_websockets(tmp_path) -> None:  # type: ignore[no-untyped-def]
    token = "s3cret-token-1"
    with live_station(token=token, record_dir=tmp_path) as st, st.client() as c:
        for method, path in (
            ("post", "/api/arm"),
            ("post", "/api/estop"),
            ("patch", "/api/config"),
            ("post", "/api/runs"),
        ):
            kwargs = {"json": {}} if method != "post" or path == "/api/runs" else {}
            assert getattr(c, method)(path, **kwargs).status_code == 401
            wrong = {"Authorization": "Bearer wrong-token"}
            assert getattr(c, method)(path, headers=wrong, **kwargs).status_code == 401
        ok = c.post("/api/estop", headers={"Authorization": f"Bearer {token}"})
        assert ok.status_code == 200
        assert c.get("/api/state").status_code == 200  # reading needs no token
        ws = st.url.replace("http", "ws")
        for path in ("/ws/telemetry", "/ws/input"):
            with pytest.raises(InvalidStatus) as no_token:
                connect(ws + path).close()
            assert no_token.value.response.status_code == 401
            with connect(f"{ws}{path}?token={token}") as sock:
                if path == "/ws/telemetry":
                    assert "x_o" in json.loads(sock.recv(timeout=5))
            with pytest.raises(InvalidStatus) as foreign:
                connect(f"{ws}{path}?token={token}", origin="http://evil.example").close()  # type: ignore[arg-type]
            assert foreign.value.response.status_code == 403


def start_demo() -> tuple[Proc, int, int]:
    """``teleop-demo`` on free ports, once it says it is ready: (process, port, viser port)."""
    port, viser_port = free_port(), free_port()
    demo = Proc(
        [sys.executable, "-m", "station.demo", "--port", str(port), "--viser-port", str(viser_port)]
    )
    wait_until(
        lambda: "teleop-demo: ready" in demo.output or demo.p.poll() is not None, 60, "the demo"
    )
    return demo, port, viser_port


def test_demo_starts_serves_and_stops_on_sigint() -> None:
    demo, port, viser_port = start_demo()
    try:
        assert demo.p.poll() is None, demo.output
        assert f"http://127.0.0.1:{port}/" in demo.output
        assert httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=5).json()["vehicle"][
            "connected"
        ]
        assert httpx.get(f"http://127.0.0.1:{viser_port}/", timeout=5).status_code == 200
        start = time.monotonic()
        demo.p.send_signal(signal.SIGINT)
        assert demo.p.wait(15) == 0
        assert time.monotonic() - start < 12
        with pytest.raises(httpx.ConnectError):
            httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2)
    finally:
        demo.close()


def test_demo_children_do_not_outlive_a_killed_demo() -> None:
    demo, _, _ = start_demo()
    try:
        children = psutil.Process(demo.p.pid).children()
        assert len(children) == 2
        demo.p.kill()
        demo.p.wait(5)
        _, alive = psutil.wait_procs(children, timeout=10)
        assert alive == []
    finally:
        demo.close()
