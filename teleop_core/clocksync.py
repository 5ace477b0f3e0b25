"""Clock offset between two monotonic clocks from round trips (NTP's on-wire estimate).

A local process sends a request at ``t_send`` (local clock), the remote answers with its clock
``t_remote``, and the answer arrives at ``t_recv`` (local clock). With forward and back latencies
``a, c >= 0`` and true offset ``θ = remote - local``,

    t_remote = t_send + a + θ,   t_recv = t_send + a + c,

so ``offset = t_remote - (t_send + t_recv)/2 = θ + (a - c)/2`` and ``round_trip = a + c``: the
error is at most half the round trip, and zero when the path is symmetric (Mills, RFC 5905, §8).
Queueing only ever lengthens a round trip, so the samples with the shortest round trips are the
most trustworthy: :class:`ClockSync` keeps a sliding window and reports the median offset of its
``best`` shortest-round-trip samples (the minimum filter of NTP's clock filter, made robust).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class ClockSample:
    """One round trip: local send and receive times, and the remote clock in between, s."""

    t_send: float
    t_remote: float
    t_recv: float

    def __post_init__(self) -> None:
        for name in ("t_send", "t_remote", "t_recv"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"require finite {name}")
        if self.t_recv < self.t_send:
            raise ValueError("require t_recv >= t_send")

    @property
    def offset_s(self) -> float:
        """Remote minus local clock, s (exact for a symmetric path)."""
        return self.t_remote - 0.5 * (self.t_send + self.t_recv)

    @property
    def round_trip_s(self) -> float:
        return self.t_recv - self.t_send


@dataclass(frozen=True)
class ClockEstimate:
    """``offset_s`` = remote - local clock, s; ``round_trip_s`` the shortest round trip in the
    window, s (``offset_s`` is within half of the round trips it was taken from); ``samples`` in
    the window."""

    offset_s: float
    round_trip_s: float
    samples: int
    spread_s: float = 0.0
    """Longest round trip among the samples the offset was taken from, s."""

    def to_remote(self, t_local: float) -> float:
        return t_local + self.offset_s

    def to_local(self, t_remote: float) -> float:
        return t_remote - self.offset_s


class ClockSync:
    """Sliding-window offset estimator: median offset of the ``best`` shortest round trips among
    the last ``window`` samples; with ``step_tolerance_s``, restarted by a clock step (see
    :meth:`add`)."""

    def __init__(
        self, window: int = 64, best: int = 5, step_tolerance_s: float | None = None
    ) -> None:
        if window < 1 or not 1 <= best <= window:
            raise ValueError("require window >= 1 and 1 <= best <= window")
        if step_tolerance_s is not None and not step_tolerance_s >= 0:
            raise ValueError("require step_tolerance_s >= 0")
        self.window, self.best = window, best
        self.step_tolerance_s = step_tolerance_s
        self.steps = 0
        """Clock steps detected (the window restarted)."""
        self._samples: deque[ClockSample] = deque(maxlen=window)
        self._estimate: ClockEstimate | None = None
        """:meth:`estimate` of the current samples, kept until they change (the operator loop
        asks every tick, samples come once per time-sync round trip)."""

    def reset(self) -> None:
        self._samples.clear()
        self._estimate = None

    def add(self, t_send: float, t_remote: float, t_recv: float) -> ClockSample:
        """Record one round trip (ValueError if not finite or ``t_recv < t_send``).

        With ``step_tolerance_s`` set, a sample that contradicts the estimate (the intervals
        ``offset ± round_trip/2`` of the sample and of the estimate's samples do not overlap,
        beyond ``step_tolerance_s`` for drift) means a clock stepped: the window restarts from
        it, so a step is followed within one round trip instead of after a window of stale
        samples.
        """
        s = ClockSample(t_send, t_remote, t_recv)
        tol = self.step_tolerance_s
        est = None if tol is None else self.estimate()
        if (
            est is not None
            and tol is not None
            and abs(s.offset_s - est.offset_s) > (0.5 * (s.round_trip_s + est.spread_s) + tol)
        ):
            self._samples.clear()
            self.steps += 1
        self._samples.append(s)
        self._estimate = None
        return s

    def estimate(self) -> ClockEstimate | None:
        """The current estimate, or ``None`` before the first sample."""
        if not self._samples:
            return None
        if self._estimate is not None:
            return self._estimate
        ranked = sorted(self._samples, key=lambda s: s.round_trip_s)[: self.best]
        offsets = sorted(s.offset_s for s in ranked)
        k = len(offsets)
        mid = offsets[k // 2] if k % 2 else 0.5 * (offsets[k // 2 - 1] + offsets[k // 2])
        self._estimate = ClockEstimate(
            mid, ranked[0].round_trip_s, len(self._samples), ranked[-1].round_trip_s
        )
        return self._estimate
