"""Who drives the car, tick by tick with the clock passed in: one owner session, observers'
commands dropped, handover only on release while disarmed and standing, a silent owner's car
taken (latched if it was armed)."""

from __future__ import annotations

from teleop_core.wire import CommandFlags, ControlMessage
from tests.vehicle_agent.test_controller import ARMED, DT, PULSE, Bench

OWNER, OTHER = 11, 22


def _control(session: int, station: str, request: bool = False, release: bool = False) -> bytes:
    msg = ControlMessage("car0", session, station, "station", request, release)
    return msg.to_json()


def _both(bench: Bench, seconds: float, x: tuple[float, float], flags: CommandFlags) -> None:
    """The owner drives with ``x`` and ``flags``; the other station sends neutral, disarmed."""
    for _ in range(round(seconds / DT)):
        for session, xx, ff in ((OWNER, x, flags), (OTHER, (0.0, 0.0), CommandFlags.NONE)):
            bench.session = session
            bench.c.submit_command(bench.cmd(xx, ff), bench.now)
        bench.c.tick(bench.now)
        bench.now += DT
    bench.session = OWNER


def _owner(bench: Bench) -> object:
    return bench.c.control_state(bench.now)["owner"]


def test_the_second_session_is_dropped_and_the_owner_named() -> None:
    bench = Bench()
    bench.c.submit_control(_control(OWNER, "station-a"))
    bench.c.submit_control(_control(OTHER, "station-b"))
    _both(bench, 0.05, (0.5, 0.0), PULSE)
    _both(bench, 1.0, (0.5, 0.0), ARMED)
    assert bench.c.session == OWNER and bench.c.safety.armed
    assert bench.c.dropped["session"] >= 200
    owner = bench.c.control_state(bench.now)
    assert owner["owner"] == {
        "session": OWNER, "station": "station-a", "identity": "station", "since_s": 100.0
    }  # fmt: skip
    assert owner["free"] is False and owner["requests"] == []
    status = bench.c.status(bench.now, 0)
    assert status.control == owner


def test_handover_waits_for_disarmed_and_standing_then_the_new_owner_must_arm() -> None:
    bench = Bench()
    _both(bench, 0.05, (0.5, 0.0), PULSE)
    _both(bench, 0.5, (0.5, 0.0), ARMED)
    bench.c.submit_control(_control(OWNER, "station-a", release=True))
    bench.c.submit_control(_control(OTHER, "station-b", request=True))
    _both(bench, 0.5, (0.5, 0.0), ARMED)
    assert bench.c.session == OWNER, "released, but armed and moving: no handover"
    assert [r["station"] for r in bench.c.control_state(bench.now)["requests"]] == ["station-b"]
    _both(bench, 0.3, (0.0, 0.0), CommandFlags.NONE)  # disarmed, still rolling
    assert bench.c.session == OWNER and abs(bench.c.measurement.speed_mps) > 0.02
    _both(bench, 3.0, (0.0, 0.0), CommandFlags.NONE)
    assert bench.c.session == OTHER and bench.c.handovers == 1
    assert bench.c.last_handover == (OWNER, OTHER)
    assert not bench.c.safety.armed
    # the old owner's arm now changes nothing; the new owner's does
    _both(bench, 0.1, (0.0, 0.0), PULSE)
    assert not bench.c.safety.armed
    bench.session = OTHER
    bench.run(0.1, (0.0, 0.0), PULSE)
    assert bench.c.safety.armed


def test_without_release_or_request_there_is_no_handover() -> None:
    bench = Bench()
    bench.c.submit_control(_control(OWNER, "station-a", release=True))
    _both(bench, 0.5, (0.0, 0.0), CommandFlags.NONE)
    assert bench.c.session == OWNER  # nobody asks
    bench.c.submit_control(_control(OWNER, "station-a"))
    bench.c.submit_control(_control(OTHER, "station-b", request=True))
    _both(bench, 0.5, (0.0, 0.0), CommandFlags.NONE)
    assert bench.c.session == OWNER  # nobody released


def test_a_silent_armed_owner_loses_the_car_latched() -> None:
    bench = Bench()
    bench.run(0.05, (0.5, 0.0), PULSE)
    bench.run(0.5, (0.5, 0.0))
    assert bench.c.safety.armed
    bench.run(0.2)  # the owner falls silent: within the watchdog time nobody takes the car
    bench.session = OTHER
    bench.run(0.05, (0.0, 0.0), CommandFlags.NONE)
    assert bench.c.session == OWNER and bench.c.dropped["session"] > 0
    bench.run(0.2, (0.0, 0.0), CommandFlags.NONE)
    assert bench.c.session == OTHER
    assert bench.c.safety.watchdog_tripped and not bench.c.safety.armed
    assert bench.c.control_state(bench.now)["owner"]["session"] == OTHER  # type: ignore[index]


def test_malformed_control_messages_are_dropped_and_counted() -> None:
    bench = Bench()
    for data in (b"", b"{}", b'{"schema": 1}', _control(OWNER, "a")[:-1], b"[1]"):
        bench.c.submit_control(data)
    bench.run(DT)
    assert bench.c.dropped["malformed"] + bench.c.dropped["version"] == 5
    assert bench.c.claims == {}
