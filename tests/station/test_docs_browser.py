"""The API docs in a real Chromium: Swagger UI and ReDoc load from the station itself (nothing
fetched elsewhere), and Swagger's Authorize button sends the bearer token, so a mutating route
works from the page."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from playwright.sync_api import Page, Request

from tests.station.browser import chromium
from tests.station.live import LiveStation, free_port, live_station, wait_until

TOKEN = "docs-test-token-4711"


@pytest.fixture(scope="module")
def station() -> Iterator[LiveStation]:
    with live_station(listen=[f"tcp/127.0.0.1:{free_port()}"], token=TOKEN) as st:
        yield st


@pytest.fixture
def page(station: LiveStation) -> Iterator[tuple[Page, list[str]]]:
    with chromium() as browser:
        p = browser.new_page()
        requested: list[str] = []
        blocked: list[str] = []

        def seen(r: Request) -> None:
            requested.append(r.url)

        def failed(r: Request) -> None:
            if r.failure == "csp" or "BLOCKED_BY_CSP" in (r.failure or ""):
                blocked.append(r.url)

        p.on("request", seen)
        p.on("requestfailed", failed)
        yield p, requested
        # what a page tried to fetch from elsewhere never left: the policy blocked it
        local = (station.url, f"blob:{station.url}")
        assert [u for u in requested if not u.startswith(local)] == blocked, blocked
        p.close()


def test_swagger_authorize_sends_the_token(
    station: LiveStation, page: tuple[Page, list[str]]
) -> None:
    p, _ = page
    p.goto(station.url + "/docs")
    p.locator("button.authorize").first.click()
    p.locator(".modal-ux input").first.fill(TOKEN)
    p.locator(".modal-ux button.authorize").first.click()
    p.locator(".modal-ux button.btn-done").first.click()
    op = p.locator('.opblock-post:has([data-path="/api/arm"])').first
    op.locator(".opblock-summary").click()
    op.locator(".try-out__btn").click()
    with p.expect_response(lambda r: r.url.endswith("/api/arm")) as answer:
        op.locator(".execute").click()
    assert answer.value.status == 200
    wait_until(lambda: station.runtime.controller.armed, 10, "the arm from Swagger")


def test_without_the_token_swagger_gets_401(
    station: LiveStation, page: tuple[Page, list[str]]
) -> None:
    p, _ = page
    station.runtime.controller.disarm()
    p.goto(station.url + "/docs")
    op = p.locator('.opblock-post:has([data-path="/api/arm"])').first
    op.locator(".opblock-summary").click()
    op.locator(".try-out__btn").click()
    with p.expect_response(lambda r: r.url.endswith("/api/arm")) as answer:
        op.locator(".execute").click()
    assert answer.value.status == 401
    assert not station.runtime.controller.armed


def test_redoc_renders_offline(station: LiveStation, page: tuple[Page, list[str]]) -> None:
    p, requested = page
    p.goto(station.url + "/redoc")
    p.wait_for_selector("text=teleop-station", timeout=20_000)
    p.get_by_text("/api/arm", exact=True).first.wait_for(timeout=20_000)
    assert requested[0] == station.url + "/redoc"
