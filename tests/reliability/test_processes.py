"""Reliability tests 2, 9 and 11 (docs/reliability.md): the station killed, flooded and
terminated, as real processes (``python -m station``, ``python -m vehicle_agent.cli``)."""

from __future__ import annotations

import asyncio
import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import psutil
import pytest
from websockets.sync.client import connect

from tests.reliability.helpers import (
    DECEL,
    PLANT_SETTLE_S,
    STOPPED_MPS,
    TOKEN,
    WATCHDOG_S,
    Tap,
    stop_time,
    wait_speed,
)
from tests.reliability.procs import Station, Throttle, vehicle, wait_exit
from tests.station.live import Proc, free_port, wait_until

TRIES = 20
THROTTLE = 2.0 / 7.5


@pytest.fixture(scope="module")
def car() -> Iterator[tuple[str, Proc, Tap]]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    v = vehicle(endpoint)
    try:
        wait_until(lambda: "ready" in v.output or v.p.poll() is not None, 30, "the agent")
        tap = Tap(endpoint)
        yield endpoint, v, tap
        tap.close()
    finally:
        v.close()


def test_2_station_killed_mid_drive(car: tuple[str, Proc, Tap], tmp_path: Path) -> None:
    """2. The station SIGKILLed while driving, 20 times: the car stands still within
    ``watchdog_s`` + braking time of the last command, latched; the next station (already
    running) takes over and does not move the car, though its operator pushes the throttle,
    until it is armed."""
    endpoint, _, tap = car
    times, boots = [], []
    nxt = Station(endpoint, tmp_path)
    try:
        for i in range(TRIES):
            # one station at a time: a second one would compete for the vehicle's session
            t_boot = time.monotonic()
            st = nxt.wait_ready()
            boots.append(time.monotonic() - t_boot)
            with st.client() as c:
                c.patch("/api/config", json={"mode": "raw"})
                thr = Throttle(st, THROTTLE)
                # until this station's session is the vehicle's, then 0.3 s more: no motion
                t_on = time.monotonic()
                wait_until(
                    lambda t=t_on: any(x.fb.ack_seq > 0 for x in tap.since(t)), 5, "takeover"
                )
                time.sleep(0.3)
                assert all(abs(x.fb.y_r[0]) < STOPPED_MPS for x in tap.since(t_on)), "moved"
                assert not tap.latest().armed  # type: ignore[union-attr]
                assert c.post("/api/arm").status_code == 200
                wait_speed(tap, 0.9 * 2.0)
            t_kill = time.monotonic()
            st.proc.p.send_signal(signal.SIGKILL)
            st.proc.p.wait(5)
            thr.close()
            if i + 1 < TRIES:
                nxt = Station(endpoint, tmp_path)
            wait_until(lambda: abs(tap.speed()) < STOPPED_MPS, 5, "the car to stop")
            time.sleep(0.1)
            dt, v0, _ = stop_time(tap.since(t_kill - 0.3), t_kill)
            bound = WATCHDOG_S + v0 / DECEL + PLANT_SETTLE_S
            assert dt <= bound, (i, dt, bound)
            assert tap.latest().watchdog_tripped  # type: ignore[union-attr]
            times.append(dt)
    finally:
        nxt.proc.close()
    print(
        f"\n[2] SIGKILL: stop after the last command {1000 * np.median(times):.0f} ms median, "
        f"{1000 * max(times):.0f} ms max; next station never moved the car before arming; "
        f"{TRIES}/{TRIES}"
    )


def _jitter_ms(tap: Tap, t0: float, t1: float) -> np.ndarray:
    with tap.lock:
        stamps = np.array([c.stamp_s for t, c in tap.commands if t0 <= t <= t1])
    d = np.diff(stamps)
    return np.abs(d - 0.005) * 1000


WATCHDOG_MARGIN_MS = 150.0
"""Half the vehicle's default watchdog: a loop tick later than this would put the car at risk."""


def test_9_flood_and_slow_websocket_leave_the_loop_alone(
    car: tuple[str, Proc, Tap], tmp_path: Path
) -> None:
    """9. A REST flood for 5 s (loopback) and a telemetry client that reads once a second: every
    request is answered, the operator loop never stalls near the car's watchdog, and the station's
    memory stays flat. The issue's timing goal (jitter p99 rising by under 1 ms at 1000 req/s) is
    a speed goal: it is measured and reported (printed here, and in docs/reliability.md and
    docs/performance.md), not asserted by a timed test on a shared machine."""
    endpoint, _, tap = car
    st = Station(endpoint, tmp_path).wait_ready()
    try:
        proc = psutil.Process(st.proc.p.pid)
        time.sleep(2.0)
        t0 = time.monotonic()
        time.sleep(3.0)
        base = _jitter_ms(tap, t0, time.monotonic())
        rss0 = proc.memory_info().rss
        slow = connect(f"{st.ws}/ws/telemetry?token={TOKEN}")
        stop = threading.Event()
        sent = [0, 0]

        def reader() -> None:
            while not stop.wait(1.0):
                try:
                    slow.recv(timeout=0.5)
                except Exception:  # dropped as a slow client: that is the design
                    return

        def flood(k: int) -> None:
            """Paced at 500 requests/s per thread over 8 concurrent connections (asyncio)."""

            async def main() -> None:
                paths = ["/api/health", "/api/state", "/api/config", "/api/faults"]
                async with httpx.AsyncClient(base_url=st.url, timeout=5) as c:
                    t_next = time.monotonic()
                    n = 0
                    pending: set[asyncio.Task[httpx.Response]] = set()
                    while not stop.is_set():
                        t_next += 1 / 500
                        delay = t_next - time.monotonic()
                        if delay > 0:
                            await asyncio.sleep(delay)
                        if len(pending) >= 8:
                            done, pending = await asyncio.wait(
                                pending, return_when=asyncio.FIRST_COMPLETED
                            )
                            for d in done:
                                assert d.result().status_code == 200
                                sent[k] += 1
                        pending.add(asyncio.create_task(c.get(paths[n % 4])))
                        n += 1
                    for d in await asyncio.gather(*pending):
                        assert d.status_code == 200
                        sent[k] += 1

            asyncio.run(main())

        threads = [threading.Thread(target=reader)] + [
            threading.Thread(target=flood, args=(k,)) for k in range(2)
        ]
        for t in threads:
            t.start()
        t1 = time.monotonic()
        time.sleep(5.0)
        stop.set()
        t2 = time.monotonic()
        for t in threads:
            t.join(10)
        loaded = _jitter_ms(tap, t1 + 0.5, t2)
        rss1 = proc.memory_info().rss
        rate = sum(sent) / (t2 - t1)
        p99_0, p99_1 = np.percentile(base, 99), np.percentile(loaded, 99)
        print(
            f"\n[9] {rate:.0f} req/s for {t2 - t1:.1f} s: loop jitter p99 {p99_0:.2f} -> "
            f"{p99_1:.2f} ms; station RSS {rss0 / 2**20:.1f} -> {rss1 / 2**20:.1f} MiB"
        )
        assert sum(sent) > 0
        # the loop went on: no tick came late enough to starve the car's 0.3 s watchdog
        assert float(np.max(loaded)) < WATCHDOG_MARGIN_MS, float(np.max(loaded))
        assert rss1 - rss0 < 20 * 2**20, (rss0, rss1)
        slow.close()
    finally:
        st.proc.close()


def test_11_sigterm_with_clients_attached(tmp_path: Path) -> None:
    """11. SIGTERM to both processes with telemetry and input WebSockets, a viser client and a
    zenoh subscriber attached, 20 times: both exit within 5 s, the station's stop command (an
    e-stop) is on the wire before its session closes, and the vehicle stops its backend before
    closing zenoh."""
    exits: list[float] = []

    def pair() -> tuple[str, Proc, Station]:
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        return endpoint, vehicle(endpoint), Station(endpoint, tmp_path, viser=True)

    nxt = pair()
    for i in range(TRIES):
        endpoint, v, st = nxt
        try:
            wait_until(lambda v=v: "ready" in v.output, 30, "the agent")
            st.wait_ready()
            if i + 1 < TRIES:
                nxt = pair()
            tap = Tap(endpoint)
            tele = connect(f"{st.ws}/ws/telemetry?token={TOKEN}")
            thr = Throttle(st, 0.1)
            viewer = connect(f"ws://127.0.0.1:{st.viser_port}")
            with st.client() as c:
                c.post("/api/arm")
            wait_until(lambda tap=tap: tap.speed() > 0.2, 10, "the car to move")
            tele.recv(timeout=2)
            t_term = time.monotonic()
            st.proc.p.send_signal(signal.SIGTERM)
            v.p.send_signal(signal.SIGTERM)
            ts, tv = wait_exit(st.proc, 5), wait_exit(v, 5)
            exits.append(max(ts, tv))
            with tap.lock:
                estops = [t for t, cmd in tap.commands if t >= t_term and cmd.estop]
            assert estops, f"try {i}: no e-stop command on the wire"
            out = v.output
            assert out.index("stop command sent") < out.index("zenoh undeclared and closed")
            # uvicorn re-raises the captured SIGTERM after its graceful shutdown: -15 is clean
            assert v.p.returncode == 0 and st.proc.p.returncode in (0, -signal.SIGTERM), (
                st.proc.output,
                out,
            )
            for ws in (tele, viewer):
                with contextlib.suppress(Exception):  # the server is gone
                    ws.close()
            thr.close()
            tap.close()
        finally:
            v.close()
            st.proc.close()
    print(
        f"\n[11] SIGTERM with clients: both exited after {max(exits):.2f} s at most "
        f"(median {np.median(exits):.2f} s), e-stop on the wire first, {TRIES}/{TRIES}"
    )
