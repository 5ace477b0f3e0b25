"""Scheduling for the control loops: a real-time priority for the loop thread, the GIL switch
interval, and a frozen start-up heap.

Three things delay a Python control loop's tick on a busy machine, and none is the loop's own
work:

- **The CPU.** Other processes (a browser, a flood of requests, a test suite) are runnable when
  the loop's sleep ends. A ``SCHED_FIFO`` loop thread preempts every normal thread at once.
  Linux keeps 5 % of each second for normal threads (``sched_rt_runtime_us``), so a runaway
  loop cannot lock the machine; the loop sleeps most of each period anyway.
- **The GIL.** A thread that wakes needs the interpreter lock; the thread holding it (the REST
  server, viser, a zenoh callback) gives it up only after ``sys.getswitchinterval()``, 5 ms by
  default: a whole period at 200 Hz. The interval is read by the thread that *waits*, so the
  loop sets it twice per tick: short while it sleeps (0.2 ms, ``switch_interval_s``), so its
  own wake-up takes the lock within a twenty-fifth of a period, and long while it runs a tick
  (5 ms, ``tick_switch_interval_s``), so a zenoh callback or a request arriving mid-tick waits
  for the tick to end instead of cutting it into 0.2 ms slices. A short interval throughout
  meets the jitter goal but stretches each tick, its hand-off to zenoh and its CPU time (the
  live benchmark: added latency p50 0.45 against 0.27 ms, docs/performance.md).
- **The garbage collector.** A cyclic collection holds the GIL while it scans, and after
  start-up the heap holds the imports of numpy, FastAPI, pydantic and zenoh (65 000 objects
  in the station). :func:`freeze_heap` moves everything alive once start-up is done into the
  permanent generation (``gc.freeze``), so later collections scan only what the running
  process allocates (a gen-1 collection with the station's modules loaded: 0.17 ms before,
  0.13 ms after; a small gain, kept because it costs nothing once running).

:func:`freeze_heap` runs once start-up is done (before the loop starts); the loop thread itself
takes its priority (:func:`make_current_thread_realtime`) and sets the switch interval, from
its first sleep on (``FixedRateLoop(priority=..., switch_intervals=...)``). Without the privilege
(``CAP_SYS_NICE``, an rtprio limit, or a container that drops it) the loop runs at normal
priority and says so once in the log: slower, never broken.
"""

from __future__ import annotations

import gc
import logging
import os

log = logging.getLogger(__name__)

MAX_PRIORITY = 99
"""Highest ``SCHED_FIFO`` priority on Linux."""


def check_switch_interval(interval_s: float) -> None:
    if not 0 < interval_s <= 0.1:
        raise ValueError(f"require 0 < interval_s <= 0.1, got {interval_s!r}")


def check_priority(priority: int) -> None:
    if not 0 <= priority <= MAX_PRIORITY:
        raise ValueError(f"require 0 <= priority <= {MAX_PRIORITY}, got {priority!r}")


def freeze_heap() -> int:
    """Collect once, then exempt every object alive now from later collections (``gc.freeze``);
    returns how many objects were frozen. For the end of a process's start-up."""
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


def make_current_thread_realtime(priority: int) -> bool:
    """Put the calling thread under ``SCHED_FIFO`` at ``priority`` (1..99); 0 leaves it alone.

    Returns whether the thread now runs real-time. Refusal by the OS (no privilege) is logged as
    a warning and returns False; a priority outside 0..99 is the caller's error (ValueError).
    """
    check_priority(priority)
    if priority == 0:
        return False
    if not hasattr(os, "sched_setscheduler"):
        log.warning("no SCHED_FIFO on this platform: the loop runs at normal priority")
        return False
    try:
        # pid 0 is the calling thread on Linux (each thread is its own task)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        log.warning(
            "real-time priority %d refused (%s): the loop runs at normal priority; "
            "grant CAP_SYS_NICE or an rtprio limit, or set the priority to 0 to silence this",
            priority,
            e.strerror or e,
        )
        return False
    return True


def current_thread_policy() -> str:
    """The calling thread's scheduling policy, e.g. ``"SCHED_FIFO/20"`` or ``"SCHED_OTHER"``."""
    if not hasattr(os, "sched_getscheduler"):
        return "unknown"
    policy = os.sched_getscheduler(0)
    if policy == os.SCHED_FIFO:
        return f"SCHED_FIFO/{os.sched_getparam(0).sched_priority}"
    return {os.SCHED_OTHER: "SCHED_OTHER", os.SCHED_RR: "SCHED_RR"}.get(policy, str(policy))
