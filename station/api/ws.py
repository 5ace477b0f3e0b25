"""WebSockets: ``/ws/telemetry`` (50 Hz frames, bounded per-client queues, slow clients dropped)
and ``/ws/input`` (the dashboard's wheel, gamepad or keyboard values)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import time
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import PlainTextResponse

from station.api import faults
from station.api.deps import websocket_refusal
from station.runtime import StationRuntime

log = logging.getLogger(__name__)
router = APIRouter()

SLOW_CLIENT_CLOSE = 1013
"""Close code for a client that fell ``ws_queue`` frames behind ("try again later")."""


class TelemetryHub:
    """Serializes the latest snapshot once per frame and offers it to every client's queue; a
    client whose queue is full is dropped. Runs on the event loop, never touching the control
    loop beyond reading its latest snapshot."""

    def __init__(self, runtime: StationRuntime) -> None:
        self.runtime = runtime
        self.clients: set[asyncio.Queue[str | None]] = set()
        self.frames = 0
        self.dropped_clients = 0
        self._task: asyncio.Task[None] | None = None
        self._wanted = asyncio.Event()

    def add(self, q: asyncio.Queue[str | None]) -> None:
        """A client's queue joins; the frames start (again) if it is the only one."""
        self.clients.add(q)
        self._wanted.set()

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._run())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        for q in list(self.clients):
            with contextlib.suppress(asyncio.QueueFull):
                q.put_nowait(None)

    def frame(self) -> str:
        rt = self.runtime
        snap = rt.controller.snapshot.as_dict()
        snap["config_version"] = rt.store.version
        snap["vehicle_status"] = rt.link.status
        snap["control"] = rt.control_state()
        snap["vehicle_id"] = rt.vehicle_id
        snap["faults"] = faults.state(rt, time.monotonic())
        snap["run"] = (
            None
            if rt.runs.active is None
            else {"id": rt.runs.active.id, "status": rt.runs.active.status}
        )
        return json.dumps(snap, allow_nan=False, default=_none)

    async def _run(self) -> None:
        period = 1.0 / self.runtime.settings.telemetry_rate
        next_t = time.monotonic()
        while True:
            if not self.clients:
                # no one listens: sleep until a client comes instead of waking at the frame
                # rate for nothing (the server's thread is the REST API's too)
                self._wanted.clear()
                await self._wanted.wait()
                next_t = time.monotonic()
            next_t += period
            await asyncio.sleep(max(0.0, next_t - time.monotonic()))
            if not self.clients:
                continue
            try:
                text = self.frame()
            except ValueError:  # a non-finite value: skip the frame rather than send bad JSON
                continue
            self.frames += 1
            for q in list(self.clients):
                try:
                    q.put_nowait(text)
                except asyncio.QueueFull:
                    self.clients.discard(q)
                    self.dropped_clients += 1
                    with contextlib.suppress(asyncio.QueueEmpty):
                        q.get_nowait()
                    q.put_nowait(None)


def _none(_: Any) -> None:
    return None


async def _refuse(ws: WebSocket, reason: str) -> None:
    await ws.send_denial_response(
        PlainTextResponse(reason, status_code=401 if "token" in reason else 403)
    )


@router.websocket("/ws/telemetry")
async def telemetry(ws: WebSocket) -> None:
    rt: StationRuntime = ws.app.state.runtime
    hub: TelemetryHub = ws.app.state.telemetry
    reason = websocket_refusal(ws, rt)
    if reason is not None:
        await _refuse(ws, reason)
        return
    await ws.accept()
    q: asyncio.Queue[str | None] = asyncio.Queue(maxsize=rt.settings.ws_queue)
    hub.add(q)
    try:
        while True:
            text = await q.get()
            if text is None:
                await ws.close(code=SLOW_CLIENT_CLOSE if q not in hub.clients else 1001)
                return
            await ws.send_text(text)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        hub.clients.discard(q)


def parse_input(text: str) -> tuple[float, float]:
    """``{"throttle": t, "steering": s}``, both finite numbers in [-1, 1]; ValueError otherwise."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"not JSON: {exc.msg}") from None
    if not isinstance(obj, dict) or set(obj) != {"throttle", "steering"}:
        raise ValueError("expected exactly the fields throttle and steering")
    out = []
    for key in ("throttle", "steering"):
        v = obj[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ValueError(f"{key}: expected a finite number")
        if not -1.0 <= v <= 1.0:
            raise ValueError(f"{key}: expected a value in [-1, 1], got {v}")
        out.append(float(v))
    return out[0], out[1]


@router.websocket("/ws/input")
async def input_socket(ws: WebSocket) -> None:
    rt: StationRuntime = ws.app.state.runtime
    reason = websocket_refusal(ws, rt)
    if reason is not None:
        await _refuse(ws, reason)
        return
    await ws.accept()
    try:
        while True:
            text = await ws.receive_text()
            try:
                throttle, steering = parse_input(text)
            except ValueError as exc:
                rt.browser.rejected += 1
                await ws.send_text(json.dumps({"error": str(exc)}))
                continue
            why = rt.refusal()
            if why is not None:  # an observer's input drives nothing
                rt.browser.rejected += 1
                await ws.send_text(json.dumps({"error": why, "status": 409}))
                continue
            rt.browser.submit(throttle, steering, time.monotonic())
    except WebSocketDisconnect:
        pass
