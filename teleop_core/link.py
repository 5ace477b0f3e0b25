"""Link model: one direction of the delayed channel, stepped at a fixed period, for a batch.

Each sample sent at step ``k`` arrives at step ``k + max(min_steps, round((delay + jitter·z)/dt))``
where ``z ~ N(0, 1)`` per sample, unless it is lost (probability ``loss``). Jittered samples may
overtake each other; the receiver keeps the **newest by sequence number** and drops older arrivals,
so it holds its last sample through gaps. The delay can change while running (``set_delay``).

Randomness comes from one ``numpy.random.Generator`` per batch element, drawn in blocks, so a case
replays bit for bit whatever else shares its batch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

JITTER_TAIL_SIGMAS = 6.0
"""Per-sample jitter is cut at this many standard deviations (probability ~2e-9) so the ring
buffer has a finite size; the cut is documented rather than silent."""


def _per_case(value: ArrayLike, batch: int, name: str) -> Array:
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (batch,)).copy()
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"require finite {name}")
    return arr


class DelayLink:
    """One direction of the channel for ``batch`` cases, carrying ``width`` floats per sample.

    Args:
        batch: number of cases stepping together.
        width: payload length per sample.
        dt: step period, s.
        max_delay_s: largest one-way delay that may be set, s (sizes the ring buffer).
        rngs: one generator per case for jitter and loss.
        jitter_s: per-case standard deviation of the extra per-sample delay, s.
        loss: per-case probability that a sample is dropped.
        min_steps: least number of steps a sample takes (1 for a direction that is read before it
            is written within a tick: causality, not emulated delay).
    """

    def __init__(
        self,
        batch: int,
        width: int,
        dt: float,
        max_delay_s: float,
        rngs: Sequence[np.random.Generator],
        jitter_s: ArrayLike = 0.0,
        loss: ArrayLike = 0.0,
        min_steps: int = 0,
        block: int = 1024,
    ) -> None:
        if dt <= 0:
            raise ValueError("require dt > 0")
        if max_delay_s < 0:
            raise ValueError("require max_delay_s >= 0")
        if len(rngs) != batch:
            raise ValueError("require one generator per case")
        self.batch, self.width, self.dt = batch, width, dt
        self.jitter_s = _per_case(jitter_s, batch, "jitter_s")
        self.loss = _per_case(loss, batch, "loss")
        if np.any(self.jitter_s < 0):
            raise ValueError("require jitter_s >= 0")
        if np.any((self.loss < 0) | (self.loss >= 1)):
            raise ValueError("require 0 <= loss < 1")
        self.min_steps = int(min_steps)
        self.max_delay_s = float(max_delay_s)
        spread = max_delay_s + JITTER_TAIL_SIGMAS * float(self.jitter_s.max(initial=0.0))
        self.capacity = int(np.ceil(spread / dt)) + self.min_steps + 2
        self._rngs = list(rngs)
        self._block = block
        self._cols = np.arange(batch)
        self._payload = np.zeros((self.capacity, batch, width))
        self._arrivals = np.full((self.capacity, batch), -1, dtype=np.int64)
        self.delay_s = np.zeros(batch)
        self.latest = np.full(batch, -1, dtype=np.int64)
        """Sequence number (= send step) of the newest sample received, -1 before the first."""
        self.held = np.zeros((batch, width))
        """Payload of the newest sample received (zeros before the first)."""
        self.received = np.zeros(batch, dtype=np.int64)
        self.dropped_stale = np.zeros(batch, dtype=np.int64)
        self._z = np.zeros((0, batch))
        self._p = np.zeros((0, batch), dtype=bool)
        self._k = 0

    def set_delay(self, delay_s: ArrayLike) -> None:
        """Set the one-way delay of every case, s; takes effect for samples sent from now on."""
        d = _per_case(delay_s, self.batch, "delay_s")
        if np.any(d < 0):
            raise ValueError("require delay_s >= 0")
        if np.any(d > self.max_delay_s + 1e-12):
            raise ValueError(f"require delay_s <= max_delay_s = {self.max_delay_s}")
        self.delay_s = d

    def _draw(self) -> tuple[Array, NDArray[np.bool_]]:
        """This step's extra delay (s) and kept mask per case, drawn a block at a time."""
        if self._k >= self._z.shape[0]:
            z = np.empty((self._block, self.batch))
            p = np.empty((self._block, self.batch))
            for i, rng in enumerate(self._rngs):
                z[:, i] = rng.standard_normal(self._block)
                p[:, i] = rng.random(self._block)
            z = np.clip(z, -JITTER_TAIL_SIGMAS, JITTER_TAIL_SIGMAS) * self.jitter_s
            self._z, self._p, self._k = z, p >= self.loss, 0
        z, p = self._z[self._k], self._p[self._k]
        self._k += 1
        return z, p

    def send(self, step: int, payload: ArrayLike) -> None:
        """Send one sample per case at ``step`` (steps must increase by one per call)."""
        jitter, kept = self._draw()
        lag = np.rint((self.delay_s + jitter) / self.dt).astype(np.int64)
        lag = np.minimum(np.maximum(lag, self.min_steps), self.capacity - 1)
        slot = (step + lag) % self.capacity
        current = self._arrivals[slot, self._cols]
        self._arrivals[slot, self._cols] = np.where(kept, np.maximum(current, step), current)
        self._payload[step % self.capacity] = payload

    def receive(self, step: int) -> NDArray[np.bool_]:
        """Deliver what arrives at ``step``; returns the mask of cases that got a newer sample."""
        row = step % self.capacity
        arriving = self._arrivals[row].copy()
        self._arrivals[row] = -1
        newer: NDArray[np.bool_] = arriving > self.latest
        self.dropped_stale += (arriving >= 0) & ~newer
        if np.any(newer):
            idx = np.flatnonzero(newer)
            self.held[idx] = self._payload[arriving[idx] % self.capacity, idx]
            self.latest[idx] = arriving[idx]
            self.received += newer
        return newer

    def age_s(self, step: int) -> Array:
        """Measured one-way delay of the held sample: receive step minus its stamp, s (NaN before
        the first sample)."""
        age = (step - self.latest) * self.dt
        return np.where(self.latest >= 0, age, np.nan)
