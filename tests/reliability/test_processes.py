"""Reliability test 2 (docs/reliability.md): the station SIGKILLed while driving, as real
processes (``python -m station``, ``python -m vehicle_agent.cli``). Tests 9 and 11, also on
real processes, are in ``test_flood.py`` and ``test_sigterm.py``: each file runs on its own
test worker."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np

from tests.reliability.helpers import (
    DECEL,
    PLANT_SETTLE_S,
    STOPPED_MPS,
    WATCHDOG_S,
    Tap,
    stop_time,
    wait_speed,
)
from tests.reliability.procs import Station, Throttle
from tests.station.live import Proc, wait_until

TRIES = 20
THROTTLE = 2.0 / 7.5


def test_2_station_killed_mid_drive(car: tuple[str, Proc, Tap], tmp_path: Path) -> None:
    """2. The station SIGKILLed while driving, 20 times: the car stands still within
    ``watchdog_s`` + braking time of the last command, latched; the next station (already
    running: it starts once the one before has the car, and observes until then) takes over
    and does not move the car, though its operator pushes the throttle, until it is armed."""
    endpoint, _, tap = car
    times: list[float] = []
    nxt = Station(endpoint, tmp_path)
    st: Station | None = None
    killed = 0  # the session of the station killed last (0: none yet)
    try:
        for i in range(TRIES):
            st = nxt.wait_ready()
            with st.client() as c:
                session = c.get("/api/state").json()["control"]["session"]
                assert session != killed
                c.patch("/api/config", json={"mode": "raw"})
                thr = Throttle(st, THROTTLE)
                # until the car acts on this station's commands and the station knows it owns
                # the car, then 0.3 s more: no motion
                t_on = time.monotonic()
                wait_until(
                    lambda t=t_on, s=session: any(
                        x.fb.session == s and x.fb.ack_seq > 0 for x in tap.since(t)
                    ),
                    5,
                    "takeover",
                )
                if i + 1 < TRIES:
                    nxt = Station(endpoint, tmp_path)  # boots while this one drives
                wait_until(
                    lambda: c.get("/api/state").json()["control"]["role"] == "owner", 5, "owner"
                )
                time.sleep(0.3)
                assert all(abs(x.fb.y_r[0]) < STOPPED_MPS for x in tap.since(t_on)), "moved"
                assert not tap.latest().armed  # type: ignore[union-attr]
                thr.arm_through_neutral(c)
                wait_speed(tap, 0.9 * 2.0)
            t_kill = time.monotonic()
            st.proc.p.send_signal(signal.SIGKILL)
            st.proc.p.wait(5)
            killed = session
            thr.close()
            wait_until(lambda: abs(tap.speed()) < STOPPED_MPS, 5, "the car to stop")
            time.sleep(0.1)
            dt, v0, _ = stop_time(tap.since(t_kill - 0.3), t_kill)
            bound = WATCHDOG_S + v0 / DECEL + PLANT_SETTLE_S
            assert dt <= bound, (i, dt, bound)
            assert tap.latest().watchdog_tripped  # type: ignore[union-attr]
            times.append(dt)
    finally:
        # a failed try leaves the station it drove with alive: it would go on commanding the
        # module's car through the reruns
        for station in (st, nxt):
            if station is not None:
                station.proc.close()
    print(
        f"\n[2] SIGKILL: stop after the last command {1000 * np.median(times):.0f} ms median, "
        f"{1000 * max(times):.0f} ms max; next station never moved the car before arming; "
        f"{TRIES}/{TRIES}"
    )
