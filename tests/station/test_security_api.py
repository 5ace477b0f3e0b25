"""What a reset, a web page and a rebound DNS name can and cannot do to the car: a real vehicle
agent process over zenoh, the station in a real uvicorn server, real Chromium for the pages."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import Any

import httpx
import pytest
from websockets.sync.client import connect

from tests.station.browser import chromium
from tests.station.live import DEFAULTS, LiveStation, Proc, arm_and_wait, wait_until


@pytest.fixture
def api(system: tuple[LiveStation, Proc]) -> Iterator[httpx.Client]:
    st, _ = system
    with st.client() as c:
        yield c
        c.post("/api/estop")
        wait_until(lambda: abs(state(c)["y_r"][0]) < 0.02, 15.0, "the car to stop")
        c.post("/api/disarm")
        wait_until(
            lambda: (r := c.get("/api/runs").json()) == [] or r[-1]["status"] != "running",
            20.0,
            "the run to end",
        )
        assert c.patch("/api/config", json=DEFAULTS).status_code == 200


def state(c: httpx.Client) -> dict[str, Any]:
    result: dict[str, Any] = c.get("/api/state").json()
    return result


def events(c: httpx.Client, n: int = 50) -> list[dict[str, Any]]:
    r = c.get("/api/events", params={"limit": n})
    assert r.status_code == 200, r.text
    result: list[dict[str, Any]] = r.json()
    return result


# reset never starts motion ----------------------------------------------------------------


def test_a_run_on_a_disarmed_car_is_refused_and_changes_nothing(api: httpx.Client) -> None:
    runs, config = api.get("/api/runs").json(), api.get("/api/config").json()
    r = api.post("/api/runs", json={"scenario": "step", "config": {"delay_s": 0.3}})
    assert r.status_code == 409
    assert "not armed" in r.json()["detail"]
    time.sleep(0.5)
    s = state(api)
    assert not s["armed"] and not s["vehicle_flags"]["armed"]
    assert abs(s["y_r"][0]) < 0.02
    assert api.get("/api/runs").json() == runs
    assert api.get("/api/config").json() == config


def test_a_run_on_a_watchdog_latched_car_is_refused_until_armed(api: httpx.Client) -> None:
    arm_and_wait(api)
    # the forward link goes silent for longer than the watchdog: the car latches
    r = api.post("/api/faults", json={"kind": "outage", "direction": "forward", "duration_s": 1})
    assert r.status_code == 201, r.text
    wait_until(lambda: state(api)["vehicle_flags"]["watchdog_tripped"], 5.0, "the watchdog to trip")
    wait_until(lambda: not state(api)["faults"]["active"], 5.0, "the outage to end")
    time.sleep(0.5)
    s = state(api)
    assert s["vehicle_flags"]["watchdog_tripped"], "latched after the link came back"
    r = api.post("/api/runs", json={"scenario": "step", "duration_s": 3})
    assert r.status_code == 409 and "watchdog" in r.json()["detail"], r.text
    time.sleep(0.5)
    s = state(api)
    assert not s["vehicle_flags"]["armed"] and abs(s["y_r"][0]) < 0.02, "the car stays still"
    assert all(run["status"] != "running" for run in api.get("/api/runs").json())

    arm_and_wait(api)
    r = api.post("/api/runs", json={"scenario": "step", "duration_s": 3})
    assert r.status_code == 202, r.text
    wait_until(lambda: state(api)["y_r"][0] > 0.5, 10.0, "the armed car to drive the run")
    actions = [e["action"] for e in events(api)]
    assert "latch" in actions and "run_requested" in actions
    latches = [e for e in events(api) if e["action"] == "latch"]
    assert any(e["source"] == "vehicle" and "watchdog" in e["detail"] for e in latches), latches


def test_after_an_arm_the_car_holds_still_until_the_input_was_neutral(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    st, _ = system
    # from rest: what the car still does after the test before is not this arm's doing
    wait_until(lambda: abs(state(api)["y_r"][0]) < 0.005, 10.0, "the car at rest")
    stop = threading.Event()
    command = {"throttle": 0.5, "steering": 0.0}

    def operator() -> None:
        with connect(st.url.replace("http", "ws") + "/ws/input") as ws:
            while not stop.is_set():
                ws.send(json.dumps(command))
                time.sleep(0.02)

    t = threading.Thread(target=operator, daemon=True)
    t.start()
    try:
        time.sleep(0.3)  # the pedal is already down when the operator arms
        arm_and_wait(api)
        time.sleep(1.0)
        s = state(api)
        assert s["x_o"] == [0.0, 0.0] and abs(s["y_r"][0]) < 0.02, s["x_o"]
        assert "neutral" in (s["input"]["warning"] or "")
        command["throttle"] = 0.0
        time.sleep(0.2)
        command["throttle"] = 0.5
        wait_until(lambda: state(api)["x_o"][0] == 0.5, 2.0, "the input after neutral")
        wait_until(lambda: state(api)["y_r"][0] > 0.5, 10.0, "the car to drive")
    finally:
        stop.set()
        t.join(5)


class _Pedal:
    """The browser input socket held at one command from a thread (the operator's foot)."""

    def __init__(self, st: LiveStation, throttle: float) -> None:
        self.command = {"throttle": throttle, "steering": 0.0}
        self._stop = threading.Event()
        self._url = st.url.replace("http", "ws") + "/ws/input"
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        with connect(self._url) as ws:
            while not self._stop.is_set():
                ws.send(json.dumps(self.command))
                time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)


def test_a_frozen_vehicle_process_trips_the_watchdog_on_resume(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    st, vehicle = system
    pedal = _Pedal(st, 0.0)
    try:
        arm_and_wait(api)
        pedal.command["throttle"] = 0.4
        wait_until(lambda: state(api)["y_r"][0] > 1.5, 10.0, "the car to drive")
        os.kill(vehicle.p.pid, signal.SIGSTOP)
        try:
            time.sleep(1.0)
        finally:
            os.kill(vehicle.p.pid, signal.SIGCONT)
        s = wait_until(
            lambda: (x := state(api))["vehicle_flags"]["watchdog_tripped"] and x,
            3.0,
            "the watchdog to trip on resume",
        )
        assert not s["vehicle_flags"]["armed"]
        wait_until(lambda: abs(state(api)["y_r"][0]) < 0.02, 5.0, "the car to brake to a stop")
        time.sleep(1.0)  # the pedal is still down and the station still armed: latched
        s = state(api)
        assert s["armed"] and s["x_o"][0] == 0.4
        assert s["vehicle_flags"]["watchdog_tripped"] and abs(s["y_r"][0]) < 0.02
        arm_and_wait(api)
        assert not state(api)["vehicle_flags"]["watchdog_tripped"]
        # the pedal still down: the arm holds the input neutral, and the car, which received
        # the pedal while latched, stays where it is
        speeds = []
        for _ in range(30):
            s = state(api)
            assert s["x_o"][0] == 0.0
            speeds.append(abs(s["y_r"][0]))
            time.sleep(0.05)
        # the car may still be settling from its brake, but it must not speed up, as a car that
        # extrapolated what it received while latched would
        assert max(speeds) < 0.01, f"{max(speeds):.4f} m/s after the arm"
        assert max(speeds) <= speeds[0] + 0.001, f"sped up after the arm: {speeds}"
    finally:
        pedal.close()


# a browser-safe API ----------------------------------------------------------------------


def test_a_foreign_host_is_refused_before_any_route(api: httpx.Client) -> None:
    r = api.get("/api/state", headers={"Host": "evil.example:8000"})
    assert r.status_code == 400 and "STATION_ALLOWED_HOSTS" in r.json()["detail"]
    r = api.post("/api/arm", headers={"Host": "evil.example"})
    assert r.status_code == 400
    time.sleep(0.3)
    assert not state(api)["armed"]
    assert api.get("/api/state", headers={"Host": "localhost:1"}).status_code == 200


def test_cross_origin_writes_are_refused(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    st, _ = system
    evil = {"Origin": "http://evil.example", "Content-Type": "text/plain"}
    r = api.post("/api/arm", headers=evil, content=b"{}")
    assert r.status_code == 403 and "evil.example" in r.json()["detail"]
    r = api.post("/api/arm", headers={"Sec-Fetch-Site": "cross-site"})
    assert r.status_code == 403
    r = api.post("/api/arm", headers={"Origin": "null"})
    assert r.status_code == 403
    time.sleep(0.3)
    assert not state(api)["armed"] and not state(api)["vehicle_flags"]["armed"]
    # a same-origin body that is not JSON
    before = api.get("/api/config").json()
    r = api.patch(
        "/api/config",
        headers={"Origin": st.url, "Content-Type": "text/plain"},
        content=json.dumps({"delay_s": 0.4}),
    )
    assert r.status_code == 415
    assert api.get("/api/config").json() == before
    # the station's own page: same origin, JSON
    r = api.post("/api/disarm", headers={"Origin": st.url, "Sec-Fetch-Site": "same-origin"})
    assert r.status_code == 200


def test_the_api_docs_declare_the_bearer_scheme_and_are_served_locally(
    api: httpx.Client,
) -> None:
    spec = api.get("/openapi.json").json()
    schemes = spec["components"]["securitySchemes"]
    assert any(s == {"type": "http", "scheme": "bearer", **_desc(s)} for s in schemes.values())
    assert spec["paths"]["/api/arm"]["post"]["security"]
    for page, asset in (("/docs", "swagger-ui-bundle.js"), ("/redoc", "redoc.standalone.js")):
        html = api.get(page).text
        assert f"/docs-assets/{asset}" in html
        assert "cdn" not in html.lower() and "fonts.googleapis" not in html
        r = api.get(f"/docs-assets/{asset}")
        assert r.status_code == 200 and len(r.content) > 100_000


def _desc(s: dict[str, Any]) -> dict[str, Any]:
    return {"description": s["description"]} if "description" in s else {}


def test_the_audit_trail_names_action_source_and_client(api: httpx.Client) -> None:
    api.post("/api/arm")
    api.patch("/api/config", json={"delay_s": 0.1})
    api.post("/api/estop")
    api.post("/api/disarm")
    # this test's own requests (the car's reports, e.g. its e-stop latch, may come in between)
    got = [e for e in events(api, 20) if e["source"] == "rest"][-4:]
    assert [e["action"] for e in got] == ["arm", "config", "estop", "disarm"]
    for e in got:
        assert e["source"] == "rest" and e["client"].startswith("127.0.0.1:")
    assert "delay_s=0.1" in got[1]["detail"]
    assert api.get("/api/events", params={"limit": 0}).status_code == 422


# pages in a real browser -------------------------------------------------------------------


class _EvilPage(BaseHTTPRequestHandler):
    target = ""

    def do_GET(self) -> None:
        page = f"""<!doctype html><title>evil</title>
<form id="f" method="POST" action="{self.target}/api/arm" enctype="text/plain">
<input name="x" value="y"></form>
<script>
const t = "{self.target}";
const opts = {{method: "POST", mode: "no-cors"}};
Promise.allSettled([
  fetch(t + "/api/arm", opts),
  fetch(t + "/api/arm", {{...opts, headers: {{"Content-Type": "text/plain"}}, body: "{{}}"}}),
  fetch(t + "/api/runs", {{...opts, headers: {{"Content-Type": "text/plain"}},
        body: JSON.stringify({{scenario: "step"}})}}),
]).then(() => {{ document.title = "sent"; }});
</script>"""
        body = page.encode()
        self.send_response(200)
        self.send_header("Content-Type", "text/html")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        self.wfile.write(body)

    def log_message(self, format: str, *args: Any) -> None:
        """Quiet."""


def test_a_page_from_another_origin_cannot_arm_the_car(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    st, _ = system
    handler = type("Evil", (_EvilPage,), {"target": st.url})
    evil = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    before = len(events(api, 1000))
    try:
        with chromium() as browser:
            page = browser.new_page()
            page.goto(f"http://localhost:{evil.server_address[1]}/")
            page.wait_for_function("document.title === 'sent'", timeout=20_000)
            page.evaluate("document.getElementById('f').submit()")
            page.wait_for_load_state()
            page.close()
        time.sleep(0.5)
        s = state(api)
        assert not s["armed"] and not s["vehicle_flags"]["armed"]
        assert len(events(api, 1000)) == before, "nothing reached a route"
    finally:
        evil.shutdown()


def test_a_rebound_name_cannot_reach_the_api(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    """DNS rebinding: the attacker's name resolves to 127.0.0.1, so its page is same-origin
    with the station; the Host header still carries the attacker's name."""
    st, _ = system
    port = st.url.rsplit(":", 1)[1]
    with chromium("--host-resolver-rules=MAP evil.example 127.0.0.1") as browser:
        page = browser.new_page()
        r = page.goto(f"http://evil.example:{port}/")
        assert r is not None and r.status == 400
        status = page.evaluate("fetch('/api/arm', {method: 'POST'}).then(r => r.status)")
        assert status == 400
        page.close()
    assert not state(api)["armed"]
