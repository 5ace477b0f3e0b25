"""The car's camera end to end: a real ``vehicle-agent --camera sim`` process, the station in a
real uvicorn server, over zenoh on loopback, and Chromium on the dashboard.

Frames decode; their age follows the configured back delay (0, then 0.5 s); an outage of the
back direction stops them and the dashboard says so; the image routes need the token like the
WebSockets; the session recording has the camera as foxglove.CompressedImage.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import psutil
import pytest
import simplejpeg
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from tests.station.browser import chromium
from tests.station.live import (
    LiveStation,
    Proc,
    free_port,
    live_station,
    vehicle_process,
    viser_client,
    wait_until,
)

TOKEN = "video-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
FPS = 15
# frames cross a loaded 2-core machine: the bench measures the 30 ms goal on a quiet one;
# here the age must be the delay plus well under a frame period or two
AGE_SLACK_S = 0.15


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[LiveStation, Proc]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_process(endpoint, "--seed", "0", "--camera", "sim", "--camera-fps", str(FPS))
    record_dir: Path = tmp_path_factory.mktemp("recordings")
    try:
        wait_until(
            lambda: "ready" in vehicle.output or vehicle.p.poll() is not None, 20, "the agent"
        )
        assert vehicle.p.poll() is None, vehicle.output
        with live_station(
            connect=[endpoint],
            record_dir=record_dir,
            token=TOKEN,
            video_timeout_s=0.5,
            viser=True,
            viser_port=free_port(),
        ) as st:
            with st.client(headers=AUTH) as c:
                wait_until(
                    lambda: c.get("/api/video").json()["latest"] is not None,
                    30,
                    "the first camera frame",
                )
            yield st, vehicle
    finally:
        vehicle.close()


def mjpeg_ages(st: LiveStation, seconds: float) -> list[tuple[int, float, bytes]]:
    """(seq, X-Frame-Age-S, JPEG) of each part of ``/api/video.mjpeg`` read for ``seconds``."""
    out: list[tuple[int, float, bytes]] = []
    with (
        httpx.Client(base_url=st.url, timeout=5.0) as c,
        c.stream("GET", "/api/video.mjpeg", params={"token": TOKEN}) as r,
    ):
        assert r.status_code == 200
        assert r.headers["content-type"].startswith("multipart/x-mixed-replace")
        buf = b""
        end = time.monotonic() + seconds
        for chunk in r.iter_bytes():
            buf += chunk
            while True:
                head_end = buf.find(b"\r\n\r\n")
                if head_end < 0:
                    break
                head = dict(
                    line.split(": ", 1)
                    for line in buf[:head_end].decode().split("\r\n")
                    if ": " in line
                )
                n = int(head["Content-Length"])
                if len(buf) < head_end + 4 + n + 2:
                    break
                jpeg = buf[head_end + 4 : head_end + 4 + n]
                out.append((int(head["X-Frame-Seq"]), float(head["X-Frame-Age-S"]), jpeg))
                buf = buf[head_end + 4 + n + 2 :]
            if time.monotonic() > end:
                break
    return out


def test_frames_decode_and_need_the_token(video: tuple[LiveStation, Proc]) -> None:
    st, _ = video
    with httpx.Client(base_url=st.url, timeout=5.0) as anon, st.client(headers=AUTH) as c:
        r = c.get("/api/video/frame.jpg")
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        assert float(r.headers["X-Frame-Age-S"]) >= 0
        assert simplejpeg.decode_jpeg(r.content).shape == (480, 640, 3)
        for path in ("/api/video/frame.jpg", "/api/video.mjpeg"):
            assert anon.get(path).status_code == 401
            assert anon.get(path, params={"token": "wrong-token-1"}).status_code == 401
            foreign = {**AUTH, "Origin": "http://evil.example"}
            assert anon.get(path, headers=foreign).status_code == 403
        assert anon.get("/api/video/frame.jpg", params={"token": TOKEN}).status_code == 200
        state = c.get("/api/state").json()["video"]
        assert state["received"] > 0 and state["dropped"]["malformed"] == 0
        assert set(state["split_s"]) == {"encode", "transport", "emulated", "serve"}
        assert state["split_s"]["encode"]["p50"] > 0


def test_the_viser_view_shows_the_camera(video: tuple[LiveStation, Proc]) -> None:
    st, _ = video
    view = st.view
    with viser_client(view):  # the view draws while a browser watches
        wait_until(lambda: view.video_frames >= 3, 5, "the live view to show camera frames")
    assert view.video is not None and view.video.image.shape == (240, 320, 3)
    assert view.video.image.std() > 10  # a picture, not the blank placeholder


def test_frame_age_follows_the_back_delay(video: tuple[LiveStation, Proc]) -> None:
    st, _ = video
    parts = mjpeg_ages(st, 1.0)
    assert len(parts) >= FPS // 2, parts
    seqs = [s for s, _, _ in parts]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    ages = sorted(a for _, a, _ in parts)
    assert ages[len(ages) // 2] < AGE_SLACK_S, ages
    assert simplejpeg.decode_jpeg(parts[-1][2]).shape == (480, 640, 3)
    with st.client(headers=AUTH) as c:
        assert c.patch("/api/config", json={"delay_s": 0.5}).status_code == 200
        try:
            # the delay ramps at 0.5 s/s: 1 s to reach 0.5 s, then the frames in flight
            wait_until(
                lambda: (c.get("/api/video").json()["latest"] or {}).get("age_s", 0) > 0.5,
                5,
                "frames 0.5 s old",
            )
            time.sleep(1.0)
            delayed = sorted(a for _, a, _ in mjpeg_ages(st, 1.0))
            assert len(delayed) >= FPS // 2
            assert delayed[0] >= 0.5 and delayed[len(delayed) // 2] < 0.5 + AGE_SLACK_S, delayed
            split = c.get("/api/video").json()["split_s"]
            assert split["emulated"]["p99"] > 0.45
        finally:
            c.patch("/api/config", json={"delay_s": 0.0})


def _dashboard(browser: Any, st: LiveStation) -> tuple[Any, Any]:
    """A browser context with the token and the dashboard open, once its <img> has decoded
    the camera's frames."""
    context = browser.new_context()
    context.add_init_script(f"localStorage.setItem('teleop.token', '{TOKEN}')")
    page = context.new_page()
    page.goto(st.url + "/")
    page.wait_for_function(
        "document.querySelector('#video-img').naturalWidth === 640", timeout=15000
    )
    return context, page


def test_an_outage_stops_the_frames_and_the_dashboard_says_so(
    video: tuple[LiveStation, Proc],
) -> None:
    st, _ = video
    with chromium() as browser, st.client(headers=AUTH) as c:
        context, page = _dashboard(browser, st)  # it shows the stream: frames decoded
        page.wait_for_function(
            "document.querySelector('#video-info').textContent.includes('fps')", timeout=5000
        )
        # a loaded machine can stall the frames past the 0.5 s timeout for a moment: start from
        # a dashboard that shows no outage
        page.wait_for_function(
            "document.querySelector('#video-outage').classList.contains('hidden')", timeout=5000
        )
        # longer than the checks below take on a loaded machine (it is cleared after them): the
        # page must not see the outage end before it is asked whether it shows it
        r = c.post("/api/faults", json={"kind": "outage", "direction": "back", "duration_s": 30})
        assert r.status_code in (200, 201), r.text
        try:
            wait_until(lambda: c.get("/api/video").json()["outage"], 3, "the video outage")
            seq = c.get("/api/video").json()["latest"]["seq"]
            time.sleep(0.5)
            assert c.get("/api/video").json()["latest"]["seq"] == seq  # no frame got through
            page.wait_for_function(
                "(() => { const el = document.querySelector('#video-outage');"
                " return el.textContent.includes('NO VIDEO') && el.checkVisibility(); })()",
                timeout=5000,
            )
        finally:
            c.delete("/api/faults")
        wait_until(lambda: not c.get("/api/video").json()["outage"], 5, "the video to return")
        page.wait_for_function(
            "document.querySelector('#video-outage').classList.contains('hidden')", timeout=5000
        )
        page.screenshot(path=str(Path("test-artifacts") / "dashboard-video.png"))
        context.close()


def test_the_session_recording_has_the_camera(video: tuple[LiveStation, Proc]) -> None:
    st, _ = video
    with st.client(headers=AUTH) as c:
        path = Path(c.post("/api/recording/start").json()["path"])
        time.sleep(1.0)
        c.post("/api/recording/stop")
    images = []
    with path.open("rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, _channel, message, decoded in reader.iter_decoded_messages(
            topics=["/camera/image"]
        ):
            assert schema is not None and schema.name == "foxglove.CompressedImage"
            images.append((message.log_time, decoded))
    assert len(images) >= FPS // 2, len(images)
    _, first = images[0]
    assert first.format == "jpeg" and first.frame_id == "camera"
    assert simplejpeg.decode_jpeg(first.data).shape == (480, 640, 3)
    times = [t for t, _ in images]
    assert times == sorted(times)


def test_a_failed_camera_is_named_in_the_dashboard() -> None:
    """The car's camera process dies: the frames stop, the car drives on, and the dashboard's
    NO VIDEO message says the car's camera failed (the car's status reports it)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_process(endpoint, "--seed", "0", "--camera", "sim", "--camera-fps", str(FPS))
    try:
        wait_until(lambda: "ready" in vehicle.output, 20, "the agent")
        with (
            live_station(connect=[endpoint], token=TOKEN, video_timeout_s=0.5) as st,
            st.client(headers=AUTH) as c,
            chromium() as browser,
        ):
            wait_until(lambda: c.get("/api/video").json()["latest"], 30, "the first frame")
            context, page = _dashboard(browser, st)
            camera = [
                child
                for child in psutil.Process(vehicle.p.pid).children()
                if "vehicle_agent.camera_process" in " ".join(child.cmdline())
            ]
            assert len(camera) == 1
            camera[0].kill()
            page.wait_for_function(
                "document.querySelector('#video-outage').textContent.includes('camera failed')",
                timeout=10000,
            )
            assert c.get("/api/video").json()["camera"] == "failed"
            assert vehicle.p.poll() is None
            assert c.get("/api/health").json()["vehicle"]["alive"] is True
            context.close()
    finally:
        vehicle.close()
