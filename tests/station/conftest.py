"""A real vehicle agent process and a real station server, shared by a test module."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.station.live import (
    LiveStation,
    Proc,
    free_port,
    live_station,
    vehicle_process,
    wait_until,
)


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveStation, Proc]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_process(endpoint, "--seed", "0")
    record_dir: Path = tmp_path_factory.mktemp("recordings")
    try:
        wait_until(
            lambda: "ready" in vehicle.output or vehicle.p.poll() is not None, 20, "the agent"
        )
        assert vehicle.p.poll() is None, vehicle.output
        with (
            live_station(connect=[endpoint], record_dir=record_dir, ws_queue=8) as st,
            st.client() as c,
        ):
            wait_until(
                lambda: c.get("/api/health").json()["vehicle"]["connected"],
                20,
                "the station to see the vehicle",
            )
            yield st, vehicle
    finally:
        vehicle.close()
