"""Exactly one input source is active; switching goes through neutral."""

from __future__ import annotations

import threading

from station.inputs.base import InputSource, OperatorInput

NEUTRAL_BAND = 0.05
"""A new source is listened to once its command has come within this of neutral."""


class NoInput:
    """The ``none`` source: always neutral."""

    name = "none"

    def read(self, now_s: float) -> OperatorInput:
        return OperatorInput(0.0, 0.0, connected=True)

    def feedback(self, torque: float) -> None:
        """Nothing to drive."""

    def close(self) -> None:
        """Nothing to release."""


class InputManager:
    """Holds the active source. After :meth:`switch` or :meth:`require_neutral`, the output stays
    neutral until the source itself reads neutral once (so a pressed pedal on the new device, or
    held while arming, does not lurch the car), except for scripted runs, which are switched in
    only once the armed car stands still and start from their own first sample by design."""

    def __init__(self, source: InputSource | None = None) -> None:
        self._lock = threading.Lock()
        self._source: InputSource = source or NoInput()
        self._waiting_neutral = False
        self.last = OperatorInput(0.0, 0.0, connected=False)

    @property
    def source(self) -> InputSource:
        with self._lock:
            return self._source

    def switch(self, source: InputSource, wait_for_neutral: bool = True) -> InputSource:
        """Make ``source`` active; returns the previous one (the caller closes it if it wants)."""
        with self._lock:
            old, self._source = self._source, source
            self._waiting_neutral = wait_for_neutral
        return old

    @property
    def waiting_neutral(self) -> bool:
        """The output is held neutral until the source reads neutral once."""
        with self._lock:
            return self._waiting_neutral

    def require_neutral(self) -> None:
        """Hold the output neutral until the active source reads neutral once (after an arm:
        a pedal held down or a wheel turned while arming does not move the car)."""
        with self._lock:
            self._waiting_neutral = True

    def read(self, now_s: float) -> OperatorInput:
        with self._lock:
            source, waiting = self._source, self._waiting_neutral
        value = source.read(now_s)
        if waiting:
            if abs(value.throttle) <= NEUTRAL_BAND and abs(value.steering) <= NEUTRAL_BAND:
                with self._lock:
                    self._waiting_neutral = False
            else:
                value = OperatorInput(
                    0.0, 0.0, value.connected, "waiting for neutral (after arming or switching)"
                )
        self.last = value
        return value

    def feedback(self, torque: float) -> None:
        self.source.feedback(torque)

    def close(self) -> None:
        self.source.close()
