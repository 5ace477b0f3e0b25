"""Reliability tests 1, 3, 4, 5 and 6 (docs/reliability.md): faults injected through
``POST /api/faults`` into a real station and a real vehicle agent."""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from tests.reliability.conftest import System
from tests.reliability.helpers import (
    DECEL,
    PLANT_SETTLE_S,
    STOPPED_MPS,
    WATCHDOG_S,
    Constant,
    Tap,
    arm_through_neutral,
    state,
    stop_time,
    trip_context,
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
    assert c.post("/api/arm").status_code == 200
    # the tests' operator is put on after the arm: an arm holds the car until the input has
    # been neutral, which a constant source never is
    s.station.runtime.switch_input(src, wait_for_neutral=False)
    return src


def _armed_at_the_car(tap: Tap) -> Callable[[], bool]:
    def armed() -> bool:
        fb = tap.latest()
        return fb is not None and fb.armed and not fb.watchdog_tripped

    return armed


def test_1_outage_stops_the_car_latched_until_armed(sys_: System) -> None:
    """1. A 2 s outage (both directions) mid-drive, 20 times: the car stands still within
    ``watchdog_s`` + braking time of the last command it got, the watchdog latches, and when the
    link returns the car does not move until the operator arms again."""
    s, c, tap = sys_, sys_.api, sys_.tap
    src = _drive(s, V_DRIVE / V_MAX)
    times, margins = [], []
    for _ in range(TRIES):
        arm_through_neutral(c, s.station.runtime, src)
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


def _vehicle_status(s: System, newer_than: float) -> dict[str, Any]:
    """The vehicle's status (its counters) once one stamped after ``newer_than`` arrived."""
    rt = s.station.runtime
    wait_until(lambda: rt.link.status_at > newer_than, 3, "a fresh vehicle status")
    st = rt.link.status
    assert st is not None
    return st


def test_3_duplication_and_reordering_never_apply_a_stale_or_duplicate_command(
    sys_: System,
) -> None:
    """3. 10 % duplication and 50 ms jitter with reordering on both directions while driving:
    the vehicle acts on commands in strictly increasing order only, and its duplicate counter
    rises by exactly the duplicates injected (same on the station's side)."""
    s, c, tap = sys_, sys_.api, sys_.tap
    assert c.patch("/api/config", json={"delay_s": 0.15, "jitter_s": 0.05}).status_code == 200
    _drive(s, 1.0 / V_MAX)
    time.sleep(1.0)  # the delay ramp has settled
    before = _vehicle_status(s, time.monotonic())
    ctl = s.station.runtime.controller
    back_dup0, back_inj0 = ctl.back.counters.duplicate, ctl.faults.counters.duplicate
    t0 = time.monotonic()
    for body in (
        {"kind": "duplicate", "probability": 0.1},
        {"kind": "reorder", "probability": 0.2, "max_extra_s": 0.05},
    ):
        assert c.post("/api/faults", json=body).status_code == 201
    time.sleep(4.0)
    c.delete("/api/faults")
    t1 = time.monotonic()
    time.sleep(0.5)  # everything in flight has landed
    after = _vehicle_status(s, time.monotonic())
    fb = [x.fb for x in tap.since(t0) if x.t <= t1 + 0.4]
    acks = [f.ack_seq for f in fb]
    changes = [b - a for a, b in itertools.pairwise(acks) if b != a]
    assert changes and min(changes) > 0, "a command older than the one acted on was applied"
    assert not any(f.watchdog_tripped for f in fb), trip_context(tap, t0)
    inj = after["faults"]["injected"]["duplicate"] - before["faults"]["injected"]["duplicate"]
    dup = after["dropped"]["duplicate"] - before["dropped"]["duplicate"]
    stale = after["dropped"]["stale"] - before["dropped"]["stale"]
    reordered = after["faults"]["injected"]["reorder"] - before["faults"]["injected"]["reorder"]
    assert inj > 50 and dup == inj, (inj, dup)
    back_inj = ctl.faults.counters.duplicate - back_inj0
    assert back_inj > 50 and ctl.back.counters.duplicate - back_dup0 == back_inj
    print(
        f"\n[3] forward: {inj} duplicates injected, {dup} dropped as duplicates; {reordered} "
        f"reordered, {stale} dropped as stale; back: {back_inj} injected = dropped; acted-on "
        "sequence strictly increasing"
    )


def test_4_loss_no_trip_at_5_percent_passive_with_the_guard_and_no_growing_oscillation(
    sys_: System,
) -> None:
    """4. Loss of 5 % and 20 % (with 20 ms jitter, wave+predictors, energy guard on): no
    watchdog trip at 5 % (nor at 20 %), the passivity observer's terminal energy never negative,
    and the speed's oscillation does not grow."""
    s, c, tap = sys_, sys_.api, sys_.tap
    rt = s.station.runtime
    report = []
    for loss in (0.05, 0.2):
        body = {"delay_s": 0.1, "jitter_s": 0.02, "loss": loss, "energy_guard": True}
        assert c.patch("/api/config", json=body).status_code == 200
        snaps: list[Any] = []
        rt.listeners.append(snaps.append)
        try:
            _drive(s, 2.0 / V_MAX, mode="wave+predictors")
            # the window opens once the arm has reached the car (0.1 s away): a latch left by
            # an earlier try or test is cleared only then
            wait_until(_armed_at_the_car(tap), 5, "the arm to reach the car")
            t0 = time.monotonic()
            time.sleep(4.0)
        finally:
            rt.listeners.remove(snaps.append)
        fb = [x for x in tap.since(t0)]
        assert not any(x.fb.watchdog_tripped for x in fb), (
            f"watchdog tripped at {loss}: {trip_context(tap, t0)}"
        )
        terminal = min(min(x.terminal_energy) for x in snaps)
        channel = min(min(x.channel_energy) for x in snaps)
        assert terminal >= -1e-9, terminal
        v = np.array([x.fb.y_r[0] for x in fb])
        t = np.array([x.fb.stamp_s for x in fb]) - fb[0].fb.stamp_s
        early = np.ptp(v[(t > 1.5) & (t < 2.5)])
        late = np.ptp(v[t > 3.0])
        assert late <= early + 0.05, (early, late)
        report.append(
            f"loss {loss:.0%}: no trip, min terminal energy {terminal:.2e}, min channel energy "
            f"{channel:.2e}, speed ripple {early:.3f} -> {late:.3f} m/s"
        )
        c.post("/api/disarm")
        wait_until(lambda: abs(tap.speed()) < 0.02, 10, "the car to stop")
    print("\n[4] " + "; ".join(report))


@pytest.mark.parametrize("offset", [2.0, -2.0])
def test_5_clock_offset_leaves_delays_and_staleness_unchanged(sys_: System, offset: float) -> None:
    """5. The vehicle's clock 2 s ahead (or behind) of the station's: once the station's
    estimate has converged, the measured one-way delays are within 2 ms of the true ones, and no
    command is stale or lost while driving."""
    s, c, tap = sys_, sys_.api, sys_.tap
    rt = s.station.runtime
    assert c.patch("/api/config", json={"delay_s": 0.1, "delay_back_s": 0.05}).status_code == 200
    body = {"kind": "clock_offset", "side": "vehicle", "offset_s": offset}
    assert c.post("/api/faults", json=body).status_code == 201
    wait_until(
        lambda: abs((rt.controller.clock_offset() or 0.0) - offset) < 0.002, 5, "the estimate"
    )
    time.sleep(2.5)  # commands mapped before the estimate converged have all landed
    before = _vehicle_status(s, time.monotonic())
    pairs: list[tuple[Any, Any]] = []

    def grab(snap: Any) -> None:
        pairs.append((snap, rt.controller.feedback))

    rt.listeners.append(grab)
    try:
        _drive(s, 1.0 / V_MAX)
        t0 = time.monotonic()
        time.sleep(2.0)
    finally:
        rt.listeners.remove(grab)
    after = _vehicle_status(s, time.monotonic())
    fb = [x.fb for x in tap.since(t0) if x.fb.has_ack]
    fwd_err = [abs(f.forward_delay_s - ((f.stamp_s - offset) - f.ack_stamp_s)) for f in fb]
    back_err = [
        abs(snap.measured.delay_back_s - (snap.t - (f.stamp_s - offset)))
        for snap, f in pairs
        if f is not None and snap.measured.delay_back_s is not None
    ]
    assert max(fwd_err) <= 0.002 and max(back_err) <= 0.002, (max(fwd_err), max(back_err))
    fwd = np.median([f.forward_delay_s for f in fb])
    assert abs(fwd - 0.1) < 0.003
    for k in ("stale", "duplicate", "lost"):
        assert after["dropped"][k] == before["dropped"][k], k
    assert not any(f.watchdog_tripped for f in fb), trip_context(tap, t0)
    print(
        f"\n[5] offset {offset:+.0f} s: estimate {rt.controller.clock_offset():+.4f} s; "
        f"forward delay error max {1000 * max(fwd_err):.2f} ms, back {1000 * max(back_err):.2f}"
        f" ms; median forward {1000 * fwd:.1f} ms; no stale, duplicate or lost commands"
    )


def test_6_delay_and_b_changes_while_driving_keep_the_actuator_within_its_limit(
    sys_: System,
) -> None:
    """6. Delay (ramped config change and an unramped delay step fault) and ``b`` changed over
    REST while driving: the speed never changes faster than the acceleration limit."""
    s, c, tap = sys_, sys_.api, sys_.tap
    _drive(s, 2.0 / V_MAX, mode="wave+predictors")
    wait_speed(tap, 1.0)
    t0 = time.monotonic()
    for body in (
        {"delay_s": 0.3},
        {"b": {"speed": 12.0}},
        {"delay_s": 0.05},
        {"b": {"speed": 4.0, "steering": 8.0}},
    ):
        assert c.patch("/api/config", json=body).status_code == 200
        time.sleep(0.6)
    r = c.post("/api/faults", json={"kind": "delay_step", "step_s": 0.2, "duration_s": 1.0})
    assert r.status_code == 201
    time.sleep(1.5)
    fb = [x.fb for x in tap.since(t0)]
    # feedback k+1 carries the measurement after tick k's step, whose dt is stamp_k - stamp_k-1
    accel = [
        abs(c_.y_r[0] - b.y_r[0]) / (b.stamp_s - a.stamp_s)
        for a, b, c_ in zip(fb, fb[1:], fb[2:], strict=False)
        if b.stamp_s > a.stamp_s and c_.seq == b.seq + 1 == a.seq + 2
    ]
    max_accel = 10.0  # the agent's max_accel default, m/s²
    assert max(accel) <= max_accel * 1.02, max(accel)
    assert not any(f.watchdog_tripped for f in fb), trip_context(tap, t0)
    print(
        f"\n[6] largest speed rate while changing delay and b: {max(accel):.2f} m/s² "
        f"(limit {max_accel:g})"
    )
