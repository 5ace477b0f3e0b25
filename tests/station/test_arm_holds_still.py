"""An arm never moves the car by itself, whatever the car received while it was not armed.

The station and the car's controllers tick against each other in process on a fake clock
(:class:`teleop_bench.tick.Pair`, no zenoh): the car drives, then stops on a latch; the operator
holds the pedal down and arms. After the arm the station holds the input neutral until it reads
neutral, and the car must stay where it is. Two latches:

- the station's e-stop: the station is not armed and sends neutral;
- the car's own watchdog (the link lost for a second): the station stays armed and keeps
  sending the held pedal, which the car receives while latched.

Every mode. A car that kept what it received before the arm would move by itself after it: its
minimum-jerk predictor would extrapolate the drop of the command to neutral (a few centimetres a
second forward, ``wave+mj`` and ``wave+predictors``), and its wave filter (``wave+filter``),
still holding the pedal's wave at the arm, would leave the servo's integral at ``-k_p`` times
it (0.6 m/s backwards as the filter emptied).
"""

from __future__ import annotations

import pytest

from station.config import LiveConfig
from station.inputs.browser import BrowserInput
from station.inputs.manager import InputManager
from teleop_bench.tick import Pair
from teleop_core.modes import Mode

PERIOD_S = 0.005


class _Operator:
    """The pair driven from the dashboard's input (submitted each tick, or not)."""

    def __init__(self, mode: Mode) -> None:
        self.browser = BrowserInput()
        inputs = InputManager()
        inputs.switch(self.browser, wait_for_neutral=False)
        self.pair = Pair(PERIOD_S, 0, inputs, LiveConfig(mode=mode))

    @property
    def now(self) -> float:
        return self.pair.n * PERIOD_S

    def run(self, seconds: float, throttle: float | None, link: bool = True) -> list[float]:
        """Tick both for ``seconds`` with the pedal at ``throttle`` (None: no input), the
        station's commands reaching the car unless ``link`` is False; the car's measured speed
        after each tick."""
        speeds = []
        for _ in range(round(seconds / PERIOD_S)):
            if throttle is not None:
                self.browser.submit(throttle, 0.0, self.now)
            self.pair.step()
            if not link:
                self.pair.commands.clear()
            speeds.append(self.pair.car.measurement.speed_mps)
        return speeds

    def arm(self) -> None:
        """What ``POST /api/arm`` does (``StationRuntime.arm``): arm, then hold the input
        neutral until it reads neutral."""
        self.pair.op.arm(self.now)
        self.pair.inputs.require_neutral()


MODES = list(Mode)


def _drive(op: _Operator) -> None:
    op.run(0.5, 0.0)
    op.arm()
    op.run(0.5, 0.0)  # the input read neutral: it drives
    assert max(op.run(3.0, 0.5)) > 1.0  # precondition: the car drove


def _arm_and_hold(op: _Operator, mode: Mode) -> None:
    op.arm()
    after = op.run(1.5, 0.5)
    assert op.pair.car.safety.armed  # precondition: the car took the arm
    worst = max(after, key=abs)
    assert abs(worst) < 0.005, f"{mode.value}: {worst:.4f} m/s after an arm"


@pytest.mark.parametrize("mode", MODES)
def test_an_arm_with_the_pedal_held_leaves_the_car_standing(mode: Mode) -> None:
    op = _Operator(mode)
    _drive(op)
    op.pair.op.estop()
    op.run(0.5, 0.5)
    stopped = op.run(5.0, None)  # the pedal released, the car brakes and stands
    assert abs(stopped[-1]) < 0.005
    op.run(0.3, 0.5)  # the pedal down again before the arm
    _arm_and_hold(op, mode)


@pytest.mark.parametrize("mode", MODES)
def test_an_arm_after_the_cars_watchdog_latched_leaves_the_car_standing(mode: Mode) -> None:
    op = _Operator(mode)
    _drive(op)
    car = op.pair.car
    op.run(1.0, 0.5, link=False)  # the link lost: no command reaches the car
    assert car.safety.watchdog_tripped and not car.safety.armed  # precondition: latched
    stopped = op.run(5.0, 0.5)  # the link back, the pedal still held; the car stands latched
    assert op.pair.op.armed  # precondition: the station kept sending the pedal
    assert abs(stopped[-1]) < 0.005
    _arm_and_hold(op, mode)
