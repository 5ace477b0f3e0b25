"""The viser live view in a real Chromium against a real station and simulated vehicle: it
renders without page errors, its plots change during a run, and its controls share the one
configuration path with REST in both directions.

The run's screenshot goes to ``test-artifacts/live_view.png``; with ``TELEOP_REFRESH_DOCS=1`` it
also replaces ``docs/live_view.png`` (the README's picture)."""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterator

import pytest
from playwright.sync_api import Locator, Page

from tests.station.browser import ARTIFACTS, chromium
from tests.station.live import (
    LiveStation,
    Proc,
    arm_and_wait,
    free_port,
    live_station,
    vehicle_process,
    wait_until,
)

ROOT = ARTIFACTS.parent
REFRESH_DOCS = os.environ.get("TELEOP_REFRESH_DOCS") == "1"
"""Copy the run's screenshot over the README's picture (docs/live_view.png)."""


@pytest.fixture(scope="module")
def viser_system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveStation]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle: Proc = vehicle_process(endpoint, "--seed", "0")
    try:
        wait_until(lambda: "ready" in vehicle.output, 20, "the agent")
        with (
            live_station(
                connect=[endpoint],
                viser=True,
                viser_port=free_port(),
                viser_controls=True,
                record_dir=tmp_path_factory.mktemp("rec"),
            ) as st,
            st.client() as c,
        ):
            wait_until(
                lambda: c.get("/api/health").json()["vehicle"]["connected"], 20, "the vehicle"
            )
            yield st
    finally:
        vehicle.close()


@pytest.fixture(scope="module")
def page(viser_system: LiveStation) -> Iterator[Page]:
    """One page for the module's tests: loading the software-rendered 3D scene takes 20-70 s
    on the 2-core test machine. Page errors of any test fail at the end of the module."""
    view = viser_system.server.config.app.state.view  # type: ignore[attr-defined]
    with chromium() as browser:
        pg = browser.new_page(viewport={"width": 1100, "height": 760})
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.set_default_timeout(60000)  # a software-rendered 3D scene on a busy 2-core machine
        pg.goto(f"http://127.0.0.1:{view.port}/")
        # waiting longer costs less than a rerun, which loads the scene again
        pg.wait_for_selector(".uplot", timeout=120_000)
        yield pg
        assert errors == [], errors


def _plot_png(page: Page) -> str:
    """The first plot's pixels, as its canvas holds them (a PNG data URL): read in the page, not
    through a screenshot, which waits for the compositor's next frame of the whole page (the
    software-rendered 3D scene included)."""
    png: str = page.locator(".uplot canvas").first.evaluate("c => c.toDataURL('image/png')")
    return png


def test_live_view_plots_change_during_a_run(viser_system: LiveStation, page: Page) -> None:
    assert page.locator(".uplot").count() == 4
    with viser_system.client() as c:
        arm_and_wait(c, 15)
        assert c.post("/api/runs", json={"scenario": "step", "duration_s": 6}).status_code == 202
        wait_until(lambda: abs(c.get("/api/state").json()["y_r"][0]) > 0.5, 15, "the car to move")
        first = _plot_png(page)
        time.sleep(1.0)
        second = _plot_png(page)
        assert first != second  # the rolling window moved and the signals changed
        time.sleep(2.0)
        # viser's notice about software WebGL (no GPU here) would cover the scene in the picture
        page.add_style_tag(content='[class*="Notification"] { display: none !important; }')
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "live_view.png"), timeout=90_000)
        if REFRESH_DOCS:
            shutil.copy(ARTIFACTS / "live_view.png", ROOT / "docs" / "live_view.png")
        wait_until(lambda: c.get("/api/runs/run-1").json()["status"] != "running", 30, "the run")


SLIDERS = ("delay (s)", "b speed", "b steering")
"""The live view's sliders, in order; each has a number box (viser renders it as a decimal
text input next to the slider)."""


def _number_box(page: Page, label: str) -> Locator:
    return page.locator('input[inputmode="decimal"]').nth(SLIDERS.index(label))


def test_rest_changes_show_in_the_live_view_and_back(viser_system: LiveStation, page: Page) -> None:
    with viser_system.client() as c:
        assert c.patch("/api/config", json={"delay_s": 1.25}).status_code == 200
        wait_until(
            lambda: _number_box(page, "delay (s)").input_value() == "1.25",
            5,
            "the slider to follow REST",
        )
        box = _number_box(page, "b speed")
        box.fill("9")
        box.press("Enter")
        wait_until(
            lambda: c.get("/api/config").json()["b"]["speed"] == 9.0,
            5,
            "the viser control to reach the config",
        )
        c.patch("/api/config", json={"delay_s": 0.0, "b": {"speed": 7.5}})


def test_the_scene_draws_the_track_and_puts_the_car_at_its_reported_pose(
    viser_system: LiveStation,
) -> None:
    """Server side (the scene's handles): the track is drawn once the car reports its pose on
    the oval, and the car box sits at that pose (the picture in docs/course.md is this scene)."""
    view = viser_system.server.config.app.state.view  # type: ignore[attr-defined]
    world = viser_system.runtime.world
    wait_until(lambda: view.track_drawn == "oval", 10, "the oval in the scene")
    pose = world.state()["pose"]
    wait_until(
        lambda: abs(view.car.position[0] - pose[0]) + abs(view.car.position[1] - pose[1]) < 0.05,
        5,
        "the car box at the status pose",
    )
    assert view.car.position[1] == pytest.approx(-6.0, abs=1.0)  # on the oval's lower straight
