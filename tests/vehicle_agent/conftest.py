"""Fixtures: free loopback endpoints, an in-process agent on the sim backend, a test station peer,
and the real ``vehicle-agent`` process. All zenoh traffic is on 127.0.0.1, multicast off."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
import zenoh
from agent_helpers import Process, free_endpoint
from station_peer import StationPeer

from teleop_runtime.zenoh_io import zenoh_config
from vehicle_agent.agent import VehicleAgent
from vehicle_agent.backends import SimBackend
from vehicle_agent.settings import VehicleSettings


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
