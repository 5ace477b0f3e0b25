"""Discovery and the fleet view, with real parts: vehicle agent processes on loopback, two
stations in real uvicorn servers in this process, and the dashboard in headless Chromium.

Station 1 drives car0, station 2 drives car1; a third car comes and goes. In the browser,
station 1's fleet table lists the cars with their owners, it switches to car1 (driven by
station 2), shows the observer banner and asks for the car, which station 2 then sees."""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import expect

from tests.station.browser import ARTIFACTS, chromium
from tests.station.live import (
    LiveStation,
    Proc,
    free_port,
    live_station,
    vehicle_process,
    wait_until,
)


@dataclass
class Fleet:
    endpoints: list[str]
    listens: list[str]
    cars: list[Proc]
    s1: LiveStation
    s2: LiveStation
    c1: httpx.Client
    c2: httpx.Client


WATCHDOG_S = "1.5"
"""Both stations and Chromium share this process and a loaded machine: an owner that stalls for
the watchdog time loses its car to the station that observes it (as it should), which is not
what this module tests."""


def _car(endpoint: str, vehicle_id: str, *connect: str) -> Proc:
    extra = [a for e in connect for a in ("--connect", e)]
    return vehicle_process(
        endpoint, "--vehicle-id", vehicle_id, "--seed", "0", "--watchdog-s", WATCHDOG_S, *extra
    )


def _ids(c: httpx.Client) -> list[str]:
    return [v["id"] for v in c.get("/api/vehicles").json()]


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    endpoints = [f"tcp/127.0.0.1:{free_port()}" for _ in range(3)]
    listens = [f"tcp/127.0.0.1:{free_port()}" for _ in range(2)]
    cars = [_car(endpoints[0], "car0"), _car(endpoints[1], "car1")]
    try:
        with (
            live_station(
                connect=endpoints[:2],
                listen=listens[:1],
                record_dir=tmp_path_factory.mktemp("s1"),
                station_name="station-1",
                vehicle_id="car0",
            ) as s1,
            live_station(
                connect=endpoints[:2],
                listen=listens[1:],
                record_dir=tmp_path_factory.mktemp("s2"),
                station_name="station-2",
                vehicle_id="car1",
            ) as s2,
            s1.client() as c1,
            s2.client() as c2,
        ):
            for c in (c1, c2):
                wait_until(lambda c=c: c.get("/api/control").json()["role"] == "owner", 20, "own")
            yield Fleet(endpoints, listens, cars, s1, s2, c1, c2)
    finally:
        for car in cars:
            car.close()


def test_discovery_lists_cars_coming_and_going_within_2_s(fleet: Fleet) -> None:
    c1 = fleet.c1

    def owners() -> dict[str, str | None]:
        return {v["id"]: v["owner"] for v in c1.get("/api/vehicles").json()}

    wait_until(
        lambda: owners() == {"car0": "station-1", "car1": "station-2"}, 5, "both cars listed"
    )
    rows = {v["id"]: v for v in c1.get("/api/vehicles").json()}
    assert rows["car0"]["owner"] == "station-1" and rows["car0"]["selected"]
    assert rows["car1"]["owner"] == "station-2" and not rows["car1"]["selected"]
    assert rows["car0"]["backend"] == "sim" and rows["car0"]["state"] == "disarmed"
    assert rows["car0"]["latch"] is None and rows["car0"]["speed"] is not None
    # a car comes (it connects to the stations): listed within 2 s of being up
    car2 = _car(fleet.endpoints[2], "car2", *fleet.listens)
    fleet.cars.append(car2)
    wait_until(lambda: "ready" in car2.output, 20, "car2 up")
    up = time.monotonic()
    wait_until(lambda: "car2" in _ids(c1), 2.0, "car2 listed within 2 s")
    came = time.monotonic() - up
    assert rows["car1"]["owner"] == "station-2"
    # and goes: killed, gone from the list within 2 s
    car2.p.send_signal(signal.SIGKILL)
    killed = time.monotonic()
    wait_until(lambda: "car2" not in _ids(c1), 2.0, "car2 gone within 2 s")
    went = time.monotonic() - killed
    print(f"\ncar2 listed {came:.2f} s after it was up, gone {went:.2f} s after SIGKILL")


def test_fleet_view_switches_car_and_shows_the_observer_banner(fleet: Fleet) -> None:
    c1, c2 = fleet.c1, fleet.c2
    try:
        with chromium() as browser:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(fleet.s1.url + "/")
            table = page.locator("#fleet-table tbody")
            expect(table.locator("tr")).to_have_count(2, timeout=10_000)
            car0 = table.locator('tr[data-vehicle="car0"]')
            car1 = table.locator('tr[data-vehicle="car1"]')
            expect(car0).to_contain_text("station-1")
            expect(car0).to_contain_text("(this station)")
            expect(car1).to_contain_text("station-2")
            expect(page.locator("#control-banner")).to_be_hidden()
            # the table polls once a second and keeps its rows: the button under the pointer
            # is the same element from one poll to the next
            observe = car1.get_by_role("button", name="Observe")
            handle = observe.element_handle()
            page.wait_for_timeout(2500)
            assert handle.evaluate("b => b.isConnected")
            # station 1 is not driving: it may switch to car1, which station 2 drives
            observe.click()
            wait_until(lambda: c1.get("/api/health").json()["vehicle"]["id"] == "car1", 5, "switch")
            banner = page.locator("#control-banner")
            expect(banner).to_be_visible(timeout=10_000)
            expect(banner).to_contain_text("Observer: car1 is driven by station-2 since")
            expect(table.locator('tr[data-vehicle="car1"]')).to_contain_text("(this station)")
            r = c1.post("/api/arm")
            assert r.status_code == 409 and "car1 is driven by station-2" in r.json()["detail"]
            page.get_by_role("button", name="Ask for the car").click()
            wait_until(
                lambda: (
                    [q["station"] for q in c2.get("/api/control").json()["requests"]]
                    == ["station-1"]
                ),
                5,
                "station 2 to see the request",
            )
            expect(page.locator("#control-request")).to_have_text("Asked for the car…")
            Path(ARTIFACTS).mkdir(exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "fleet-observer.png"), full_page=True)
            # station 2's dashboard shows the request with its release button
            page2 = browser.new_page(viewport={"width": 1400, "height": 1000})
            page2.goto(fleet.s2.url + "/")
            expect(page2.locator("#control-banner")).to_contain_text(
                "station-1 asks for car1", timeout=10_000
            )
            expect(page2.get_by_role("button", name="Release the car")).to_be_visible()
            assert errors == []
    finally:
        # back to car0, so the module's stations are as they were (a rerun starts from there)
        assert c1.post("/api/vehicle", json={"vehicle_id": "car0"}).status_code == 200
        wait_until(lambda: c1.get("/api/control").json()["role"] == "owner", 5, "car0 again")
