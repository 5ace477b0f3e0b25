"""One real vehicle-agent process (sim backend, fast plant) and one real station (uvicorn in a
thread, token configured) shared by the module, plus a raw zenoh tap on their traffic; and for
the tests that kill or flood station processes, one vehicle process per module (``car``)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import pytest

from tests.reliability.helpers import AUTH, TOKEN, VEHICLE_ENV, WATCHDOG_S, Tap
from tests.reliability.procs import vehicle
from tests.station.live import (
    LiveStation,
    Proc,
    free_port,
    live_station,
    vehicle_process,
    wait_until,
)


@dataclass
class System:
    station: LiveStation
    vehicle: Proc
    endpoint: str
    tap: Tap
    api: httpx.Client


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_env_process(endpoint)
    try:
        wait_until(lambda: "ready" in vehicle.output or vehicle.p.poll() is not None, 30, "agent")
        assert vehicle.p.poll() is None, vehicle.output
        tap = Tap(endpoint)
        with (
            live_station(
                connect=[endpoint], record_dir=tmp_path_factory.mktemp("rec"), token=TOKEN
            ) as st,
            st.client(headers=AUTH) as c,
        ):
            wait_until(
                lambda: c.get("/api/health").json()["vehicle"]["connected"], 30, "the vehicle"
            )
            yield System(st, vehicle, endpoint, tap, c)
        tap.close()
    finally:
        vehicle.close()


def vehicle_env_process(endpoint: str) -> Proc:
    return vehicle_process(
        endpoint, "--seed", "0", "--watchdog-s", str(WATCHDOG_S), env=VEHICLE_ENV
    )


@pytest.fixture
def sys_(system: System) -> Iterator[System]:
    """The shared system, put back to rest after each test: faults cleared, disarmed, default
    configuration, browser input."""
    yield system
    rt = system.station.runtime
    c = system.api
    c.delete("/api/faults")
    c.post("/api/disarm")
    rt.switch_input(rt.browser)
    c.patch(
        "/api/config",
        json={"delay_s": 0.0, "delay_back_s": None, "jitter_s": 0.0, "loss": 0.0,
              "mode": "wave+predictors", "b": {"speed": 7.5, "steering": 5.0},
              "energy_guard": False},
    )  # fmt: skip
    wait_until(lambda: abs(system.tap.speed()) < 0.02, 10, "the car to stop")


@pytest.fixture(scope="module")
def openapi(system: System) -> Any:
    """The live station's OpenAPI schema for schemathesis (test 7)."""
    import schemathesis
    from schemathesis.config import SchemathesisConfig

    config = SchemathesisConfig.from_dict(
        {"seed": 7, "generation": {"mode": "all", "max-examples": 25}}
    )
    return schemathesis.openapi.from_url(system.station.url + "/openapi.json", config=config)


@pytest.fixture(scope="module")
def car() -> Iterator[tuple[str, Proc, Tap]]:
    """A vehicle process (``python -m vehicle_agent.cli``) and a tap on its traffic, for the
    tests that start, kill and flood station processes against it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    v = vehicle(endpoint)
    try:
        wait_until(lambda: "ready" in v.output or v.p.poll() is not None, 30, "the agent")
        tap = Tap(endpoint)
        yield endpoint, v, tap
        tap.close()
    finally:
        v.close()
