"""Station pieces on their own: input switching through neutral, the telemetry hub dropping a
slow client without slowing anything, the operator controller's handling of bad feedback."""

from __future__ import annotations

import asyncio
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import uvicorn

from station.api.ws import TelemetryHub, parse_input
from station.app import create_app
from station.cli import StationServer
from station.config import ConfigStore
from station.inputs.base import OperatorInput
from station.inputs.manager import InputManager
from station.operator import Measured, OperatorController, Snapshot
from station.runtime import StationRuntime
from station.settings import StationSettings
from teleop_core.vehicle import VehicleParams
from teleop_core.wire import decode_command


class Held:
    name = "held"

    def __init__(self, throttle: float) -> None:
        self.value = OperatorInput(throttle, 0.0, connected=True)

    def read(self, now_s: float) -> OperatorInput:
        return self.value

    def feedback(self, torque: float) -> None:
        pass

    def close(self) -> None:
        pass


def test_switching_goes_through_neutral() -> None:
    m = InputManager(Held(0.3))
    assert m.read(0.0).throttle == 0.3
    pressed = Held(0.8)
    m.switch(pressed)
    assert m.read(0.1).throttle == 0.0  # the new source's pedal is down: wait
    assert m.read(0.2).warning is not None
    pressed.value = OperatorInput(0.01, 0.0, connected=True)
    assert m.read(0.3).throttle == 0.01  # came through neutral
    pressed.value = OperatorInput(0.8, 0.0, connected=True)
    assert m.read(0.4).throttle == 0.8


def test_input_messages_are_validated() -> None:
    assert parse_input('{"throttle": 0.5, "steering": -1}') == (0.5, -1.0)
    for bad in (
        '{"throttle": 1.5, "steering": 0}',
        '{"throttle": true, "steering": 0}',
        "[]",
        '{"throttle": 0, "steering": 0, "x": 1}',
        '{"throttle": Infinity, "steering": 0}',
    ):
        try:
            parse_input(bad)
        except ValueError:
            continue
        raise AssertionError(f"accepted {bad}")


def test_a_slow_client_is_dropped_and_a_fast_one_keeps_receiving(tmp_path: Path) -> None:
    runtime = StationRuntime(StationSettings(telemetry_rate=200.0, ws_queue=4, record_dir=tmp_path))
    runtime.controller.tick(0.0)  # a snapshot to send (the loop and zenoh are not started)

    async def scenario() -> tuple[int, int, int]:
        hub = TelemetryHub(runtime)
        slow: asyncio.Queue[str | None] = asyncio.Queue(maxsize=4)
        fast: asyncio.Queue[str | None] = asyncio.Queue(maxsize=4)
        hub.add(slow)
        hub.add(fast)
        received = 0
        hub.start()
        deadline = asyncio.get_running_loop().time() + 0.5
        while asyncio.get_running_loop().time() < deadline:
            item = await asyncio.wait_for(fast.get(), 1.0)
            assert item is not None
            received += 1
        await hub.stop()
        return received, hub.dropped_clients, len(hub.clients)

    received, dropped, left = asyncio.run(scenario())
    assert received > 20  # ~200 Hz for 0.5 s, never held back by the slow client
    assert dropped == 1 and left == 1


def test_a_recorder_closed_by_another_thread_is_skipped(tmp_path: Path) -> None:
    """The REST, zenoh and video threads record while the loop thread may close a run's
    recorder (the run ended) or a REST call the session's: a recorder closed after the list
    of open ones was taken is skipped, not an error in the thread that was recording (a PATCH
    landing as a run ends would otherwise answer 500)."""
    runtime = StationRuntime(StationSettings(record_dir=tmp_path))
    runtime.start_session_recording()
    rec = runtime.session_recorder
    assert rec is not None
    rec.close()  # as if closed between the list and the write
    runtime.event("probe", "after the close")
    runtime.store.patch({"delay_s": 0.1})  # its listener records the change
    runtime.controller.tick(0.0)
    runtime._tick(0.005)  # the loop's own snapshot into the session's recorder
    assert runtime.store.current.delay_s == 0.1


def test_the_hub_sleeps_while_no_client_listens(tmp_path: Path) -> None:
    """Without clients the hub schedules no wake-ups on the server's loop (it would otherwise
    wake at its frame rate for nothing); a client joining starts the frames."""
    runtime = StationRuntime(StationSettings(telemetry_rate=200.0, record_dir=tmp_path))
    runtime.controller.tick(0.0)

    async def scenario() -> tuple[int, int]:
        loop = asyncio.get_running_loop()
        timers = 0
        call_at = loop.call_at

        def counting(when: float, callback: Any, *args: Any, **kw: Any) -> asyncio.TimerHandle:
            nonlocal timers
            timers += 1
            return call_at(when, callback, *args, **kw)

        hub = TelemetryHub(runtime)
        hub.start()
        await asyncio.sleep(0.05)  # the hub's task has started and found no client
        loop.call_at = counting  # type: ignore[method-assign]
        await asyncio.sleep(0.3)
        idle_timers = timers - 1  # this coroutine's own sleep
        q: asyncio.Queue[str | None] = asyncio.Queue(maxsize=64)
        hub.add(q)
        await asyncio.wait_for(q.get(), 1.0)
        loop.call_at = call_at  # type: ignore[method-assign]
        await hub.stop()
        return idle_timers, hub.frames

    idle_timers, frames = asyncio.run(scenario())
    assert idle_timers == 0
    assert frames >= 1


def test_malformed_and_foreign_feedback_is_counted_and_ignored() -> None:
    store = ConfigStore()
    sent: list[bytes] = []
    c = OperatorController(
        "car0", 0.005, store, InputManager(), sent.append, VehicleParams(), np.random.default_rng(0)
    )
    c.submit_feedback(b"\x00garbage")
    c.submit_feedback(b"TW\x63\x02\x04car0")
    c.submit_feedback(b"")
    snap = c.tick(1.0)
    assert c.dropped["malformed"] + c.dropped["version"] == 3
    assert c.feedback is None and snap.y_r == (0.0, 0.0)
    assert len(sent) == 1  # the loop went on and published its command


def test_a_snapshot_built_by_of_is_the_constructed_one() -> None:
    kw = {"t": 1.0, "tick": 3, "x_o": (0.1, 0.2), "measured": Measured(round_trip_s=0.5)}
    assert Snapshot.of(**kw) == Snapshot(**kw)  # type: ignore[arg-type]
    assert Snapshot.of(t=0.0, tick=0) == Snapshot(t=0.0, tick=0)
    with pytest.raises(TypeError, match="unknown \\['speed'\\]"):
        Snapshot.of(t=0.0, tick=0, speed=1.0)
    with pytest.raises(TypeError, match="missing \\['tick'\\]"):
        Snapshot.of(t=0.0)


class Steered(Held):
    """A steering source that records the torque it is asked for (the wheel's force feedback)."""

    def __init__(self, steering: float) -> None:
        self.value = OperatorInput(0.0, steering, connected=True)
        self.torques: list[float] = []

    def feedback(self, torque: float) -> None:
        self.torques.append(torque)


def test_the_wheel_feels_the_steering_channels_y_o_as_a_reaction() -> None:
    """Force feedback: every tick the input is asked for ``-y_o[steering] / b_steering``
    (docs/g29.md), clamped to [-1, 1]: the port's force against the command, so the wheel
    centres. With a left steering command and nothing back from the car, the matched port's
    ``y_o = (b/2) x_o`` pushes the wheel back to the right with half the command; a right
    command is pushed back to the left."""
    store = ConfigStore()
    wheel = Steered(0.5)
    c = OperatorController(
        "car0", 0.005, store, InputManager(wheel), lambda _: None, VehicleParams(),
        np.random.default_rng(0),
    )  # fmt: skip
    c.arm(1.0)  # a station that is not armed sends (and feels) no command
    snaps = [c.tick(1.0 + 0.005 * k) for k in range(5)]
    b = store.current.b.steering
    assert wheel.torques[-1] == snaps[-1].torque
    assert snaps[-1].torque == np.clip(-snaps[-1].y_o[1] / b, -1, 1)
    # the command left (positive), the torque toward the right (negative): centring
    assert snaps[-1].x_o[1] == 0.5 and snaps[-1].torque == pytest.approx(-0.25)
    wheel.value = OperatorInput(0.0, -1.0, connected=True)
    c.tick(1.03)
    assert wheel.torques[-1] > 0


class ReleasedWheel(Held):
    """A wheel let go at an angle: its angle (the steering command, [-1, 1] at the stops) moves
    under the station's torque alone, ``θ'' = K torque - C θ'`` (a motor's gain, the rim's
    friction), stepped each time the station asks for a torque."""

    K, C, DT = 20.0, 5.0, 0.005

    def __init__(self, angle: float) -> None:
        self.angle, self.rate = angle, 0.0
        self.value = OperatorInput(0.0, angle, connected=True)

    def feedback(self, torque: float) -> None:
        self.rate += (self.K * torque - self.C * self.rate) * self.DT
        self.angle = min(max(self.angle + self.rate * self.DT, -1.0), 1.0)
        self.value = OperatorInput(0.0, self.angle, connected=True)


def test_a_released_wheel_centres() -> None:
    """The force feedback is a reaction: let go at half lock, the wheel comes back to the
    centre within a few seconds. With the opposite sign the torque is a negative spring: the
    wheel runs to its stop and asks the car for its full yaw rate."""
    wheel = ReleasedWheel(0.5)
    c = OperatorController(
        "car0", ReleasedWheel.DT, ConfigStore(), InputManager(wheel), lambda _: None,
        VehicleParams(), np.random.default_rng(0),
    )  # fmt: skip
    c.arm(1.0)
    for k in range(int(4.0 / ReleasedWheel.DT)):
        c.tick(1.0 + ReleasedWheel.DT * k)
    assert abs(wheel.angle) < 0.02, wheel.angle


def test_a_law_output_that_is_not_finite_latches_the_estop_and_reaches_neither_car_nor_wheel() -> (
    None
):
    """Whatever makes the operator law compute a NaN (here planted in its Smith model's speed):
    the station latches its e-stop, the command it sends and the torque it asks of the wheel are
    finite, and the law starts again from rest."""
    store = ConfigStore()
    wheel = Steered(0.5)
    sent: list[bytes] = []
    c = OperatorController(
        "car0", 0.005, store, InputManager(wheel), sent.append, VehicleParams(),
        np.random.default_rng(0),
    )  # fmt: skip
    c.arm(1.0)
    for k in range(20):
        c.tick(1.0 + 0.005 * k)
    assert c.armed and c.law_faults == 0
    c.law.m_speed[0] = np.nan
    snaps = [c.tick(1.1 + 0.005 * k) for k in range(20)]
    assert c.law_faults == 1 and "nan" in (c.law_fault or "")
    assert c.estopped and not c.armed
    commands = [decode_command(m) for m in sent[-20:]]  # a NaN would not decode
    first = next(k for k, cmd in enumerate(commands) if cmd.estop)  # from the fault on
    assert all(cmd.estop for cmd in commands[first:])
    assert all(np.isfinite(s.torque) and np.isfinite(s.y_o).all() for s in snaps)
    assert all(np.isfinite(t) for t in wheel.torques[-20:])
    assert not any(np.isnan(a).any() for a in c.law)


def test_the_signal_handler_stops_the_car_even_from_inside_the_controllers_lock(
    tmp_path: Path,
) -> None:
    """SIGTERM's handler runs in the main thread between two bytecodes, which may be inside a
    REST handler holding the controller's lock (an arm, an e-stop): it returns at once, and
    the e-stop follows as soon as the lock is free. Taking the lock in the handler itself
    waited forever."""
    settings = StationSettings(port=0, viser=False, seed=0, record_dir=tmp_path)
    runtime = StationRuntime(settings)
    app = create_app(settings, runtime)
    server = StationServer(uvicorn.Config(app), runtime, app)
    server.should_exit = True  # as after a first signal: no exit timer in the test process
    lock = runtime.controller._lock
    done = threading.Event()
    with lock:  # the main thread inside the controller's lock, as an arm request is
        t = threading.Thread(target=lambda: (server._on_signal(signal.SIGTERM, None), done.set()))
        t.start()  # (run from a thread only so that a hang fails the test, not the suite)
        assert done.wait(2.0), "the signal handler waited for the controller's lock"
        assert not runtime.controller.estopped
    deadline = time.monotonic() + 2.0
    while not runtime.controller.estopped and time.monotonic() < deadline:
        time.sleep(0.01)
    assert runtime.controller.estopped
