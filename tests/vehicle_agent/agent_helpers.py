"""Helpers shared by the vehicle agent tests (used by ``conftest.py`` and the tests)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from teleop_core.keys import vehicle_keys

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


class Process:
    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(
            args,
            cwd=REPO,
            env={**os.environ, **(env or {})},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.communicate(timeout=5)


def agent_args(endpoint: str, *extra: str) -> list[str]:
    """The real agent: ``python -m vehicle_agent.cli`` (the ``vehicle-agent`` entry point)."""
    return [sys.executable, "-m", "vehicle_agent.cli", "--listen", endpoint, *extra]


def command_source_args(endpoint: str, *extra: str) -> list[str]:
    return [sys.executable, str(HERE / "station_peer.py"), "--connect", endpoint, *extra]


def wait_alive(session: zenoh.Session, vehicle_id: str, timeout_s: float) -> float:
    """Wait until the vehicle's liveliness token is visible; returns the time waited."""
    t0 = time.monotonic()
    key = vehicle_keys(vehicle_id).alive
    while time.monotonic() - t0 < timeout_s:
        if any(r.ok is not None for r in session.liveliness().get(key, timeout=0.2)):
            return time.monotonic() - t0
        time.sleep(0.05)
    raise AssertionError(f"no liveliness token on {key} after {timeout_s} s")
