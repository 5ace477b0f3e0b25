"""Fixtures: free loopback endpoints, an in-process agent on the sim backend, a test station peer,
and the real ``vehicle-agent`` process. All zenoh traffic is on 127.0.0.1, multicast off."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from station_peer import StationPeer

from teleop_core.keys import vehicle_keys
from vehicle_agent.agent import VehicleAgent
from vehicle_agent.backends import SimBackend
from vehicle_agent.settings import VehicleSettings
from vehicle_agent.zenoh_io import zenoh_config

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


@pytest.fixture
def endpoint() -> str:
    return free_endpoint()


@pytest.fixture
def start_agent(endpoint: str) -> Iterator[Callable[..., VehicleAgent]]:
    """``start_agent(**settings)``: an in-process agent listening on ``endpoint``."""
    agents: list[VehicleAgent] = []

    def start(**overrides: Any) -> VehicleAgent:
        settings = VehicleSettings(listen=[endpoint], seed=0, **overrides)
        agent = VehicleAgent(settings, SimBackend(settings.vehicle_params()))
        agent.start()
        agents.append(agent)
        return agent

    yield start
    for a in agents:
        a.close()


@pytest.fixture
def station(endpoint: str) -> Iterator[Callable[..., StationPeer]]:
    """``station(**kw)``: a started :class:`StationPeer` connected to ``endpoint``, which has
    already heard the vehicle's feedback (so the link is up both ways)."""
    peers: list[StationPeer] = []

    def make(**kw: Any) -> StationPeer:
        peer = StationPeer(endpoint, **kw).start()
        peers.append(peer)
        peer.wait_for(peer.latest_feedback, 5.0, "the first feedback")
        return peer

    yield make
    for p in peers:
        p.close()


@pytest.fixture
def observer(endpoint: str) -> Iterator[Callable[[], zenoh.Session]]:
    """``observer()``: a bare zenoh session connected to ``endpoint`` (call it once the agent
    listens: a peer does not retry an endpoint that refused it at open)."""
    sessions: list[zenoh.Session] = []

    def open_session() -> zenoh.Session:
        sessions.append(zenoh.open(zenoh_config("peer", connect=[endpoint])))
        return sessions[-1]

    yield open_session
    for s in sessions:
        s.close()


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


@pytest.fixture
def spawn() -> Iterator[Callable[..., Process]]:
    """``spawn(args, env)``: a subprocess killed at teardown if still running."""
    procs: list[Process] = []

    def run(args: list[str], env: dict[str, str] | None = None) -> Process:
        p = Process(args, env)
        procs.append(p)
        return p

    yield run
    for p in procs:
        p.stop()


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
