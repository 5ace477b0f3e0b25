"""Reliability tests 1, 3, 4, 5 and 6 (docs/reliability.md): faults injected through
``POST /api/faults`` into a real station and a real vehicle agent."""

from __future__ import annotations

import time

import numpy as np

from tests.reliability.conftest import System
from tests.reliability.helpers import (
    DECEL,
    PLANT_SETTLE_S,
    STOPPED_MPS,
    WATCHDOG_S,
    Constant,
    Tap,
    state,
    stop_time,
    wait_speed,
)
from tests.station.live import wait_until

V_DRIVE = 2.0
V_MAX = 7.5
TRIES = 20
OUTAGE_S = 2.0


def _ack(tap: Tap) -> int:
    fb = tap.latest()
    return -1 if fb is None else fb.ack_seq


def _drive(s: System, throttle: float, mode: str = "raw") -> Constant:
    c = s.api
    assert c.patch("/api/config", json={"mode": mode}).status_code == 200
    src = Constant(throttle)
    s.station.runtime.switch_input(src, wait_for_neutral=False)
    assert c.post("/api/arm").status_code == 200
    return src


def test_1_outage_stops_the_car_latched_until_armed(sys_: System) -> None:
    """1. A 2 s outage (both directions) mid-drive, 20 times: the car stands still within
    ``watchdog_s`` + braking time of the last command it got, the watchdog latches, and when the
    link returns the car does not move until the operator arms again."""
    s, c, tap = sys_, sys_.api, sys_.tap
    _drive(s, V_DRIVE / V_MAX)
    times, margins = [], []
    for _ in range(TRIES):
        c.post("/api/arm")
        wait_speed(tap, 0.9 * V_DRIVE)
        t_fault = time.monotonic()
        r = c.post("/api/faults", json={"kind": "outage", "duration_s": OUTAGE_S})
        assert r.status_code == 201, r.text
        assert state(c)["faults"]["active"][0]["kind"] == "outage"
        wait_until(lambda: not c.get("/api/faults").json()["active"], OUTAGE_S + 2, "the end")
        t_back = time.monotonic()
        during = [x for x in tap.since(t_fault - 0.3) if x.fb.stamp_s < t_fault + OUTAGE_S - 0.1]
        dt_stop, v0, _ = stop_time(during, t_fault)
        bound = WATCHDOG_S + v0 / DECEL + PLANT_SETTLE_S
        assert dt_stop <= bound, (dt_stop, bound)
        times.append(dt_stop)
        margins.append(bound - dt_stop)
        assert during[-1].fb.watchdog_tripped and not during[-1].fb.armed
        # the link is back (commands acted on again, still with ARM but no pulse): no motion
        seq0 = _ack(tap)
        wait_until(lambda s0=seq0: _ack(tap) != s0, 3, "commands to flow again")
        time.sleep(0.3)
        after = tap.since(t_back)
        assert after and all(abs(x.fb.y_r[0]) < STOPPED_MPS for x in after)
        assert all(x.fb.watchdog_tripped and not x.fb.armed for x in after[-10:])
        assert state(c)["vehicle_flags"]["watchdog_tripped"] is True
    print(
        f"\n[1] outage: stop after the last command {1000 * np.median(times):.0f} ms median, "
        f"{1000 * max(times):.0f} ms max, smallest margin to the bound "
        f"{1000 * min(margins):.0f} ms, {TRIES}/{TRIES}"
    )
