"""Phase lock of a fixed-rate loop onto the due times of a delayed sample stream.

The link emulator releases a sample on the receiver's tick *nearest* its due time, so with two
free-running loops of period ``T`` every sample is acted on ``e`` off its due time, with a
constant ``e`` in ``[-T/2, T/2]`` set by the loops' relative phase: up to 2.5 ms of error on the
emulated delay at 200 Hz, different in every run. The receiver's loop has no other reason for its
phase, so it moves it: each released sample gives the error ``e = tick - due``, and the loop's
schedule is shifted against the running mean of ``e`` until ticks and due times coincide.

``e`` wraps at ``±T/2`` (a sample due half a period from two ticks goes to either), so the mean
is circular: ``z ← z + g (exp(2πi e/T) − z)``, phase ``T · arg(z) / 2π``; a plain mean of
errors straddling the wrap would read zero at the worst phase. Each shift is at most
``max_step_s``, so the loop's period changes by no more than that per tick, and the estimate is
rotated by the shift it asked for (the errors to come are that much smaller) so it does not
overshoot.

Only the forward direction can be locked this way: the sender's loop keeps its phase, and the
back direction then errs by ``(delay_forward + delay_back) mod T``, zero whenever the round trip
is a whole number of periods (equal delays in whole milliseconds at 200 Hz).

The estimator only sees errors ``tick - target``; what the target is belongs to its user. The
vehicle (``vehicle_agent.control``) takes a command's due time when the emulator holds it, and a
margin after its arrival when it does not (zero delay), so it ticks just after commands arrive.
"""

from __future__ import annotations

import cmath
import math


class PhaseLock:
    """Circular-mean phase estimator with a rate-limited correction.

    Args:
        period_s: the loop's period ``T``, s.
        gain: weight of each new error in the mean (``0 < gain <= 1``).
        max_step_s: largest shift per update, s (``0 < max_step_s < period_s / 2``).
    """

    def __init__(self, period_s: float, gain: float = 0.05, max_step_s: float = 2e-5) -> None:
        if not period_s > 0:
            raise ValueError("require period_s > 0")
        if not 0 < gain <= 1:
            raise ValueError("require 0 < gain <= 1")
        if not 0 < max_step_s < period_s / 2:
            raise ValueError("require 0 < max_step_s < period_s / 2")
        self.period_s, self.gain, self.max_step_s = period_s, gain, max_step_s
        self._z = 0j

    def reset(self) -> None:
        self._z = 0j

    @property
    def phase_s(self) -> float | None:
        """Estimated mean error ``tick - due``, s (None before any error)."""
        if self._z == 0:
            return None
        return self.period_s * cmath.phase(self._z) / (2 * math.pi)

    def update(self, error_s: float) -> float:
        """Take one error ``tick - due`` (s); return the shift to apply to the loop's schedule
        (s; negative: tick earlier)."""
        if not math.isfinite(error_s):
            raise ValueError(f"require a finite error, got {error_s!r}")
        w = 2 * math.pi / self.period_s
        self._z += self.gain * (cmath.exp(1j * w * error_s) - self._z)
        phase = self.phase_s
        assert phase is not None
        step = min(max(-phase, -self.max_step_s), self.max_step_s)
        self._z *= cmath.exp(1j * w * step)
        return step
