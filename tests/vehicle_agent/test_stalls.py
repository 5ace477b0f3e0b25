"""A stall is a fault: commands that queued up while the car's process stood still do not feed
the watchdog, and a loop gap longer than ``watchdog_s`` trips it (clock passed in)."""

from __future__ import annotations

from teleop_core.wire import LinkConfig
from tests.vehicle_agent.test_controller import ARMED, DT, PULSE, Bench


def _driving() -> Bench:
    bench = Bench()
    bench.run(0.05, (0.5, 0.0), PULSE)
    bench.run(2.0, (0.5, 0.0))
    assert bench.c.safety.armed and bench.c.applied[0] > 1.0
    return bench


def test_a_loop_gap_longer_than_the_watchdog_trips_it_and_latches() -> None:
    bench = _driving()
    # the process stands still for 1 s while the station keeps sending; on resume every
    # queued command arrives at once, the newest fresh
    for _ in range(round(1.0 / DT)):
        bench.c.submit_command(bench.cmd((0.5, 0.0)), bench.now)
        bench.now += DT
    r = bench.c.tick(bench.now)
    assert not r.feedback.armed and bench.c.safety.watchdog_tripped
    assert r.speed_setpoint_mps < bench.results[-1].speed_setpoint_mps
    ticks = bench.run(3.0, (0.5, 0.0), ARMED)  # the station still says ARM, no pulse
    assert all(not t.feedback.armed for t in ticks)
    assert bench.c.applied[0] == 0.0
    bench.run(0.05, (0.5, 0.0), PULSE)
    assert bench.c.safety.armed, "a new arm clears the latch"


def test_a_gap_within_the_watchdog_does_not_trip() -> None:
    bench = _driving()
    bench.now += 0.2
    bench.run(0.5, (0.5, 0.0))
    assert bench.c.safety.armed and not bench.c.safety.watchdog_tripped


def test_old_commands_do_not_feed_the_watchdog() -> None:
    bench = _driving()
    # commands keep coming every tick, but each was sent 0.5 s ago (no delay configured)
    ticks = []
    for _ in range(round(1.0 / DT)):
        bench.c.submit_command(bench.cmd((0.5, 0.0), stamp_s=bench.now - 0.5), bench.now)
        ticks.append(bench.c.tick(bench.now))
        bench.now += DT
    tripped = next(i for i, t in enumerate(ticks) if not t.feedback.armed)
    assert tripped * DT <= 0.3 + 2 * DT
    assert bench.c.safety.watchdog_tripped
    assert bench.c.safety.watchdog.stale > 0


def test_the_emulated_delay_is_not_staleness() -> None:
    bench = Bench()
    bench.c.submit_config(LinkConfig(vehicle_id="car0", version=2, delay_s=1.0).to_json())
    bench.run(0.05, (0.5, 0.0), PULSE)
    bench.run(0.3, (0.5, 0.0), PULSE)
    bench.run(5.0, (0.5, 0.0))
    assert bench.c.safety.armed and not bench.c.safety.watchdog_tripped
    assert bench.c.forward_delay_s is not None and bench.c.forward_delay_s > 0.9
    assert bench.c.safety.watchdog.stale == 0
