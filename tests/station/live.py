"""Real parts for the station tests: the vehicle agent as a process, the station in a real
uvicorn server (in a thread of the test process, so tests can look inside), on loopback."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import httpx
import uvicorn

from station.app import create_app
from station.cli import server_config
from station.runtime import StationRuntime
from station.settings import StationSettings

if TYPE_CHECKING:  # the live view imports viser: only the tests that start it need it
    from station.view import LiveView

ROOT = Path(__file__).resolve().parents[2]

DEFAULTS: dict[str, Any] = {
    "delay_s": 0.0,
    "delay_back_s": None,
    "jitter_s": 0.0,
    "loss": 0.0,
    "mode": "wave+predictors",
    "encoder": "matched",
    "predictor": "mj",
    "steering_predictor": "zoh",
    "b": {"speed": 7.5, "steering": 5.0},
    "energy_guard": False,
    "input": "browser",
}
"""The station's live configuration at start (what tests put back when they are done)."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_until(cond: Callable[[], Any], timeout_s: float, what: str, period_s: float = 0.05) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(period_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def arm_and_wait(c: httpx.Client, timeout_s: float = 5.0) -> None:
    """Arm through REST and wait until the car confirms it (a run needs both)."""
    r = c.post("/api/arm")
    assert r.status_code == 200, r.text
    wait_until(
        lambda: c.get("/api/state").json()["vehicle_flags"]["armed"],
        timeout_s,
        "the car to confirm the arm",
    )


class Proc:
    """A subprocess with its output collected; killed at :meth:`close` if still running."""

    def __init__(self, args: list[str], env: dict[str, str] | None = None) -> None:
        self.args = args
        self.p = subprocess.Popen(
            args,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for raw in self.p.stdout:
            self.lines.append(raw.decode(errors="replace").rstrip())

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def terminate(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> float:
        """Send ``sig`` and wait; returns the seconds it took to exit."""
        start = time.monotonic()
        self.p.send_signal(sig)
        self.p.wait(timeout_s)
        return time.monotonic() - start

    def close(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)


def vehicle_process(endpoint: str, *extra: str, env: dict[str, str] | None = None) -> Proc:
    """``vehicle-agent --backend sim`` listening on ``endpoint``."""
    return Proc(
        [
            sys.executable,
            "-m",
            "vehicle_agent.cli",
            "--backend",
            "sim",
            "--listen",
            endpoint,
            *extra,
        ],
        env,
    )


@dataclass
class LiveStation:
    settings: StationSettings
    runtime: StationRuntime
    server: uvicorn.Server
    thread: threading.Thread
    url: str

    def client(self, **kw: Any) -> httpx.Client:
        return httpx.Client(base_url=self.url, timeout=10.0, **kw)

    @property
    def view(self) -> LiveView:
        """The station's viser live view (the station must run with ``viser=True``)."""
        app: Any = self.server.config.app
        view: LiveView | None = app.state.view
        assert view is not None, "this station runs without its live view"
        return view


def _viser_camera_message() -> bytes:
    """The camera message a browser sends when it connects to viser (viser then makes it a
    client)."""
    import msgspec
    from viser._messages import ViewerCameraMessage

    return msgspec.msgpack.encode(
        ViewerCameraMessage(
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(0.0, 0.0, 5.0),
            fov=1.0,
            near=0.01,
            far=100.0,
            image_height=480,
            image_width=640,
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        ).as_serializable_dict()
    )


@contextlib.contextmanager
def viser_client(view: LiveView, drain: bool = True) -> Iterator[Any]:
    """A browser's connection to the live view, without the browser: the WebSocket with
    viser's subprotocol and a browser's first message, yielded once viser counts it as a client
    (the view draws only while a browser watches). With ``drain`` its messages are read and
    dropped by a thread until it closes; without, the caller reads them."""
    import viser
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect
    from websockets.typing import Subprotocol

    protocol = [Subprotocol(f"viser-v{viser.__version__}")]
    before = len(view.server.get_clients())
    with connect(f"ws://127.0.0.1:{view.port}", subprotocols=protocol, close_timeout=1) as ws:
        ws.send(_viser_camera_message())

        def read_all() -> None:
            with contextlib.suppress(ConnectionClosed):
                while True:
                    ws.recv()

        if drain:
            threading.Thread(target=read_all, name="viser-client", daemon=True).start()
        wait_until(lambda: len(view.server.get_clients()) > before, 10, "the view's client")
        yield ws


@contextlib.contextmanager
def live_station(**overrides: Any) -> Iterator[LiveStation]:
    """A real uvicorn server running ``create_app`` on a free port (stopped on exit)."""
    settings = StationSettings(**{"port": 0, "viser": False, "seed": 0, **overrides})
    runtime = StationRuntime(settings)
    app = create_app(settings, runtime)
    server = uvicorn.Server(server_config(app, settings))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    wait_until(lambda: server.started, 20.0, "uvicorn to start")
    port = server.servers[0].sockets[0].getsockname()[1]
    runtime.bound_port = port
    try:
        yield LiveStation(settings, runtime, server, thread, f"http://127.0.0.1:{port}")
    finally:
        runtime.video.close_streams()  # as StationServer.shutdown does: open MJPEG streams end
        server.should_exit = True
        thread.join(10)
