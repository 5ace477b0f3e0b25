"""An arm never moves the car by itself, whatever the station sent while it was not armed.

The station and the car's controllers tick against each other in process on a fake clock (no
zenoh): the car drives, the operator e-stops, the car stops; the operator then holds the pedal
down and arms. After the arm the station holds the input neutral until it reads neutral, and the
car must stay where it is. A station that encoded the held pedal while not armed would fill
the car's minimum-jerk predictor with a command the arm takes back, and the predictor's
extrapolation of that drop would move the car by a few centimetres a second.
"""

from __future__ import annotations

import numpy as np
import pytest

from station.config import ConfigStore, LiveConfig
from station.inputs.browser import BrowserInput
from station.inputs.manager import InputManager
from station.operator import OperatorController
from teleop_core.modes import Mode
from teleop_core.vehicle import VehicleParams
from teleop_core.wire import encode
from vehicle_agent.agent import controller_config
from vehicle_agent.backends.sim import SimBackend
from vehicle_agent.control import VehicleController
from vehicle_agent.settings import VehicleSettings

PERIOD_S = 0.005


class _Pair:
    """A station's operator controller and a car's, each taking in what the other sent on the
    tick before; the operator's input is the dashboard's (submitted each tick, or not)."""

    def __init__(self, mode: Mode) -> None:
        self.browser = BrowserInput()
        self.inputs = InputManager()
        self.inputs.switch(self.browser, wait_for_neutral=False)
        self.commands: list[bytes] = []
        self.feedback: list[bytes] = []
        self.op = OperatorController(
            "car0",
            PERIOD_S,
            ConfigStore(LiveConfig(mode=mode)),
            self.inputs,
            self.commands.append,
            VehicleParams(),
            np.random.default_rng(0),
        )
        cfg = controller_config(VehicleSettings(vehicle_id="car0", rate=1 / PERIOD_S))
        self.car = VehicleController(cfg, SimBackend(cfg.params), np.random.default_rng(1))
        self.n = 0

    @property
    def now(self) -> float:
        return self.n * PERIOD_S

    def run(self, seconds: float, throttle: float | None) -> list[float]:
        """Tick both for ``seconds`` with the pedal at ``throttle`` (None: no input); the car's
        measured speed after each tick."""
        speeds = []
        for _ in range(round(seconds / PERIOD_S)):
            now = self.now
            self.n += 1
            if throttle is not None:
                self.browser.submit(throttle, 0.0, now)
            for data in self.commands:
                self.car.submit_command(data, now)
            self.commands.clear()
            self.car.tick(now, lambda fb: self.feedback.append(encode(fb)))
            for data in self.feedback:
                self.op.submit_feedback(data)
            self.feedback.clear()
            self.op.tick(now)
            speeds.append(self.car.measurement.speed_mps)
        return speeds

    def arm(self) -> None:
        """What ``POST /api/arm`` does (``StationRuntime.arm``): arm, then hold the input
        neutral until it reads neutral."""
        self.op.arm(self.now)
        self.inputs.require_neutral()


@pytest.mark.parametrize("mode", [Mode.WAVE_MJ, Mode.WAVE_PREDICTORS, Mode.WAVE, Mode.RAW])
def test_an_arm_with_the_pedal_held_leaves_the_car_standing(mode: Mode) -> None:
    pair = _Pair(mode)
    pair.run(0.5, 0.0)
    pair.arm()
    pair.run(0.5, 0.0)  # the input read neutral: it drives
    assert max(pair.run(3.0, 0.5)) > 1.0  # precondition: the car drove
    pair.op.estop()
    pair.run(0.5, 0.5)
    stopped = pair.run(5.0, None)  # the pedal released, the car brakes and stands
    assert abs(stopped[-1]) < 0.005
    pair.run(0.3, 0.5)  # the pedal down again before the arm
    pair.arm()
    after = pair.run(1.5, 0.5)
    assert pair.car.safety.armed  # precondition: the car took the arm
    assert max(abs(v) for v in after) < 0.005, f"{mode.value}: {max(after):.4f} m/s after an arm"
