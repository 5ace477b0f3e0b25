"""Real-time link emulator: one direction of the channel, on the receiver's clock.

The live counterpart of :class:`teleop_core.link.DelayLink`. A receiver pushes each sample it gets
with the sender's stamp already mapped to the receiver's clock (``sent_s = stamp + offset``), and
asks on each tick for the newest sample that is due. Sample ``i`` is due at

    sent_s + max(0, delay_s + jitter_s · z_i),   z_i ~ N(0, 1) cut at ±6,

unless it is lost (probability ``loss``). Because the due time counts from the *sender's* stamp,
the transport's own latency is part of the emulated delay rather than added to it: the total
one-way delay is the configured one whenever the transport is faster. With ``delay_s == 0`` and
``jitter_s == 0`` a sample is due at once, whatever the stamps say.

Receiver semantics are the bench's: newest by sequence number. A sample older than the newest
released one is *stale*, one whose sequence number was already seen is a *duplicate*; both are
dropped and counted; a sample that falls due together with a newer one (two in one receiver tick)
is *superseded*, and one that falls due after a newer one was released (overtaken in flight by
jitter) is *stale*. Time and randomness are passed in (a ``numpy.random.Generator``), so runs
replay exactly.

An optional :class:`teleop_core.faults.FaultModel` (``faults``) is consulted for every sample
that reaches the emulator: it may drop it (counted ``faulted``), duplicate it (the copy is pushed
right after and counted as a duplicate like any other), or add an extra delay to its due time
(outside the slew ramp, so a delay step really steps).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Generic, NamedTuple, TypeVar

import numpy as np

from teleop_core.faults import FaultModel
from teleop_core.link import JITTER_TAIL_SIGMAS

T = TypeVar("T")

DRAW_BLOCK = 256
"""Samples' random draws made at once (:meth:`LiveLink._draw`)."""


class Released(NamedTuple, Generic[T]):
    """A sample the emulator released: its sequence number, sender stamp on the receiver's clock
    (s), payload, the time it fell due (s, receiver clock; ``-inf`` for "at once") and the time
    it reached the receiver (s, receiver clock). A named tuple: both loops make one a tick, and
    it builds in half the time of a frozen dataclass."""

    seq: int
    sent_s: float
    payload: T
    due_s: float
    arrived_s: float


@dataclass
class LinkCounters:
    pushed: int = 0
    released: int = 0
    lost: int = 0
    stale: int = 0
    duplicate: int = 0
    superseded: int = 0
    """Fell due together with a newer sample (several due in one tick): not an error."""
    overflow: int = 0
    faulted: int = 0
    """Dropped by an injected fault (outage, burst loss)."""

    def with_decode_drops(self, decode_drops: dict[str, int]) -> dict[str, int]:
        """A receiver's drop counts (``wire.DROP_REASONS``): what it refused to decode plus what
        this link dropped as stale, duplicate or lost."""
        d = dict(decode_drops)
        d["stale"] += self.stale
        d["duplicate"] += self.duplicate
        d["lost"] += self.lost
        return d


class LiveLink(Generic[T]):
    """Emulated delay, jitter and loss for samples arriving in real time.

    A change of ``delay_s`` is applied as a ramp: each sample's delay moves toward the new value
    by at most ``slew`` seconds per second of sender time. A step would otherwise open a gap as
    long as the step (nothing is due while the first sample with the longer delay is in flight),
    which trips the vehicle's watchdog and jerks the car; with ``slew < 1`` samples keep falling
    due, only further apart (by ``1 + slew``), and the measured delay follows the ramp.

    Args:
        rng: draws jitter and loss.
        delay_s, jitter_s, loss: initial configuration (see :meth:`configure`).
        capacity: most samples in flight; beyond it the earliest-due one is dropped (``overflow``).
        slew: largest rate of change of the emulated delay, s/s (``inf``: steps; default
            :attr:`DEFAULT_SLEW`).
    """

    DEFAULT_SLEW = 0.5

    def __init__(
        self,
        rng: np.random.Generator,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        loss: float = 0.0,
        capacity: int = 8192,
        slew: float | None = None,
    ) -> None:
        if capacity < 1:
            raise ValueError("require capacity >= 1")
        slew = self.DEFAULT_SLEW if slew is None else slew
        if not slew > 0:
            raise ValueError("require slew > 0")
        self.slew = slew
        self.effective_delay_s: float | None = None
        """Delay given to the latest pushed sample, s (ramps toward ``delay_s``)."""
        self._last_sent_s: float | None = None
        self._rng = rng
        self._z: list[float] = []
        self._u: list[float] = []
        self._k = 0
        self.capacity = capacity
        self.delay_s = self.jitter_s = self.loss = 0.0
        self.configure(delay_s, jitter_s, loss)
        self.counters = LinkCounters()
        self._heap: list[tuple[float, int, float, float, T]] = []
        self._pending: set[int] = set()
        self.latest_seq: int | None = None
        """Sequence number of the newest released sample (None before the first)."""
        self.faults: FaultModel | None = None
        """Injected faults, if any (module docstring)."""

    def configure(self, delay_s: float, jitter_s: float = 0.0, loss: float = 0.0) -> None:
        """Set the emulation for samples pushed from now on (those in flight keep their time)."""
        for name, v in (("delay_s", delay_s), ("jitter_s", jitter_s), ("loss", loss)):
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"require {name} >= 0 and finite, got {v!r}")
        if loss >= 1:
            raise ValueError("require loss < 1")
        self.delay_s, self.jitter_s, self.loss = float(delay_s), float(jitter_s), float(loss)

    def reset(self) -> None:
        """Forget everything in flight and the newest sequence number (a new sender session)."""
        self._heap.clear()
        self._pending.clear()
        self.latest_seq = None
        self.effective_delay_s = None
        self._last_sent_s = None

    def _draw(self) -> tuple[float, float]:
        """The next sample's standard normal (jitter) and uniform (loss) draw. Every pushed
        sample draws both, whatever the configuration, so a change of jitter or loss does not
        shift the stream; they come ``DRAW_BLOCK`` at a time (normals, then uniforms), as the
        bench's link draws them, since one draw through numpy's generator costs about as much
        as a block of them."""
        k = self._k
        if k >= len(self._z):
            self._z = self._rng.standard_normal(DRAW_BLOCK).tolist()
            self._u = self._rng.random(DRAW_BLOCK).tolist()
            k = 0
        self._k = k + 1
        return self._z[k], self._u[k]

    def _ramped_delay(self, sent_s: float) -> float:
        d = self.effective_delay_s
        if d is None or self._last_sent_s is None or math.isinf(self.slew):
            d = self.delay_s
        else:
            step = self.slew * max(sent_s - self._last_sent_s, 0.0)
            d = min(max(self.delay_s, d - step), d + step)
        self.effective_delay_s = d
        self._last_sent_s = sent_s
        return d

    @property
    def in_flight(self) -> int:
        return len(self._heap)

    @property
    def next_due_s(self) -> float | None:
        """When the earliest sample in flight falls due (receiver clock, s; ``-inf``: at once),
        None when nothing is in flight: a receiver that is not a fixed-rate loop sleeps until
        then."""
        return self._heap[0][0] if self._heap else None

    def push(
        self, seq: int, sent_s: float, payload: T, now_s: float, arrived_s: float | None = None
    ) -> bool:
        """Take a sample at ``now_s`` (the injected faults' time) that reached the receiver at
        ``arrived_s`` (default ``now_s``); returns whether it is now in flight (not dropped)."""
        arrived = now_s if arrived_s is None else arrived_s
        if self.faults is None or not self.faults.faults:
            return self._push(seq, sent_s, arrived, payload, 0.0)
        copies = self.faults.apply(now_s)
        if not copies:
            self.counters.pushed += 1
            self.counters.faulted += 1
            return False
        ok = False
        for extra in copies:
            ok = self._push(seq, sent_s, arrived, payload, extra) or ok
        return ok

    def _push(self, seq: int, sent_s: float, arrived_s: float, payload: T, extra_s: float) -> bool:
        c = self.counters
        c.pushed += 1
        if seq in self._pending or seq == self.latest_seq:
            c.duplicate += 1
            return False
        if self.latest_seq is not None and seq < self.latest_seq:
            c.stale += 1
            return False
        z, u = self._draw()
        lost = u < self.loss
        if lost:
            c.lost += 1
            return False
        delay = self._ramped_delay(sent_s)
        if delay == 0.0 and self.jitter_s == 0.0 and extra_s == 0.0:
            due = -math.inf
        else:
            z = min(max(z, -JITTER_TAIL_SIGMAS), JITTER_TAIL_SIGMAS)
            due = sent_s + max(0.0, delay + self.jitter_s * z) + extra_s
        if len(self._heap) >= self.capacity:
            _, dropped, _, _, _ = heapq.heappop(self._heap)
            self._pending.discard(dropped)
            c.overflow += 1
        heapq.heappush(self._heap, (due, seq, sent_s, arrived_s, payload))
        self._pending.add(seq)
        return True

    def release(self, now_s: float, lead_s: float = 0.0) -> Released[T] | None:
        """The newest (by sequence) sample due by ``now_s + lead_s``, if newer than the last one
        released; ``None`` otherwise. ``lead_s`` lets a loop of period ``T`` pass ``T/2`` to
        release each sample on the tick *nearest* its due time rather than the next one."""
        if lead_s < 0:
            raise ValueError("require lead_s >= 0")
        best: tuple[float, int, float, float, T] | None = None
        limit = now_s + lead_s
        while self._heap and self._heap[0][0] <= limit:
            item = heapq.heappop(self._heap)
            self._pending.discard(item[1])
            if best is None or item[1] > best[1]:
                if best is not None:
                    self.counters.superseded += 1
                best = item
            else:
                self.counters.superseded += 1
        if best is None:
            return None
        if self.latest_seq is not None and best[1] <= self.latest_seq:
            self.counters.stale += 1
            return None
        self.latest_seq = best[1]
        self.counters.released += 1
        due_s, seq, sent_s, arrived_s, payload = best
        return Released(seq, sent_s, payload, due_s, arrived_s)
