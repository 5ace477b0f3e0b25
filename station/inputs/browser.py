"""Browser input: the dashboard sends Gamepad API or keyboard values over ``/ws/input``."""

from __future__ import annotations

import math
import threading

from station.inputs.base import NEUTRAL, OperatorInput

STALE_S = 0.5
"""A browser that sent nothing for this long (tab hidden, socket gone) reads as neutral."""


class BrowserInput:
    """Latest values from the dashboard; written by the WebSocket handler, read by the loop."""

    name = "browser"

    def __init__(self, stale_s: float = STALE_S) -> None:
        self.stale_s = stale_s
        self._lock = threading.Lock()
        self._value = NEUTRAL
        self._at = -math.inf
        self.received = 0
        self.rejected = 0

    def submit(self, throttle: float, steering: float, now_s: float) -> None:
        """A value from the page (validated by the caller: finite, in [-1, 1])."""
        with self._lock:
            self._value = OperatorInput(throttle, steering, connected=True)
            self._at = now_s
            self.received += 1

    def read(self, now_s: float) -> OperatorInput:
        with self._lock:
            if now_s - self._at > self.stale_s:
                warning = "no input from the browser" if self.received else None
                return OperatorInput(0.0, 0.0, connected=False, warning=warning)
            return self._value

    def feedback(self, torque: float) -> None:
        """The dashboard shows the torque from telemetry; nothing to drive here."""

    def close(self) -> None:
        with self._lock:
            self._value, self._at = NEUTRAL, -math.inf
