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
from contextlib import contextmanager

import pytest
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import Locator, Page

from station.view import LiveView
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
    view = viser_system.view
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


ANIMATION_FRAME = """() => new Promise(done => {
    const late = setTimeout(() => done(false), 3000);
    requestAnimationFrame(() => { clearTimeout(late); done(true); });
})"""
"""True when the page draws a frame within 3 s: viser applies its messages in the render loop."""


def _diagnosis(page: Page, view: LiveView) -> str:
    """Which side stopped: the station's drawing, the browser's connection, or the page's
    render loop (where viser applies what it receives)."""
    draws = view.frames
    try:
        frame = page.evaluate(ANIMATION_FRAME)
        focus = page.evaluate("document.hasFocus()")
        icons = {
            state: page.locator(f".tabler-icon-{icon}").count()
            for state, icon in (("connected", "cloud-check"), ("inactive", "player-pause"))
        }
        browser = f"an animation frame within 3 s {frame}, focus {focus}, status icons {icons}"
    except PlaywrightError as exc:
        browser = f"unreadable ({exc})"
    return (
        f"station: {len(view.server.get_clients())} viser clients, {view.connects} connects, "
        f"{view.disconnects} disconnects, draws {draws} then {view.frames} after the page's "
        f"checks; page: {browser}"
    )


@contextmanager
def explained(page: Page, system: LiveStation) -> Iterator[None]:
    """A failure's message says which side stopped (see :func:`_diagnosis`)."""
    try:
        yield
    except (AssertionError, PlaywrightError) as exc:
        raise AssertionError(f"{exc}\n{_diagnosis(page, system.view)}") from exc


def _plot_png(page: Page) -> str:
    """The first plot's pixels, as its canvas holds them (a PNG data URL): read in the page, not
    through a screenshot, which waits for the compositor's next frame of the whole page (the
    software-rendered 3D scene included)."""
    png: str = page.locator(".uplot canvas").first.evaluate("c => c.toDataURL('image/png')")
    return png


def test_live_view_plots_change_during_a_run(viser_system: LiveStation, page: Page) -> None:
    assert page.locator(".uplot").count() == 4
    view = viser_system.view
    assert view.connects >= 1  # the page's connection, counted and logged
    assert len(view.server.get_clients()) == view.connects - view.disconnects
    with viser_system.client() as c, explained(page, viser_system):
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
    with viser_system.client() as c, explained(page, viser_system):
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
    view = viser_system.view
    world = viser_system.runtime.world
    wait_until(lambda: view.track_drawn == "oval", 10, "the oval in the scene")
    pose = world.state()["pose"]
    wait_until(
        lambda: abs(view.car.position[0] - pose[0]) + abs(view.car.position[1] - pose[1]) < 0.05,
        5,
        "the car box at the status pose",
    )
    assert view.car.position[1] == pytest.approx(-6.0, abs=1.0)  # on the oval's lower straight
