"""Station and vehicle processes for the reliability tests that kill, terminate or flood them."""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from pathlib import Path

import httpx
from websockets.sync.client import ClientConnection, connect

from tests.reliability.helpers import AUTH, TOKEN, VEHICLE_ENV, WATCHDOG_S
from tests.station.live import Proc, free_port, wait_until


def vehicle(endpoint: str) -> Proc:
    return Proc(
        [
            sys.executable, "-m", "vehicle_agent.cli", "--backend", "sim", "--listen", endpoint,
            "--seed", "0", "--watchdog-s", str(WATCHDOG_S),
        ],
        env=VEHICLE_ENV,
    )  # fmt: skip


class Station:
    """``python -m station`` on a free port, token set, browser input."""

    def __init__(
        self, endpoint: str, record_dir: Path, viser: bool = False, extra: tuple[str, ...] = ()
    ) -> None:
        self.port = free_port()
        self.viser_port = free_port() if viser else None
        args = [
            sys.executable, "-m", "station", "--connect", endpoint, "--port", str(self.port),
            "--token", TOKEN, "--input", "browser", "--record-dir", str(record_dir),
            "--log-level", "warning",
        ]  # fmt: skip
        args += ["--viser-port", str(self.viser_port)] if viser else ["--no-viser"]
        self.proc = Proc(args + list(extra))
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws = f"ws://127.0.0.1:{self.port}"

    def ready(self) -> bool:
        if self.proc.p.poll() is not None:
            raise AssertionError(self.proc.output)
        if "teleop-station: dashboard" not in self.proc.output:
            return False
        try:
            h = httpx.get(self.url + "/api/health", timeout=2).json()
        except httpx.HTTPError:
            return False
        return bool(h["vehicle"]["connected"])

    def wait_ready(self, timeout_s: float = 30) -> Station:
        wait_until(self.ready, timeout_s, "the station and its vehicle", 0.1)
        return self

    def client(self) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=AUTH, timeout=10)


class Throttle:
    """Sends one command to a station's ``/ws/input`` at 50 Hz from a thread."""

    def __init__(self, station: Station, throttle: float) -> None:
        self.value = throttle
        self.ws: ClientConnection = connect(f"{station.ws}/ws/input?token={TOKEN}")
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.02):
            try:
                self.ws.send(json.dumps({"throttle": self.value, "steering": 0.0}))
            except Exception:  # the station went away
                return

    def arm_through_neutral(self, c: httpx.Client) -> None:
        """Arm as an operator does: an arm holds the car until the input has been neutral, so
        the pedal is lifted around the arm, then pressed again."""
        held, self.value = self.value, 0.0
        time.sleep(0.1)
        assert c.post("/api/arm").status_code == 200
        # pressed again only once a tick after the arm read the input neutral: on a loaded
        # machine the input socket's messages can reach the station after the arm's request
        armed_at = c.get("/api/state").json()["tick"]

        def neutral_seen() -> bool:
            s = c.get("/api/state").json()
            return bool(s["tick"] >= armed_at + 2 and not s["input"]["warning"])

        wait_until(neutral_seen, 5.0, "a neutral input after the arm", 0.02)
        self.value = held

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        with contextlib.suppress(Exception):  # already gone with its station
            self.ws.close()


def wait_exit(proc: Proc, timeout_s: float) -> float:
    start = time.monotonic()
    proc.p.wait(timeout_s)
    return time.monotonic() - start
