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
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.jit import jit

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]

JITTER_TAIL_SIGMAS = 6.0
"""Per-sample jitter is cut at this many standard deviations (probability ~2e-9) so the ring
buffer has a finite size; the cut is documented rather than silent."""


class LinkState(NamedTuple):
    """One direction's state for ``B`` cases (:class:`DelayLink` owns it; the simulator's
    compiled loop steps it with :func:`link_send` and :func:`link_receive`)."""

    payload: Array
    """``(B, capacity, width)`` samples by send step (a ring per case: each case's steps are
    contiguous, so a step touches one cache line per case, not one per case and ring row)."""
    arrivals: IntArray
    """``(B, capacity)`` newest send step arriving at each step (a ring), -1 for none."""
    latest: IntArray
    """``(B,)`` send step of the newest sample received, -1 before the first."""
    held: Array
    """``(B, width)`` its payload (zeros before the first)."""
    received: IntArray
    dropped_stale: IntArray
    delay_s: Array
    """``(B,)`` one-way delay for samples sent from now on, s."""
    min_steps: int


@jit
def link_send(
    ls: LinkState,
    step: int,
    payload: Array,
    jitter_s: Array,
    kept: NDArray[np.bool_],
    dt: float,
    lo: int,
    hi: int,
) -> None:  # pragma: no cover - compiled
    """Send one sample for each of cases ``lo .. hi-1`` at ``step``, with this step's extra
    delay ``jitter_s`` and kept mask (``(B,)``)."""
    cap = ls.arrivals.shape[1]
    row = step % cap
    for i in range(lo, hi):
        lag = int(np.rint((ls.delay_s[i] + jitter_s[i]) / dt))
        lag = min(max(lag, ls.min_steps), cap - 1)
        slot = row + lag  # (step + lag) % cap, as 0 <= lag < cap
        if slot >= cap:
            slot -= cap
        if kept[i]:
            ls.arrivals[i, slot] = max(ls.arrivals[i, slot], step)
        for k in range(payload.shape[1]):
            ls.payload[i, row, k] = payload[i, k]


@jit
def link_receive(
    ls: LinkState, step: int, new: NDArray[np.bool_], lo: int, hi: int
) -> None:  # pragma: no cover - compiled
    """Deliver what arrives at ``step`` for cases ``lo .. hi-1``; ``new`` is set where a case
    got a newer sample."""
    cap = ls.arrivals.shape[1]
    row = step % cap
    for i in range(lo, hi):
        arriving = ls.arrivals[i, row]
        ls.arrivals[i, row] = -1
        new[i] = arriving > ls.latest[i]
        if new[i]:
            src = arriving % cap
            for k in range(ls.held.shape[1]):
                ls.held[i, k] = ls.payload[i, src, k]
            ls.latest[i] = arriving
            ls.received[i] += 1
        elif arriving >= 0:
            ls.dropped_stale[i] += 1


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
        self.block = block
        self.state = LinkState(
            np.zeros((batch, self.capacity, width)),
            np.full((batch, self.capacity), -1, dtype=np.int64),
            np.full(batch, -1, dtype=np.int64),
            np.zeros((batch, width)),
            np.zeros(batch, dtype=np.int64),
            np.zeros(batch, dtype=np.int64),
            np.zeros(batch),
            self.min_steps,
        )
        self._z = np.zeros((0, batch))
        self._p = np.zeros((0, batch), dtype=bool)
        self._k = 0
        self._new = np.zeros(batch, dtype=bool)

    @property
    def latest(self) -> IntArray:
        """Sequence number (= send step) of the newest sample received, -1 before the first."""
        return self.state.latest

    @property
    def held(self) -> Array:
        """Payload of the newest sample received (zeros before the first)."""
        return self.state.held

    @property
    def received(self) -> IntArray:
        return self.state.received

    @property
    def dropped_stale(self) -> IntArray:
        return self.state.dropped_stale

    @property
    def delay_s(self) -> Array:
        return self.state.delay_s

    def set_delay(self, delay_s: ArrayLike) -> None:
        """Set the one-way delay of every case, s; takes effect for samples sent from now on."""
        d = _per_case(delay_s, self.batch, "delay_s")
        if np.any(d < 0):
            raise ValueError("require delay_s >= 0")
        if np.any(d > self.max_delay_s + 1e-12):
            raise ValueError(f"require delay_s <= max_delay_s = {self.max_delay_s}")
        self.state.delay_s[:] = d

    def draw_block(self) -> tuple[Array, NDArray[np.bool_]]:
        """The next ``block`` steps' extra delay (s) and kept mask per case, ``(block, B)``:
        each case's generator draws its normals, then its uniforms, a block at a time. A case
        with neither jitter nor loss draws nothing: its draws would be multiplied by zero and
        compared with zero (no extra delay, every sample kept)."""
        z = np.zeros((self.block, self.batch))
        p = np.ones((self.block, self.batch))
        for i, rng in enumerate(self._rngs):
            if self.jitter_s[i] == 0.0 and self.loss[i] == 0.0:
                continue
            z[:, i] = rng.standard_normal(self.block)
            p[:, i] = rng.random(self.block)
        z = np.clip(z, -JITTER_TAIL_SIGMAS, JITTER_TAIL_SIGMAS) * self.jitter_s
        return z, p >= self.loss

    def _draw(self) -> tuple[Array, NDArray[np.bool_]]:
        """This step's extra delay (s) and kept mask per case."""
        if self._k >= self._z.shape[0]:
            self._z, self._p = self.draw_block()
            self._k = 0
        z, p = self._z[self._k], self._p[self._k]
        self._k += 1
        return z, p

    def send(self, step: int, payload: ArrayLike) -> None:
        """Send one sample per case at ``step`` (steps must increase by one per call)."""
        jitter, kept = self._draw()
        data = np.broadcast_to(np.asarray(payload, dtype=np.float64), (self.batch, self.width))
        link_send(
            self.state, step, np.ascontiguousarray(data), jitter, kept, self.dt, 0, self.batch
        )

    def receive(self, step: int) -> NDArray[np.bool_]:
        """Deliver what arrives at ``step``; returns the mask of cases that got a newer sample."""
        link_receive(self.state, step, self._new, 0, self.batch)
        return self._new.copy()

    def age_s(self, step: int) -> Array:
        """Measured one-way delay of the held sample: receive step minus its stamp, s (NaN before
        the first sample)."""
        age = (step - self.latest) * self.dt
        return np.where(self.latest >= 0, age, np.nan)
