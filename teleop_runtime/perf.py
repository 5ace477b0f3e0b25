"""Always-on timing samples for the live benchmark (``teleop-bench live``, docs/performance.md).

Each process keeps a few :class:`SampleRing` s, filled from its hot paths in O(1) with no
allocation, and hands out the samples gathered since the previous read: the station through
``GET /api/perf``, the vehicle through its ``perf`` queryable. Nothing reads them in normal
operation; a ring that nobody drains simply overwrites its oldest samples.
"""

from __future__ import annotations

import json
import math
import threading
import time
from array import array
from typing import Any

PERF_SCHEMA = 1


class SampleRing:
    """Fixed-capacity ring of float samples, written by one thread and drained by another.

    The writer stores the value, then advances the count; :meth:`drain` reads the count first,
    so it only ever copies complete samples. Samples overwritten before a drain are counted in
    ``lost``.
    """

    def __init__(self, capacity: int = 1 << 16) -> None:
        if capacity < 1:
            raise ValueError("require capacity >= 1")
        self.capacity = capacity
        self._buf = array("d", bytes(8 * capacity))
        self._count = 0
        self._read = 0
        self.lost = 0

    def add(self, value: float) -> None:
        self._buf[self._count % self.capacity] = value
        self._count += 1

    def drain(self) -> list[float]:
        """The samples added since the previous drain, oldest first."""
        end = self._count
        start = max(self._read, end - self.capacity)
        self.lost += start - self._read
        self._read = end
        n = self.capacity
        return [self._buf[i % n] for i in range(start, end)]


class LoopTimer:
    """Period deviation ``|t_k - t_{k-1} - period|`` and busy time of a fixed-rate loop's ticks."""

    def __init__(self, period_s: float, capacity: int = 1 << 16) -> None:
        self.period_s = period_s
        self.jitter_s = SampleRing(capacity)
        self.busy_s = SampleRing(capacity)
        self._last = math.nan
        self.thread_id: int | None = None
        """The loop thread's native id, from its first tick (the bench reads its CPU time)."""

    def tick(self, start_s: float, end_s: float) -> None:
        if self._last == self._last:  # not NaN: a previous tick exists
            self.jitter_s.add(abs(start_s - self._last - self.period_s))
        else:
            self.thread_id = threading.get_native_id()
        self._last = start_s
        self.busy_s.add(end_s - start_s)


class PerfProbe:
    """The timing samples of one process (all times on ``time.monotonic``, s):

    ``loop_jitter_s`` / ``loop_busy_s``: the control loop (:class:`LoopTimer`);
    ``handoff_s``: tick start (the sample's stamp) -> its bytes handed to zenoh;
    ``arrival_s``: the peer's stamp -> the bytes reached this process (zenoh callback);
    ``release_s``: the peer's stamp -> the control law acts on the sample (after the link
    emulator: the one-way delay as the operator feels it);
    ``fit_busy_s``: the busy time of the ticks in which the law made a minimum-jerk fit (the
    vehicle's; each of them is also in ``loop_busy_s``).

    The peer's stamps are its own monotonic clock: the ages are meaningful when both processes
    share a clock (one machine, as in the benchmark).
    """

    def __init__(self, period_s: float, capacity: int = 1 << 16) -> None:
        self.loop = LoopTimer(period_s, capacity)
        self.handoff_s = SampleRing(capacity)
        self.arrival_s = SampleRing(capacity)
        self.release_s = SampleRing(capacity)
        self.fit_busy_s = SampleRing(capacity)
        self.tick_start_s = math.nan
        """Start of the tick in progress (set by the loop's owner)."""

    def handed_off(self) -> None:
        """Call right before handing the tick's sample to zenoh."""
        self.handoff_s.add(time.monotonic() - self.tick_start_s)

    def drain(self, **extra: Any) -> dict[str, Any]:
        rings = {
            "loop_jitter_s": self.loop.jitter_s,
            "loop_busy_s": self.loop.busy_s,
            "handoff_s": self.handoff_s,
            "arrival_s": self.arrival_s,
            "release_s": self.release_s,
            "fit_busy_s": self.fit_busy_s,
        }
        out: dict[str, Any] = {"schema": PERF_SCHEMA, "t_s": time.monotonic()}
        out.update({k: r.drain() for k, r in rings.items()})
        out["lost"] = sum(r.lost for r in rings.values())
        out["loop_thread_id"] = self.loop.thread_id
        out.update(extra)
        return out

    def drain_json(self, **extra: Any) -> bytes:
        return json.dumps(self.drain(**extra)).encode()
