"""The real ``vehicle-agent`` process: watchdog when the command source dies, clean SIGTERM exit,
and settings errors."""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable

import pytest
import zenoh
from agent_helpers import Process, agent_args, command_source_args, wait_alive

from teleop_core.keys import vehicle_keys
from teleop_core.wire import Status, VehicleFeedback, decode_feedback
from vehicle_agent.cli import main

Spawn = Callable[..., Process]
Observer = Callable[[], zenoh.Session]


class Recorder:
    def __init__(self, session: zenoh.Session, vehicle_id: str = "car0") -> None:
        keys = vehicle_keys(vehicle_id)
        self.lock = threading.Lock()
        self.feedback: list[tuple[float, VehicleFeedback]] = []
        self.status: list[Status] = []
        self._subs = [
            session.declare_subscriber(keys.feedback, self._on_feedback),
            session.declare_subscriber(keys.status, self._on_status),
        ]

    def _on_feedback(self, s: zenoh.Sample) -> None:
        fb = decode_feedback(s.payload.to_bytes())
        with self.lock:
            self.feedback.append((time.monotonic(), fb))

    def _on_status(self, s: zenoh.Sample) -> None:
        st = Status.from_json(s.payload.to_bytes())
        with self.lock:
            self.status.append(st)

    def last(self) -> VehicleFeedback | None:
        with self.lock:
            return self.feedback[-1][1] if self.feedback else None

    def wait(self, pred: Callable[[VehicleFeedback], bool], timeout_s: float, what: str) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            fb = self.last()
            if fb is not None and pred(fb):
                return time.monotonic()
            time.sleep(0.002)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


WATCHDOG_S = 0.3
DECEL = 5.0
T_V = 0.05  # a quick speed loop in the sim, so "stopped" follows the braking ramp closely


def test_killing_the_command_source_stops_the_car_and_it_stays_latched(
    endpoint: str, spawn: Spawn, observer: Observer
) -> None:
    env = {"VEHICLE_TIME_CONSTANT_S": str(T_V), "VEHICLE_WATCHDOG_S": str(WATCHDOG_S)}
    spawn(agent_args(endpoint, "--decel", str(DECEL)), env)
    session = observer()
    wait_alive(session, "car0", 10.0)
    rec = Recorder(session)
    source = spawn(command_source_args(endpoint, "--x", "0.5", "--arm"))
    rec.wait(lambda f: f.armed and f.y_r[0] > 3.0, 10.0, "driving at > 3 m/s")
    v0 = rec.last().y_r[0]  # type: ignore[union-attr]
    t_kill = time.monotonic()
    source.proc.send_signal(signal.SIGKILL)
    t_stopped = rec.wait(lambda f: f.y_r[0] < 0.05, 5.0, "the car stopped")
    bound = WATCHDOG_S + v0 / DECEL + 3 * T_V + 0.1
    assert t_stopped - t_kill <= bound, f"stopped {t_stopped - t_kill:.3f} s after the kill"
    with rec.lock:
        during = [f for t, f in rec.feedback if t_kill < t < t_kill + 0.9 * WATCHDOG_S]
    assert during, "feedback kept flowing"
    assert all(f.armed for f in during), "the watchdog must not trip before watchdog_s"
    fb = rec.last()
    assert fb is not None
    assert fb.watchdog_tripped
    assert not fb.armed
    # a new station comes back with its arm switch on but no arm pulse: no resume
    spawn(command_source_args(endpoint, "--x", "0.5", "--arm-level"))
    rec.wait(lambda f: f.has_ack and f.session != during[-1].session, 5.0, "the new station heard")
    t = time.monotonic()
    while time.monotonic() - t < 0.6:
        fb = rec.last()
        assert fb is not None
        assert fb.watchdog_tripped
        assert not fb.armed
        assert fb.y_r[0] < 0.05
        time.sleep(0.02)
    with rec.lock:
        assert rec.status[-1].watchdog_tripped
        assert rec.status[-1].link_ok


def test_sigterm_exits_cleanly_within_two_seconds(
    endpoint: str, spawn: Spawn, observer: Observer
) -> None:
    agent = spawn(agent_args(endpoint, "--vehicle-id", "car5"))
    session = observer()
    wait_alive(session, "car5", 10.0)
    gone = threading.Event()

    def on_token(s: zenoh.Sample) -> None:
        if s.kind == zenoh.SampleKind.DELETE:
            gone.set()

    sub = session.liveliness().declare_subscriber(vehicle_keys("car5").alive, on_token)
    time.sleep(0.2)  # let the liveliness subscriber's interest reach the agent
    t0 = time.monotonic()
    agent.proc.send_signal(signal.SIGTERM)
    rc = agent.proc.wait(timeout=5.0)
    elapsed = time.monotonic() - t0
    _, err = agent.proc.communicate(timeout=5)
    assert rc == 0, err
    assert elapsed < 2.0
    assert gone.wait(1.0), "liveliness token not withdrawn"
    stop = err.index("stop command sent to the sim backend")
    closed = err.index("zenoh undeclared and closed")
    assert stop < closed
    assert "clean exit" in err
    sub.undeclare()


@pytest.mark.parametrize(
    ("argv", "env", "name"),
    [
        (["--rate", "-5"], {}, "rate"),
        ([], {"VEHICLE_WATCHDOG_S": "abc"}, "watchdog_s"),
        ([], {"VEHICLE_MAX_SPEED": "nan"}, "max_speed"),
        (["--decel", "0"], {}, "decel"),
        (["--vehicle-id", "a/b"], {}, "vehicle_id"),
        (["--mode", "client"], {}, "connect"),
        (["--listen", "nonsense"], {}, "listen"),
        (["--rate", "100", "--watchdog-s", "0.01"], {}, "watchdog_s"),
        ([], {"VEHICLE_BACKEND": "warp"}, "backend"),
        ([], {"VEHICLE_LOOP_PRIORITY": "100"}, "loop_priority"),
        (["--loop-priority", "-1"], {}, "loop_priority"),
        ([], {"VEHICLE_SWITCH_INTERVAL_S": "0"}, "switch_interval_s"),
        ([], {"VEHICLE_PHASE_LOCK_MARGIN_S": "0.0025"}, "phase_lock_margin_s"),
        ([], {"VEHICLE_PHASE_LOCK_MARGIN_S": "-1e-4"}, "phase_lock_margin_s"),
    ],
)
def test_invalid_settings_exit_2_naming_the_setting(
    argv: list[str],
    env: dict[str, str],
    name: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"invalid setting {name} " in err
    assert f"VEHICLE_{name.upper()}" in err
