"""Reliability test 9 (docs/reliability.md): the station flooded with REST requests and a slow
WebSocket client, as real processes (``python -m station``, ``python -m vehicle_agent.cli``)."""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import psutil
from websockets.sync.client import connect

from teleop_bench.flood import command as flood_command
from tests.reliability.helpers import TOKEN, Tap, cpu_steal
from tests.reliability.procs import Station
from tests.station.live import Proc


def _jitter_ms(tap: Tap, t0: float, t1: float) -> np.ndarray:
    stamps = np.array([c.stamp_s for t, c in tap.commands_since(t0) if t <= t1])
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
