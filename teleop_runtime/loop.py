"""A fixed-rate loop on ``time.monotonic`` with absolute deadlines, in its own thread.

Tick ``k`` is due at ``t0 + k·period``: deadlines are computed from the start, never from the
previous wake-up, so sleep overshoot does not accumulate (no drift). A tick that runs so late
that the next deadline has passed skips the missed deadlines (counted in ``overruns``) instead
of bursting to catch up: a control loop wants the present, not a replay.

:meth:`FixedRateLoop.shift` moves the whole schedule (a phase lock onto an outside stream,
``teleop_core.phaselock``); the period is unchanged.

With ``priority > 0`` the loop's thread asks for ``SCHED_FIFO`` at that priority when it starts
(:mod:`teleop_runtime.realtime`); ``policy`` then says what it got. With ``switch_intervals =
(sleeping_s, ticking_s)`` the loop sets the process's GIL switch interval to ``sleeping_s`` when
it starts, to ``ticking_s`` for each step and back to ``sleeping_s`` after it (see
:mod:`teleop_runtime.realtime`): one such loop per process. :func:`control_loop` builds the
loop a process's settings describe.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from teleop_runtime.realtime import (
    check_priority,
    check_switch_interval,
    current_thread_policy,
    make_current_thread_realtime,
)

if TYPE_CHECKING:
    from teleop_runtime.settings import ZenohSettings

log = logging.getLogger(__name__)


STOP_POLL_S = 0.05
"""Longest sleep between two looks at the stop request, s (loops slower than 20 Hz sleep in
slices)."""


class FixedRateLoop:
    """Call ``step(now)`` every ``period_s`` seconds in a thread.

    ``now`` is the clock read after waking (not the deadline), so the step measures real time.
    If ``step`` raises, the loop stops and ``on_error(exc)`` is called from the loop's thread.
    """

    def __init__(
        self,
        period_s: float,
        step: Callable[[float], None],
        on_error: Callable[[BaseException], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
        name: str = "control-loop",
        priority: int = 0,
        switch_intervals: tuple[float, float] | None = None,
    ) -> None:
        if not math.isfinite(period_s) or period_s <= 0:
            raise ValueError("require period_s > 0")
        check_priority(priority)
        self.priority = priority
        if switch_intervals is not None:
            for v in switch_intervals:
                check_switch_interval(v)
        self.switch_intervals = switch_intervals
        self.policy = "not started"
        """The loop thread's scheduling policy once it runs, e.g. ``SCHED_FIFO/20``."""
        self.period_s = period_s
        self._step = step
        self._on_error = on_error
        self._clock = clock
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.ticks = 0
        self.overruns = 0
        self.shifted_s = 0.0
        """Sum of the shifts asked for by :meth:`shift`, s."""
        self._t0 = 0.0
        self.error: BaseException | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 1.0) -> bool:
        """Ask the loop to stop after the current tick; returns whether it has."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def shift(self, delta_s: float) -> None:
        """Move every later deadline by ``delta_s`` (negative: earlier). Call it from the step
        (the loop's thread); a shift by more than half a period at once is refused."""
        if not abs(delta_s) < 0.5 * self.period_s:
            raise ValueError("require |delta_s| < period_s / 2")
        self._t0 += delta_s
        self.shifted_s += delta_s

    def _sleep(self, wait_s: float) -> bool:
        """Sleep ``wait_s``, in slices of at most :data:`STOP_POLL_S`; True if asked to stop.

        ``time.sleep`` is one ``clock_nanosleep``, where ``Event.wait(timeout)`` takes and
        releases Python-level locks around its wait on every tick (docs/performance.md); a stop
        waits at most one slice.
        """
        while wait_s > 0:
            time.sleep(min(wait_s, STOP_POLL_S))
            if self._stop.is_set():
                return True
            wait_s -= STOP_POLL_S
        return False

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        make_current_thread_realtime(self.priority)
        self.policy = current_thread_policy()
        if self.switch_intervals is not None:
            sys.setswitchinterval(self.switch_intervals[0])
        self._t0 = self._clock()
        k = 0
        while not self._stop.is_set():
            wait = self._t0 + k * self.period_s - self._clock()
            if wait > 0 and self._sleep(wait):
                break
            try:
                if self.switch_intervals is None:
                    self._step(self._clock())
                else:
                    sys.setswitchinterval(self.switch_intervals[1])
                    try:
                        self._step(self._clock())
                    finally:
                        sys.setswitchinterval(self.switch_intervals[0])
            except BaseException as e:
                self.error = e
                log.exception("%s stopped by an error", self._thread.name)
                if self._on_error is not None:
                    self._on_error(e)
                return
            self.ticks += 1
            k += 1
            behind = math.floor((self._clock() - self._t0) / self.period_s) - k
            if behind > 0:
                self.overruns += behind
                k += behind


def control_loop(
    settings: ZenohSettings,
    period_s: float,
    step: Callable[[float], None],
    on_error: Callable[[BaseException], None],
    name: str,
) -> FixedRateLoop:
    """A process's control loop, scheduled as its settings say (``loop_priority``,
    ``switch_interval_s`` while it sleeps, ``tick_switch_interval_s`` while it ticks)."""
    return FixedRateLoop(
        period_s,
        step,
        on_error=on_error,
        name=name,
        priority=settings.loop_priority,
        switch_intervals=(settings.switch_interval_s, settings.tick_switch_interval_s),
    )
