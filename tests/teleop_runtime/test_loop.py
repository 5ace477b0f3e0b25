"""The fixed-rate loop and its scheduling (teleop_runtime.loop, teleop_runtime.realtime)."""

from __future__ import annotations

import itertools
import logging
import math
import os
import sys
import threading
import time

import pytest

from teleop_runtime import realtime
from teleop_runtime.loop import FixedRateLoop
from teleop_runtime.realtime import make_current_thread_realtime


def _run(loop: FixedRateLoop, seconds: float) -> None:
    loop.start()
    time.sleep(seconds)
    assert loop.stop()


def test_deadlines_count_from_the_start_so_the_loop_does_not_drift() -> None:
    starts: list[float] = []
    loop = FixedRateLoop(0.01, starts.append)
    _run(loop, 0.5)
    # k ticks span (k - 1) periods from the first, whatever each sleep overshot
    span = starts[-1] - starts[0]
    assert abs(span - (len(starts) - 1) * 0.01) < 0.01
    assert loop.overruns == 0


def test_a_late_tick_skips_the_missed_deadlines_instead_of_bursting() -> None:
    starts: list[float] = []

    def step(now: float) -> None:
        starts.append(now)
        if len(starts) == 3:
            time.sleep(0.055)  # five and a half periods

    loop = FixedRateLoop(0.01, step)
    _run(loop, 0.3)
    assert loop.overruns >= 4  # the deadlines at +1..+4 periods; +5 runs late, at once
    # which period of the loop's grid each tick started in: a catch-up burst would run the
    # missed ticks back to back, several in one period; the late one runs at once, then the
    # loop is back on its grid, one tick a period (how late the long tick ends, which moves
    # the gap after it, does not matter)
    slots = [math.floor((t - loop._t0) / 0.01) for t in starts]
    assert all(b > a for a, b in itertools.pairwise(slots)), slots
    assert slots[3] >= 7  # the late tick: after the five and a half periods of the long one


def test_the_loop_thread_runs_sched_fifo_at_the_priority_asked() -> None:
    loop = FixedRateLoop(0.01, lambda now: None, priority=7)
    _run(loop, 0.05)
    if os.geteuid() != 0:
        pytest.fail("this machine runs the suite as root; SCHED_FIFO needs the privilege")
    assert loop.policy == "SCHED_FIFO/7"
    # only the loop's thread: the caller keeps normal scheduling
    assert realtime.current_thread_policy() == "SCHED_OTHER"


def test_priority_zero_keeps_normal_scheduling() -> None:
    loop = FixedRateLoop(0.01, lambda now: None, priority=0)
    _run(loop, 0.05)
    assert loop.policy == "SCHED_OTHER"


def test_a_refused_priority_is_logged_and_the_loop_runs_normally(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def refuse(pid: int, policy: int, param: os.sched_param) -> None:
        raise PermissionError(1, "Operation not permitted")

    # the OS boundary: what sched_setscheduler does without CAP_SYS_NICE
    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    # a process started in this interpreter earlier may have set the root logger's level higher
    caplog.set_level(logging.WARNING)
    ticks: list[float] = []
    loop = FixedRateLoop(0.01, ticks.append, priority=20)
    _run(loop, 0.1)
    assert loop.policy == "SCHED_OTHER"
    assert len(ticks) >= 5
    assert "real-time priority 20 refused" in caplog.text


@pytest.mark.parametrize("priority", [-1, 100])
def test_a_priority_outside_0_99_is_refused(priority: int) -> None:
    with pytest.raises(ValueError, match="priority"):
        FixedRateLoop(0.01, lambda now: None, priority=priority)
    with pytest.raises(ValueError, match="priority"):
        make_current_thread_realtime(priority)


def test_switch_interval_is_applied_and_checked() -> None:
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.005)
        loop = FixedRateLoop(0.01, lambda now: None, switch_intervals=(0.0002, 0.005))
        _run(loop, 0.05)
        assert sys.getswitchinterval() == pytest.approx(0.0002)
        for bad in (0.0, -1.0, 0.5, float("nan")):
            with pytest.raises(ValueError, match="interval_s"):
                FixedRateLoop(0.01, lambda now: None, switch_intervals=(bad, 0.005))
        assert sys.getswitchinterval() == pytest.approx(0.0002)
    finally:
        sys.setswitchinterval(before)


def test_stop_from_inside_the_step_does_not_deadlock() -> None:
    done = threading.Event()
    loop: FixedRateLoop

    def step(now: float) -> None:
        loop.stop()
        done.set()

    loop = FixedRateLoop(0.01, step)
    loop.start()
    assert done.wait(1.0)
    time.sleep(0.05)
    assert not loop.running


def test_the_loop_switches_the_gil_interval_around_each_tick() -> None:
    seen: list[float] = []
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.005)
        loop = FixedRateLoop(
            0.01, lambda now: seen.append(sys.getswitchinterval()), switch_intervals=(0.0002, 0.005)
        )
        _run(loop, 0.1)
        assert seen and all(v == pytest.approx(0.005) for v in seen)
        assert sys.getswitchinterval() == pytest.approx(0.0002)  # asleep, or stopped
        with pytest.raises(ValueError, match="interval_s"):
            FixedRateLoop(0.01, lambda now: None, switch_intervals=(0.0002, 0.0))
    finally:
        sys.setswitchinterval(before)


def test_freeze_heap_exempts_the_start_up_objects() -> None:
    import gc

    gc.unfreeze()  # the suite runs frozen (tests/conftest.py): count this call's objects only
    assert gc.get_freeze_count() == 0
    frozen = realtime.freeze_heap()  # and leaves the heap frozen again
    assert frozen > 1000 and gc.get_freeze_count() == frozen
    gc.collect()
    assert gc.get_freeze_count() == frozen  # a collection leaves frozen objects alone
