"""The contract every operator input source meets (G29 wheel, browser, keyboard, file replay)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class OperatorInput:
    """What the operator commands at one tick, dimensionless."""

    throttle: float
    """Combined longitudinal command in [-1, 1]: throttle pedal (0..1) plus brake pedal (-1..0)."""
    steering: float
    """Steering in [-1, 1], positive = left (counter-clockwise), matching a positive yaw rate."""
    connected: bool
    """False when the device is absent or was unplugged; the command is then neutral."""
    warning: str | None = None
    """Why the source is degraded (disconnected, no force feedback), for the station's state."""


NEUTRAL = OperatorInput(0.0, 0.0, connected=False)
"""No command: what a source reports when it has nothing to read."""


class InputSource(Protocol):
    """An input source is polled once per tick from the operator loop's thread.

    ``read`` is non-blocking and returns the latest state (``now_s`` is the loop's time, seconds).
    ``feedback`` asks for a steering torque in [-1, 1], positive pushing the wheel toward positive
    steering (left); sources without force feedback ignore it. ``close`` releases the device and
    must be safe to call more than once.
    """

    name: str

    def read(self, now_s: float) -> OperatorInput: ...

    def feedback(self, torque: float) -> None: ...

    def close(self) -> None: ...
