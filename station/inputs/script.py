"""Scripted operators: the bench's operator models (step, tracking, maneuver) driving the real
link live, and the replay of a recorded run."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from station.inputs.base import OperatorInput
from teleop_core import params
from teleop_core.operators import ManeuverParams, PITracker, maneuver_command


@dataclass(frozen=True)
class ScriptSpec:
    """A scripted run; the fields are the bench's scenario fields (BENCH.md)."""

    scenario: str = "step"
    duration_s: float = 15.0
    step: float = params.STEP.default
    target_speed: float = params.TARGET_SPEED.default
    kp: float = params.TRACKING_KP.default
    ki: float = params.TRACKING_KI.default
    maneuver: ManeuverParams = field(default_factory=ManeuverParams)
    seed: int = 0


class ScriptedInput:
    """Plays a :class:`ScriptSpec` from its first :meth:`read` (time zero of the run).

    ``tracking`` closes the loop on the speed the operator sees: the station calls
    :meth:`observe` with ``y_o`` after each tick. After ``duration_s`` the command is neutral and
    :attr:`done` is set.
    """

    name = "script"

    def __init__(self, spec: ScriptSpec, period_s: float) -> None:
        self.spec = spec
        self.period_s = period_s
        self.t0: float | None = None
        self._y_seen = 0.0
        self._last_t: float | None = None
        self._pi = PITracker(spec.kp, spec.ki, spec.target_speed, 1)
        self._steer: np.ndarray | None = None
        if spec.scenario == "maneuver":
            rng = np.random.default_rng(spec.seed)
            self._steer = maneuver_command(spec.duration_s, period_s, spec.maneuver, rng)
        self.done = False

    def observe(self, y_o_speed: float) -> None:
        self._y_seen = y_o_speed

    def elapsed(self, now_s: float) -> float:
        return 0.0 if self.t0 is None else now_s - self.t0

    def read(self, now_s: float) -> OperatorInput:
        if self.t0 is None:
            self.t0 = now_s
        t = now_s - self.t0
        if t >= self.spec.duration_s:
            self.done = True
            return OperatorInput(0.0, 0.0, connected=True)
        dt = self.period_s if self._last_t is None else max(now_s - self._last_t, 0.0)
        self._last_t = now_s
        s = self.spec
        if s.scenario == "tracking":
            throttle = float(self._pi.command(np.array([self._y_seen]), dt)[0])
        else:
            throttle = s.step
        steering = 0.0
        if self._steer is not None:
            steering = float(self._steer[min(int(t / self.period_s), self._steer.size - 1)])
        return OperatorInput(throttle, steering, connected=True)

    def feedback(self, torque: float) -> None:
        """A script feels nothing."""

    def close(self) -> None:
        self.done = True


class ReplayInput:
    """Replays recorded ``(t, throttle, steering)`` samples (times from the run's start), holding
    each value until the next."""

    name = "script"

    def __init__(self, samples: Sequence[tuple[float, float, float]]) -> None:
        if not samples:
            raise ValueError("require at least one sample to replay")
        self._t = np.array([s[0] for s in samples]) - samples[0][0]
        self._x = np.array([[s[1], s[2]] for s in samples])
        self.duration_s = float(self._t[-1])
        self.t0: float | None = None
        self.done = False

    def observe(self, y_o_speed: float) -> None:
        """A replay does not react."""

    def elapsed(self, now_s: float) -> float:
        return 0.0 if self.t0 is None else now_s - self.t0

    def read(self, now_s: float) -> OperatorInput:
        if self.t0 is None:
            self.t0 = now_s
        t = now_s - self.t0
        if t > self.duration_s:
            self.done = True
            return OperatorInput(0.0, 0.0, connected=True)
        i = max(int(np.searchsorted(self._t, t, side="right")) - 1, 0)
        throttle, steering = self._x[i]
        if not (math.isfinite(throttle) and math.isfinite(steering)):
            return OperatorInput(0.0, 0.0, connected=True, warning="non-finite sample in replay")
        return OperatorInput(float(throttle), float(steering), connected=True)

    def feedback(self, torque: float) -> None:
        """A replay feels nothing."""

    def close(self) -> None:
        self.done = True
