"""Reliability tests 2, 9 and 11 (docs/reliability.md): the station killed, flooded and
terminated, as real processes (``python -m station``, ``python -m vehicle_agent.cli``)."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import psutil
import pytest
from websockets.sync.client import connect

from teleop_bench.flood import command as flood_command
from tests.reliability.helpers import (
    DECEL,
    PLANT_SETTLE_S,
    STOPPED_MPS,
    TOKEN,
    WATCHDOG_S,
    Tap,
    cpu_steal,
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
                thr.arm_through_neutral(c)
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


FLOOD_RATE = 1000.0
FLOOD_S = 5.0
WATCHDOG_MARGIN_MS = 150.0
"""Half the vehicle's default watchdog: a loop tick later than this would put the car at risk."""


def test_9_flood_and_slow_websocket_leave_the_loop_alone(
    car: tuple[str, Proc, Tap], tmp_path: Path
) -> None:
    """9. A flood of 1000 REST requests per second for 5 s (loopback, its own process, 4
    keep-alive connections) and a telemetry client that reads once a second: every request is
    answered 200 (at no less than a quarter of the asked rate), the operator loop never stalls
    near the car's watchdog, and the station's memory stays flat. The jitter p99 before and
    during the flood is printed; the "rises by under 1 ms" goal is a speed goal, measured by
    ``teleop-bench live --flood 1000`` (docs/performance.md), not by a timed test."""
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

        def reader() -> None:
            while not stop.wait(1.0):
                try:
                    slow.recv(timeout=0.5)
                except Exception:  # dropped as a slow client: that is the design
                    return

        slow_reader = threading.Thread(target=reader)
        slow_reader.start()
        steal0 = cpu_steal()
        t1 = time.monotonic()
        flood = subprocess.run(
            flood_command(st.url, FLOOD_RATE, FLOOD_S),
            capture_output=True, text=True, timeout=FLOOD_S + 30, check=True,
        )  # fmt: skip
        t2 = time.monotonic()
        steal = (cpu_steal() - steal0) / (t2 - t1)
        stop.set()
        slow_reader.join(10)
        result = json.loads(flood.stdout)
        loaded = _jitter_ms(tap, t1 + 0.5, t2)
        rss1 = proc.memory_info().rss
        p99_0, p99_1 = np.percentile(base, 99), np.percentile(loaded, 99)
        print(
            f"\n[9] {result['rate']:.0f} req/s for {FLOOD_S:.0f} s: loop jitter p99 "
            f"{p99_0:.2f} -> {p99_1:.2f} ms (max {np.max(loaded):.2f} ms); station RSS "
            f"{rss0 / 2**20:.1f} -> {rss1 / 2**20:.1f} MiB; CPU stolen by the host "
            f"{100 * steal:.1f} % of a core"
        )
        assert result["status"] == {"200": result["sent"]}, result
        # each connection waits for its answer, so the rate reached is what the station could
        # serve beside its loop: 999-1000/s on a quiet host, down to ~300/s when the host takes
        # the VM's CPU; a quarter is still five times the dashboard's own telemetry rate
        assert result["rate"] > 0.25 * FLOOD_RATE, result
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
            tele = connect(f"{st.ws}/ws/telemetry?token={TOKEN}", close_timeout=0.5)
            thr = Throttle(st, 0.1)
            viewer = connect(f"ws://127.0.0.1:{st.viser_port}", close_timeout=0.5)
            with st.client() as c:
                thr.arm_through_neutral(c)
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
                # the server is gone: no closing handshake to wait for (close_timeout above)
                with contextlib.suppress(Exception):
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
