"""The dashboard (``web/``) in a real Chromium against a real station and simulated vehicle.

Both run as processes (``python -m vehicle_agent.cli --backend sim`` and ``python -m station``),
zenoh peers on loopback; every check reads the station's REST API or the page itself.
Screenshots go to ``test-artifacts/``.
"""

from __future__ import annotations

import csv
import io
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import Browser, ConsoleMessage, Page

from station.runs import RunRequest
from teleop_core import params
from tests.station.browser import ARTIFACTS, chromium
from tests.station.live import DEFAULTS, free_port, wait_until

ROOT = Path(__file__).resolve().parents[2]
G29_ID = "Logitech G29 Driving Force Racing Wheel (Vendor: 046d Product: c24f)"
FAKE_GAMEPAD = """
window.__axes = [0, 1, 1, 0, 0, 1];
Object.defineProperty(navigator, "getGamepads", {
  configurable: true,
  value: () => [{
    id: G29_ID, index: 0, connected: true, mapping: "", timestamp: performance.now(),
    axes: window.__axes.slice(),
    buttons: Array.from({length: 25}, () => ({pressed: false, touched: false, value: 0})),
  }, null, null, null],
});
""".replace("G29_ID", json.dumps(G29_ID))
"""A G29 as Chromium on Linux shows it: wheel on axis 0, clutch 1, throttle 2, brake 5; the
pedals rest at +1 and go to -1 when pressed."""

WAIT = 10.0
"""Timeout for what a test does not time (page updates, arming, a car getting going): generous,
since the machine may be busy; the limits the issue states (3 s) are kept as they are."""


@dataclass
class Live:
    url: str
    viser_port: int
    api: httpx.Client

    def state(self) -> dict[str, Any]:
        data: dict[str, Any] = self.api.get("/api/state").json()
        return data

    def config(self) -> dict[str, Any]:
        data: dict[str, Any] = self.api.get("/api/config").json()
        return data

    def speed(self) -> float:
        return float(self.state()["y_r"][0])

    def reset(self) -> None:
        """Defaults, e-stopped, and the car at rest: each test starts from the same place."""
        self.api.patch("/api/config", json=DEFAULTS).raise_for_status()
        self.api.post("/api/estop").raise_for_status()
        wait_until(lambda: abs(self.speed()) < 0.05, WAIT, "the car to stop")


def _start(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as out:
        return subprocess.Popen(args, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT)


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Live]:
    tmp = tmp_path_factory.mktemp("dashboard")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port, viser_port = free_port(), free_port()
    # a watchdog longer than the default 0.3 s: beside the software-rendered pages and the other
    # test worker the station's loop can stall that long, and the car would latch mid-test (the
    # watchdog has tests of its own)
    vehicle = _start(
        [
            sys.executable, "-m", "vehicle_agent.cli", "--backend", "sim", "--listen", endpoint,
            "--watchdog-s", "2.0",
        ],
        tmp / "vehicle.log",
    )  # fmt: skip
    station = _start(
        [
            sys.executable, "-m", "station", "--port", str(port), "--viser-port", str(viser_port),
            "--connect", endpoint, "--record-dir", str(tmp / "recordings"),
        ],
        tmp / "station.log",
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    api = httpx.Client(base_url=url, timeout=5)

    def connected() -> bool:
        for p, name in ((vehicle, "vehicle"), (station, "station")):
            assert p.poll() is None, f"{name} exited:\n" + (tmp / f"{name}.log").read_text()
        try:
            return bool(api.get("/api/health").json()["vehicle"]["connected"])
        except httpx.HTTPError:
            return False

    try:
        wait_until(connected, 30, "the station to see the vehicle", 0.2)
        yield Live(url, viser_port, api)
    finally:
        api.close()
        codes: dict[str, int | None] = {}
        for p, name in ((station, "station"), (vehicle, "vehicle")):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            try:
                codes[name] = p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
                codes[name] = None
    # uvicorn ends its graceful shutdown by re-raising the signal it caught
    assert codes["station"] == 0, codes
    assert codes["vehicle"] == 0, codes
    station_log = (tmp / "station.log").read_text()
    assert "Traceback" not in station_log, station_log


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    ARTIFACTS.mkdir(exist_ok=True)
    with chromium() as b:
        yield b


@dataclass
class Dashboard:
    page: Page
    console_errors: list[str]
    page_errors: list[str]

    def field(self, name: str) -> Any:
        return self.page.locator(f'form.setting[data-field="{name}"]')

    def set_number(self, name: str, value: str) -> None:
        form = self.field(name)
        form.locator("input").fill(value)
        form.locator("button").click()

    def error(self, name: str) -> str:
        return self.page.locator(f'[data-err="{name}"]').inner_text()

    def text(self, selector: str) -> str:
        return self.page.locator(selector).inner_text()

    def shot(self, name: str) -> Path:
        path = ARTIFACTS / f"dashboard-{name}.png"
        self.page.screenshot(path=str(path), full_page=True)
        return path


@contextmanager
def open_dashboard(
    browser: Browser, live: Live, init_script: str | None = None
) -> Iterator[Dashboard]:
    context = browser.new_context(viewport={"width": 1500, "height": 1000})
    if init_script is not None:
        context.add_init_script(init_script)
    page = context.new_page()
    d = Dashboard(page, [], [])

    def on_console(m: ConsoleMessage) -> None:
        if m.type == "error":
            d.console_errors.append(m.text)

    page.on("console", on_console)
    page.on("pageerror", lambda e: d.page_errors.append(str(e)))
    page.goto(live.url + "/")
    page.wait_for_function(
        "document.querySelector('#vehicle-badge').textContent === 'vehicle connected'",
        timeout=10_000,
    )
    try:
        yield d
    finally:
        context.close()
    assert d.page_errors == [], "no uncaught exceptions in the page"


@pytest.fixture
def dash(browser: Browser, live: Live) -> Iterator[Dashboard]:
    live.reset()
    with open_dashboard(browser, live) as d:
        yield d


@pytest.fixture
def pad_dash(browser: Browser, live: Live) -> Iterator[Dashboard]:
    live.reset()
    with open_dashboard(browser, live, FAKE_GAMEPAD) as d:
        yield d


def displayed_seconds(d: Dashboard, selector: str) -> float | None:
    text = d.text(selector)
    return float(text.removesuffix(" s")) if text.endswith(" s") else None


def test_loads_without_errors_and_shows_connected(dash: Dashboard, live: Live) -> None:
    page = dash.page
    assert dash.text("#station-badge") == "station online"
    assert dash.text("#s-vehicle") == "connected"
    assert page.locator("#estop").is_visible()
    delay = wait_until(lambda: displayed_seconds(dash, "#m-delay-fwd"), WAIT, "a measured delay")
    assert 0 <= delay < 0.05
    assert page.locator('input[name="b.speed"]').input_value() == "7.5"
    # the forms' bounds and the run's defaults come from the schema: the page writes none
    wait_until(lambda: page.evaluate("document.body.dataset.schema") == "applied", WAIT, "schema")
    for name, p in [("delay_s", params.DELAY_S), ("jitter_s", params.JITTER_S),
                    ("loss", params.LOSS), ("b.steering", params.B_STEERING),
                    ("step", params.STEP), ("target_speed", params.TARGET_SPEED)]:  # fmt: skip
        box = page.locator(f'input[name="{name}"]')
        low = p.ge if p.ge is not None else p.gt
        assert (box.get_attribute("min"), box.get_attribute("max")) == (f"{low:g}", f"{p.le:g}")
    assert dash.field("b.speed").locator(".range").inner_text() == f"(0, {params.B_SPEED.le:g}]"
    run_form = page.locator("#run-form")
    assert run_form.locator('input[name="step"]').input_value() == f"{params.STEP.default:g}"
    target = run_form.locator('input[name="target_speed"]').input_value()
    assert float(target) == params.TARGET_SPEED.default
    duration = run_form.locator('input[name="duration_s"]').input_value()
    assert float(duration) == RunRequest.model_fields["duration_s"].default
    link = page.locator("#viser-link")
    assert link.get_attribute("href") == f"http://127.0.0.1:{live.viser_port}/"
    # this car has no camera: the page says so and opens no stream that would never send
    assert "no frame from the car yet" in dash.text("#video-outage")
    assert page.locator("#video-img").get_attribute("src") is None
    dash.shot("loaded")
    assert dash.console_errors == []
    assert dash.page_errors == []


def test_delay_and_b_through_the_ui(dash: Dashboard, live: Live, browser: Browser) -> None:
    dash.set_number("delay_s", "0.5")
    dash.field("b.speed").locator("input").fill("8")
    dash.field("b.speed").locator("input").press("Enter")
    cfg = wait_until(
        lambda: (c := live.config())["delay_s"] == 0.5 and c["b"]["speed"] == 8.0 and c,
        WAIT,
        "/api/config to follow the UI",
    )
    assert cfg["b"]["steering"] == 5.0 and cfg["delay_back_s"] is None

    def both_near() -> bool:
        shown = displayed_seconds(dash, "#m-delay-fwd")
        measured = live.state()["measured"]["delay_forward_s"]
        return (
            shown is not None
            and measured is not None
            and abs(shown - 0.5) <= 0.01
            and abs(measured - 0.5) <= 0.01
        )

    start = time.monotonic()
    wait_until(both_near, 3, "the displayed and measured forward delay to reach 0.5 s")
    elapsed = time.monotonic() - start
    assert elapsed < 3
    wait_until(lambda: dash.text("#s-b").startswith("8"), WAIT, "the vehicle to apply b = 8")

    with open_dashboard(browser, live) as second:
        assert second.field("delay_s").locator("input").input_value() == "0.5"
        assert second.field("b.speed").locator("input").input_value() == "8"
        live.api.patch("/api/config", json={"jitter_s": 0.01}).raise_for_status()
        for d in (dash, second):
            wait_until(partial(_shows_value, d, "jitter_s", "0.01"), WAIT, "both pages to follow")
    dash.shot("delay-0.5")


def test_invalid_value_shows_the_servers_message_and_changes_nothing(
    dash: Dashboard, live: Live
) -> None:
    before = live.config()
    version = live.state()["config_version"]
    cases = [
        ("delay_s", {"delay_s": 9}, "9", "0"),
        ("b.speed", {"b": {"speed": 0}}, "0", "7.5"),
    ]
    for field, body, typed, server_value in cases:
        direct = live.api.patch("/api/config", json=body)
        assert direct.status_code == 422
        expected = direct.json()["detail"][0]["msg"]
        dash.set_number(field, typed)
        wait_until(partial(_shows_error, dash, field, expected), WAIT, f"the message at {field}")
        wait_until(partial(_shows_value, dash, field, server_value), WAIT, f"{field} reverted")
    dash.page.locator('select[name="encoder"]').select_option("reflecting")
    wait_until(
        lambda: "require encoder 'matched'" in dash.error("encoder"), WAIT, "encoder message"
    )
    wait_until(
        lambda: dash.page.locator('select[name="encoder"]').input_value() == "matched",
        WAIT,
        "the encoder back on the server's value",
    )
    dash.shot("invalid")
    assert live.config() == before
    assert live.state()["config_version"] == version


def _shows_error(d: Dashboard, field: str, msg: str) -> bool:
    return d.error(field) == msg


def _shows_value(d: Dashboard, field: str, value: str) -> bool:
    return bool(d.field(field).locator("input").input_value() == value)


def _drive_until_moving(live: Live, dash: Dashboard) -> None:
    # an arm holds the car until the input has been neutral: the released key's ramp first (the
    # page's own value: a station that is not armed sends neutral whatever the input)
    wait_until(lambda: dash.text("#v-throttle") == "0.00", WAIT, "the keyboard to be released")
    dash.page.locator("#arm").click()
    wait_until(lambda: live.state()["vehicle_flags"]["armed"], WAIT, "the vehicle to arm")
    dash.page.keyboard.down("ArrowUp")
    wait_until(lambda: live.speed() > 0.5, WAIT, "the car to move under keyboard throttle")


def _stops(live: Live, timeout_s: float = 3.0) -> float:
    """Seconds until the car reads stopped (< 0.05 m/s); the issue's limit is 3 s."""
    start = time.monotonic()
    wait_until(lambda: abs(live.speed()) < 0.05, timeout_s, "the car to stop")
    return time.monotonic() - start


def test_a_course_run_drives_the_simulated_car_along_its_track(dash: Dashboard, live: Live) -> None:
    """``{"scenario": "course"}``: the driver model drives the car through the real link on the
    track its status reports (the oval), seeing the pose integrated from the delayed feedback.
    Runs before the keyboard test, while the car still stands where it started."""
    world = live.api.get("/api/world").json()
    assert world["track"] == "oval" and world["off_track"] is False, world  # precondition
    r = live.api.post("/api/runs", json={"scenario": "course", "duration_s": 6})
    assert r.status_code == 409 and "arm" in r.text  # a run never arms the car
    live.api.post("/api/arm").raise_for_status()
    wait_until(lambda: live.state()["vehicle_flags"]["armed"], WAIT, "the vehicle to arm")
    # the default mode: in the matched wave modes the steering command is a yaw-rate demand the
    # car's steering servo follows; 6 s from rest take the car into the oval's first turn
    req = {"scenario": "course", "duration_s": 6}
    r = live.api.post("/api/runs", json=req)
    assert r.status_code == 202, r.text
    run_id = r.json()["id"]
    wait_until(
        lambda: live.api.get(f"/api/runs/{run_id}").json()["status"] != "running",
        30,
        "the course run to end",
    )
    run = live.api.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "done", (run.get("error"), run)
    course = run["metrics"]["course"]
    # 6 s from rest towards the driver's 5 m/s: well past 10 m along the centreline
    assert course["progress_m"] > 10.0, course
    assert course["off_track_s"] == 0.0, course
    assert course["completed"] is False and course["lap_length_m"] == pytest.approx(77.7, 0.01)
    bad = live.api.post("/api/runs", json={"scenario": "course", "driver": {"reaction_s": 9}})
    assert bad.status_code == 422 and "reaction_s" in bad.text
    # the map, which asked only for the newer points of the trail while the car drove, holds
    # the trail the station holds: as many points, up to the same number
    canvas = dash.page.locator("#map-canvas")

    def same_trail() -> bool:
        world = live.api.get("/api/world").json()
        held = (canvas.get_attribute("data-trail"), canvas.get_attribute("data-trail-end"))
        return len(world["trail"]) > 20 and held == (
            str(len(world["trail"])),
            str(world["trail_end"]),
        )

    wait_until(same_trail, WAIT, "the map's trail to be the station's")


def test_keyboard_drives_and_the_estop_stops_the_car(dash: Dashboard, live: Live) -> None:
    page = dash.page
    _drive_until_moving(live, dash)
    page.keyboard.down("ArrowLeft")
    s = wait_until(lambda: (s := live.state())["x_o"][1] > 0.5 and s, WAIT, "steering to the left")
    assert 0.3 < s["x_o"][0] <= 0.5, "keyboard throttle ramps to its limit (0.5)"
    page.keyboard.up("ArrowLeft")
    assert page.locator("#estop-badge").is_hidden(), "arming cleared the latch"

    page.locator("#estop").click()  # the throttle key is still held
    assert _stops(live) < 3
    state = live.state()
    assert state["estop"] and state["vehicle_flags"]["estop"]
    wait_until(lambda: page.locator("#estop-badge").is_visible(), WAIT, "the latched badge")
    assert dash.text("#estop-badge") == "E-STOP LATCHED"
    assert dash.text("#s-estop") == "LATCHED"
    dash.shot("estop")
    page.keyboard.up("ArrowUp")

    _drive_until_moving(live, dash)
    page.keyboard.press("Space")
    assert _stops(live) < 3
    assert live.state()["estop"]
    page.keyboard.up("ArrowUp")


def _speed_samples(text: str) -> dict[str, int]:
    """Operator and vehicle samples in a run's CSV from the first operator tick on."""
    rows = list(csv.DictReader(io.StringIO(text)))
    t0 = min(float(r["t_station_s"]) for r in rows if r["topic"] == "/operator")
    out = {"operator": 0, "vehicle": 0}
    for r in rows:
        name = {"/operator": "operator", "/vehicle": "vehicle"}.get(r["topic"])
        if name is not None and float(r["t_station_s"]) >= t0:
            out[name] += 1
    return out


def _calibrate(dash: Dashboard) -> None:
    page = dash.page
    axes: list[float] = [0, 1, 1, 0, 0, 1]

    def set_axes(**changes: float) -> None:
        for k, v in changes.items():
            axes[int(k[1:])] = v
        page.evaluate("a => { window.__axes = a; }", axes)
        time.sleep(0.15)  # a few samples of the wizard's 50 Hz poll

    page.locator("#calibrate").click()
    assert "Let go" in dash.text("#wizard-text")
    page.locator("#wizard-next").click()
    for axis, pressed in (("a0", -1.0), ("a2", -1.0), ("a5", -1.0)):
        set_axes(**{axis: pressed})
        page.locator("#wizard-next").click()
        set_axes(**{axis: 0.0 if axis == "a0" else 1.0})
    assert page.locator("#wizard").is_hidden()


def test_gamepad_drives_after_calibration(pad_dash: Dashboard, live: Live) -> None:
    d, page = pad_dash, pad_dash.page
    page.locator("#device").select_option("gamepad")
    wait_until(lambda: "G29" in d.text("#pad-status"), WAIT, "the fake wheel to be seen")
    wait_until(lambda: "calibrate this gamepad first" in d.text("#input-note"), WAIT, "the hint")
    _calibrate(d)
    mapping = d.text("#pad-mapping")
    for part in ("steering: axis 0", "throttle: axis 2", "brake: axis 5"):
        assert part in mapping
    cal = json.loads(page.evaluate("localStorage.getItem('teleop.gamepad.calibration')"))
    assert cal["throttle"] == {"axis": 2, "rest": 1, "pressed": -1}
    assert cal["steering"] == {"axis": 0, "rest": 0, "left": -1}

    page.locator("#arm").click()
    wait_until(lambda: live.state()["vehicle_flags"]["armed"], WAIT, "the vehicle to arm")
    page.evaluate("() => { window.__axes[2] = -1; window.__axes[0] = -0.5; }")
    s = wait_until(
        lambda: (s := live.state())["y_r"][0] > 0.5 and s, WAIT, "the car to move forward"
    )
    assert s["x_o"][0] == pytest.approx(1.0, abs=1e-6)
    assert s["x_o"][1] == pytest.approx(0.5, abs=1e-6), "half left on the wheel is +0.5"
    d.shot("gamepad")

    page.evaluate("() => { window.__axes[2] = 1; window.__axes[5] = -1; window.__axes[0] = 0; }")
    s = wait_until(lambda: (s := live.state())["x_o"][0] < -0.99 and s, WAIT, "the brake")
    assert s["x_o"][1] == 0.0
    page.evaluate("() => { window.__axes[5] = 1; }")
    page.locator("#estop").click()
    _stops(live, WAIT)


def test_scripted_run_from_the_runs_panel(dash: Dashboard, live: Live) -> None:
    page = dash.page
    live.api.patch("/api/config", json={"delay_s": 0.25}).raise_for_status()
    form = page.locator("#run-form")
    form.locator('select[name="scenario"]').select_option("step")
    form.locator('input[name="duration_s"]').fill("4")
    form.locator('input[name="step"]').fill("0.5")
    # a run never arms the car: refused (409, the reason shown), nothing started
    runs_before = live.api.get("/api/runs").json()
    form.locator("#run-start").click()
    err = form.locator('[data-err="run"]')
    wait_until(lambda: err.inner_text().startswith("409"), WAIT, "the refusal to show")
    assert "arm" in err.inner_text(), err.inner_text()  # says to arm first
    assert live.api.get("/api/runs").json() == runs_before
    assert not live.state()["vehicle_flags"]["armed"]
    page.locator("#arm").click()
    wait_until(lambda: live.state()["vehicle_flags"]["armed"], WAIT, "the vehicle to arm")
    form.locator("#run-start").click()
    wait_until(lambda: "running" in dash.text("#run-status"), WAIT, "the run to show as running")
    run_id = dash.text("#run-status").split(":")[0]
    assert live.api.get(f"/api/runs/{run_id}").json()["status"] == "running"
    wait_until(lambda: dash.text("#s-run") == f"{run_id} running", WAIT, "the run in the status")
    page.wait_for_function(
        "document.querySelector('#run-status').dataset.status === 'done'", timeout=90_000
    )
    run = live.api.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "done"
    m = run["metrics"]
    for side in ("operator", "vehicle"):
        cell = page.locator(f'#metrics tr[data-metric="final"] td[data-side="{side}"]')
        assert cell.inner_text() == f"{m[side]['final']:.3f}"
        iae = page.locator(f'#metrics tr[data-metric="iae"] td[data-side="{side}"]')
        assert iae.inner_text() == f"{m[side]['iae']:.3f}"
    assert m["vehicle"]["final"] > 2.0, "the car really ran the step"

    canvas = page.locator("#run-plot")
    page.wait_for_function("Number(document.querySelector('#run-plot').dataset.operator) > 0")
    expected = _speed_samples(live.api.get(f"/api/runs/{run_id}/recording.csv").text)
    for series, n in expected.items():
        assert n > 100, f"{series}: samples of the 4 s run (200 Hz, fewer if the loop overran)"
        assert canvas.get_attribute(f"data-{series}") == str(n), f"every {series} sample plotted"
    colored = page.evaluate(
        """() => {
          const c = document.querySelector('#run-plot');
          const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          const near = (i, r, g, b) => Math.abs(px[i] - r) < 40
            && Math.abs(px[i + 1] - g) < 40 && Math.abs(px[i + 2] - b) < 40;
          let yo = 0, yr = 0;
          for (let i = 0; i < px.length; i += 4) {
            if (near(i, 0x4f, 0xc3, 0xf7)) yo++;
            if (near(i, 0xff, 0xb7, 0x4d)) yr++;
          }
          return {yo, yr};
        }"""
    )
    assert colored["yo"] > 300 and colored["yr"] > 300, colored

    links = {
        a.inner_text(): str(a.get_attribute("href")) for a in page.locator("#run-links a").all()
    }
    mcap = live.api.get(links["recording.mcap"])
    assert mcap.status_code == 200 and mcap.content.startswith(b"\x89MCAP")
    table = live.api.get(links["recording.csv"])
    assert table.status_code == 200 and table.text.startswith("topic,t_station_s,")
    page.locator("#run-plot").scroll_into_view_if_needed()
    dash.shot("run")


def test_token_and_vehicle_disconnected(browser: Browser, tmp_path: Path) -> None:
    """A station with ``--token`` and no vehicle: the page says what is missing, a change without
    the token shows the 401 and applies nothing, with the token it applies."""
    port = free_port()
    station = _start(
        [
            sys.executable, "-m", "station", "--port", str(port), "--no-viser",
            "--token", "dashboard-test-token", "--record-dir", str(tmp_path / "recordings"),
        ],
        tmp_path / "station.log",
    )  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=url, timeout=5) as api:

            def up() -> bool:
                assert station.poll() is None, (tmp_path / "station.log").read_text()
                try:
                    return api.get("/api/health").status_code == 200
                except httpx.HTTPError:
                    return False

            wait_until(up, 30, "the station", 0.2)
            context = browser.new_context(viewport={"width": 1500, "height": 1000})
            page = context.new_page()
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url + "/")
            d = Dashboard(page, [], errors)
            wait_until(lambda: "requires a token" in d.text("#banner"), WAIT, "the token banner")
            wait_until(lambda: "refused" in d.text("#station-badge"), WAIT, "telemetry refused")
            assert page.locator("#viser-link").is_hidden()

            d.set_number("delay_s", "0.3")
            wait_until(lambda: d.error("delay_s").startswith("401"), WAIT, "the 401 message")
            assert "token" in d.error("delay_s")
            assert api.get("/api/config").json()["delay_s"] == 0.0

            page.locator("#token").fill("dashboard-test-token")
            page.locator("#token").press("Tab")
            wait_until(lambda: d.text("#station-badge") == "station online", WAIT, "telemetry")
            wait_until(
                lambda: d.text("#vehicle-badge") == "vehicle disconnected", WAIT, "no vehicle shown"
            )
            assert d.text("#s-vehicle") == "DISCONNECTED"
            d.set_number("delay_s", "0.3")
            wait_until(lambda: api.get("/api/config").json()["delay_s"] == 0.3, WAIT, "the change")
            wait_until(lambda: d.error("delay_s") == "", WAIT, "the 401 message to go")
            d.shot("token")
            context.close()
            assert errors == []
    finally:
        if station.poll() is None:
            station.send_signal(signal.SIGTERM)
        assert station.wait(10) in (0, -signal.SIGTERM)


def test_the_map_draws_the_track_and_the_car_where_its_status_says(
    dash: Dashboard, live: Live
) -> None:
    """The simulated car drives on the oval (its default track): the map fetches the track and
    draws its surface and borders, and the car at the pose its status reports."""
    page = dash.page
    page.wait_for_function(
        "(c => c.dataset.track === 'oval' && Number(c.dataset.trackPoints) > 100 && c.dataset.car)"
        "(document.querySelector('#map-canvas'))",
        timeout=WAIT * 1000,
    )
    world = live.api.get("/api/world").json()
    assert world["track"] == "oval" and world["track_known"]
    drawn = [float(v) for v in page.locator("#map-canvas").get_attribute("data-car").split(",")]
    assert drawn[:2] == pytest.approx(world["pose"][:2], abs=0.05)  # the car is at rest
    track = live.api.get("/api/world/track").json()
    assert len(track["left"]) == len(track["right"]) > 100
    # pixels: the track's surface colour and the car's are on the canvas, not just a blank
    counts = page.evaluate(
        """() => {
          const c = document.querySelector('#map-canvas');
          const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
          let surface = 0, car = 0;
          for (let i = 0; i < d.length; i += 4) {
            if (d[i] === 0x39 && d[i + 1] === 0x42 && d[i + 2] === 0x4f) surface++;
            if (d[i] === 0x4f && d[i + 1] === 0xa3 && d[i + 2] === 0xff) car++;
          }
          return {surface, car};
        }"""
    )
    assert counts["surface"] > 5000 and counts["car"] > 10, counts
    assert "oval" in dash.text("#map-info")
    page.locator("#map").screenshot(path=str(ARTIFACTS / "dashboard-map.png"))
