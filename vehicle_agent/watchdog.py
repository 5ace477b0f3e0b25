"""Watchdog and safety latch (pure: time is passed in, vehicle clock, seconds).

States: *disarmed* (initial), *armed*, and two latches, ``estop`` and ``watchdog_tripped``.
The vehicle drives only while armed; otherwise the agent brakes to zero at ``decel`` and centres
the steering.

* The watchdog is fed by the commands the link emulator releases that are *fresh*: their age
  by the stamp mapped to the vehicle clock is within the delay the emulator gave them (the
  configured delay, its ramp after a change, the jitter draw, injected delay) plus
  ``watchdog_s``. Commands that queued up while this process or its host stalled are
  acted on but do not feed it. While armed, ``watchdog_s`` without a fresh command trips it,
  and so does a gap of more than ``watchdog_s`` between two ticks (the loop itself stalled):
  latch ``watchdog_tripped``, disarm.
* ``ESTOP`` in any valid command latches ``estop`` and disarms, as soon as it is received.
* A command without ``ARM`` disarms (no latch).
* Only an ``ARM_PULSE`` (with ``ARM`` and without ``ESTOP``) arms, and it clears the latches only
  if it was *sent* after the latest latch (its stamp on the vehicle clock is later): a pulse
  delayed in the network, or a station or link that comes back, never resumes driving by itself.
"""

from __future__ import annotations

import math


class Watchdog:
    """Trips when ``timeout_s`` passes without :meth:`feed`."""

    def __init__(self, timeout_s: float) -> None:
        if not math.isfinite(timeout_s) or timeout_s <= 0:
            raise ValueError("require timeout_s > 0")
        self.timeout_s = timeout_s
        self.last_feed_s = -math.inf
        self.stale = 0
        """Commands too old to feed the watchdog."""

    def feed(self, now_s: float, age_s: float = 0.0, expected_delay_s: float = 0.0) -> bool:
        """A command ``age_s`` old (now minus its mapped stamp) feeds the watchdog only if
        ``age_s <= expected_delay_s + timeout_s``; returns whether it did."""
        if not age_s <= expected_delay_s + self.timeout_s:  # NaN counts as stale
            self.stale += 1
            return False
        self.last_feed_s = now_s
        return True

    def ok(self, now_s: float) -> bool:
        """Fed within ``timeout_s`` of ``now_s``."""
        return now_s - self.last_feed_s <= self.timeout_s


class SafetyLatch:
    """Arm state with the e-stop and watchdog latches (see the module docstring)."""

    def __init__(self, watchdog: Watchdog) -> None:
        self.watchdog = watchdog
        self.armed = False
        self.estop = False
        self.watchdog_tripped = False
        self.latched_at_s = -math.inf
        """Vehicle-clock time of the latest latch; a pulse must be sent after it."""

    @property
    def latched(self) -> bool:
        return self.estop or self.watchdog_tripped

    def emergency_stop(self, now_s: float) -> None:
        self.estop = True
        self.armed = False
        self.latched_at_s = max(self.latched_at_s, now_s)

    def command(self, arm: bool, estop: bool, arm_pulse: bool, sent_s: float, now_s: float) -> None:
        """A released command's flags; ``sent_s`` is its stamp on the vehicle clock."""
        if estop:
            self.emergency_stop(now_s)
            return
        if not arm:
            self.armed = False
            return
        if arm_pulse and sent_s > self.latched_at_s:
            self.estop = False
            self.watchdog_tripped = False
            self.armed = True

    def trip(self, now_s: float) -> None:
        """Latch the watchdog now (its owner lost while armed), as a starved watchdog does."""
        self.watchdog_tripped = True
        self.armed = False
        self.latched_at_s = max(self.latched_at_s, now_s)

    def check(self, now_s: float, gap_s: float = 0.0) -> None:
        """Trip the watchdog if armed and starved, or if the loop was away (``gap_s``, the time
        since the previous tick) for longer than its timeout."""
        if self.armed and (not self.watchdog.ok(now_s) or gap_s > self.watchdog.timeout_s):
            self.watchdog_tripped = True
            self.armed = False
            self.latched_at_s = max(self.latched_at_s, now_s)
