"""The car's camera at the station: frames from ``teleop/<id>/video`` through the back-link
emulation, the latest one for the API, the live view and the recordings, and the frame ages.

Frames take the feedback's path through the link emulator: each is decoded on arrival (zenoh's
thread, as the feedback is), its capture stamp mapped onto the station clock with the measured
offset (and this side's injected clock offset), and pushed into a
:class:`teleop_core.livelink.LiveLink` that the runtime configures with the same back delay,
jitter, loss and back-direction faults as the operator's feedback link, at the same moments (a
configuration change, a fault board change). A separate emulator instance, because frames are a
separate stream (their own sequence numbers, their own loss draws). A frame already due (no
delay) is released right there; delayed ones by the *pump* thread, which sleeps until the next
one falls due and is woken by an arrival only when that arrival falls due sooner. Frames never
cost the operator loop a tick, and every step that takes the interpreter lock is one the frame
needs (each wake-up of a thread is a chance to make the operator loop wait for the lock).

Age of a frame as the operator sees it, and its split (s, station clock):

    capture -> encoded       ``encode``    the vehicle's render or read and JPEG encode
    encoded -> arrived       ``transport`` zenoh, vehicle to station
    arrived -> released      ``emulated``  the link emulator's delay (back delay, jitter, faults)
    released -> served       ``serve``     waiting for and handing to an HTTP client

``age`` = served - capture = the sum. Served is when a response hands the frame's bytes to the
server (``GET /api/video/frame.jpg``, each part of ``GET /api/video.mjpeg``).
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from teleop_core.faults import Fault, FaultModel
from teleop_core.livelink import LiveLink
from teleop_core.wire import DROP_REASONS, VideoFrame, WireError, decode_video

log = logging.getLogger(__name__)

STATS_WINDOW = 300
"""Frames kept for the age percentiles (10 s at 30 fps)."""


@dataclass(frozen=True)
class ShownFrame:
    """A frame the emulator released: the frame, and on the station clock (s) when it was
    captured, encoded, reached the station and was released."""

    frame: VideoFrame
    captured_s: float
    arrived_s: float
    released_s: float

    @property
    def encoded_s(self) -> float:
        return self.captured_s + self.frame.encode_s

    def age_s(self, now_s: float) -> float:
        return now_s - self.captured_s


class VideoFeed:
    """Start with :meth:`start`, stop with :meth:`stop`. ``submit`` is zenoh's callback;
    ``configure`` and ``set_faults`` may be called from any thread and apply in the pump."""

    def __init__(
        self,
        vehicle_id: str,
        rng: np.random.Generator,
        clock_offset: Callable[[], float | None],
        skew: Callable[[], float],
        timeout_s: float = 1.0,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.link: LiveLink[VideoFrame] = LiveLink(rng)
        self.faults = FaultModel(rng.spawn(1)[0])
        self.link.faults = self.faults
        self.timeout_s = timeout_s
        """No frame released for this long is an outage (the dashboard says so), s."""
        self._clock_offset = clock_offset
        self._skew = skew
        self._wake = threading.Event()
        self._sleep_until = math.inf
        """When the pump will wake by itself (station clock, s); an arrival due sooner wakes it."""
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._pending_config: tuple[float, float, float] | None = None
        self._pending_faults: list[Fault] | None = None
        self._thread: threading.Thread | None = None
        self.latest: ShownFrame | None = None
        """The newest released frame (replaced whole)."""
        self.received = 0
        self.dropped = dict.fromkeys(DROP_REASONS, 0)
        self.listeners: list[Callable[[ShownFrame], None]] = []
        """Called with each released frame (recordings), in zenoh's thread or the pump's."""
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._released_at: deque[float] = deque(maxlen=64)
        self._split: deque[tuple[float, float, float, float]] = deque(maxlen=STATS_WINDOW)
        self.served = 0
        self.streams_closed = False
        """Set by :meth:`close_streams`: every open stream ends, new ones end at once."""

    # any thread --------------------------------------------------------------------------

    def submit(self, data: bytes) -> None:
        """A frame's bytes as they arrive (zenoh's thread): decoded and pushed into the
        emulator; released at once when already due, else the pump's, sooner if need be."""
        now = time.monotonic()
        with self._lock:
            self._apply_pending()
            self._push(data, now, now)
            self._release(now)
            due = self.link.next_due_s
            wake = due is not None and due < self._sleep_until
        if wake:
            self._wake.set()

    def configure(self, delay_s: float, jitter_s: float, loss: float) -> None:
        """The back direction's emulation (as the operator's feedback link has it), for the
        frames that arrive from now on."""
        with self._lock:
            self._pending_config = (delay_s, jitter_s, loss)

    def set_faults(self, faults: Iterable[Fault]) -> None:
        """The back direction's injected faults, for the frames that arrive from now on."""
        with self._lock:
            self._pending_faults = list(faults)

    def start(self) -> None:
        self._thread = threading.Thread(target=self._pump, name="video-pump", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self.streams_closed = True
        if self._thread is not None:
            self._thread.join(2.0)
        for loop, event in list(self._waiters):
            loop.call_soon_threadsafe(event.set)

    def outage(self, now_s: float) -> bool:
        """No frame released within :attr:`timeout_s`."""
        shown = self.latest
        return shown is None or now_s - shown.released_s > self.timeout_s

    # the pump ----------------------------------------------------------------------------

    def _apply_pending(self) -> None:
        """With the lock held."""
        cfg, self._pending_config = self._pending_config, None
        faults, self._pending_faults = self._pending_faults, None
        if cfg is not None:
            self.link.configure(*cfg)
        if faults is not None:
            self.faults.set(faults)

    def _release(self, now_s: float) -> None:
        """With the lock held: the newest frame due, if any, is shown."""
        shown = self.link.release(now_s)
        if shown is not None:
            self._show(ShownFrame(shown.payload, shown.sent_s, shown.arrived_s, now_s))

    def _pump(self) -> None:
        while not self._stop.is_set():
            self._wake.clear()
            with self._lock:
                self._release(time.monotonic())
                due = self.link.next_due_s
                self._sleep_until = math.inf if due is None else due
            if due is None:
                self._wake.wait()
            else:
                wait = due - time.monotonic()
                if wait > 0:
                    self._wake.wait(wait)

    def _push(self, data: bytes, arrived_s: float, now_s: float) -> None:
        try:
            frame = decode_video(data, self.vehicle_id)
        except WireError as e:
            self.dropped[e.reason] += 1
            return
        self.received += 1
        offset = self._clock_offset() or 0.0
        captured = frame.capture_stamp_s - offset - self._skew()
        self.link.push(frame.seq, captured, frame, now_s, arrived_s)

    def _show(self, shown: ShownFrame) -> None:
        self.latest = shown
        self._released_at.append(shown.released_s)
        for listener in list(self.listeners):
            try:
                listener(shown)
            except Exception as e:  # a failing listener must not stop the video
                log.warning("video listener failed: %s", e)
        for loop, event in list(self._waiters):
            loop.call_soon_threadsafe(event.set)

    # serving -----------------------------------------------------------------------------

    def waiter(self, loop: asyncio.AbstractEventLoop) -> asyncio.Event:
        """An event set (in ``loop``) whenever a frame is released; :meth:`forget` it after."""
        event = asyncio.Event()
        self._waiters.add((loop, event))
        return event

    def close_streams(self) -> None:
        """End every open stream (the server is shutting down: it waits for open responses,
        and an MJPEG stream would otherwise hold it for its whole graceful timeout)."""
        self.streams_closed = True
        for loop, event in list(self._waiters):
            loop.call_soon_threadsafe(event.set)

    def forget(self, loop: asyncio.AbstractEventLoop, event: asyncio.Event) -> None:
        self._waiters.discard((loop, event))

    def served_now(self, shown: ShownFrame, now_s: float) -> float:
        """Count ``shown`` as served at ``now_s``; returns its age, s."""
        self.served += 1
        self._split.append(
            (
                shown.frame.encode_s,
                shown.arrived_s - shown.encoded_s,
                shown.released_s - shown.arrived_s,
                now_s - shown.released_s,
            )
        )
        return now_s - shown.captured_s

    def fps(self, now_s: float) -> float:
        """Frames released per second over the last two seconds."""
        # tuple() copies in one step: the pump thread appends meanwhile
        times = [t for t in tuple(self._released_at) if now_s - t <= 2.0]
        if len(times) < 2:
            return 0.0
        return (len(times) - 1) / max(times[-1] - times[0], 1e-9)

    def state(self, now_s: float) -> dict[str, Any]:
        """For ``/api/state``: counters, the latest frame, fps, outage, and the served frames'
        age and split (p50, p99, s)."""
        shown = self.latest
        latest = None
        if shown is not None:
            f = shown.frame
            latest = {
                "seq": f.seq,
                "width": f.width,
                "height": f.height,
                "bytes": len(f.jpeg),
                "age_s": shown.age_s(now_s),
                "released_age_s": now_s - shown.released_s,
            }
        rows = np.array(tuple(self._split), dtype=float).reshape(-1, 4)
        # the four parts and their sum (the age) in one percentile call: the dashboard asks
        # four times a second, and each call costs tens of microseconds whatever its size
        pct = _pct(np.column_stack((rows, rows.sum(axis=1))))
        names = ("encode", "transport", "emulated", "serve")
        split = dict(zip(names, pct[:4], strict=True))
        return {
            "received": self.received,
            "released": self.link.counters.released,
            "served": self.served,
            "dropped": self.link.counters.with_decode_drops(self.dropped),
            "faulted": self.link.counters.faulted,
            "superseded": self.link.counters.superseded,
            "fps": self.fps(now_s),
            "outage": self.outage(now_s),
            "latest": latest,
            "age_s": pct[4],
            "split_s": split,
        }


def _pct(columns: np.ndarray) -> list[dict[str, float | None]]:
    """p50 and p99 of each column of ``columns`` (rows: samples); None where there are none."""
    if columns.shape[0] == 0:
        return [{"p50": None, "p99": None} for _ in range(columns.shape[1])]
    p50, p99 = np.percentile(columns, [50, 99], axis=0)
    return [
        {"p50": _finite(float(a)), "p99": _finite(float(b))} for a, b in zip(p50, p99, strict=True)
    ]


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
