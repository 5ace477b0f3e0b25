"""``teleop-bench floor [--duration S] [--rate HZ] [--json F]``: what the transport alone costs.

Two processes, zenoh peers on loopback as the station and the car are, exchange the live
traffic and nothing else: each ticks a fixed-rate loop scheduled as the live loops are
(:func:`teleop_runtime.loop.control_loop` with the default settings) that publishes, with the
control QoS, one payload of the size that end sends (the station a command, the car a
feedback, :func:`teleop_core.wire.encoded_size`), stamped with the monotonic clock just before
its ``put``, and each subscribes to the other's with a callback that only takes the sample's
age. No control law, no REST server, no status.

Figures (``--json``): per end, ``cpu_pct`` (process CPU time / wall time over the measured
window, 100 = one core), ``threads_pct`` (the same per thread, by name: the loop, zenoh's
callback thread and zenoh's own ``tx``/``rx``/``acc``/``net`` threads), ``received_per_s``,
``latency_ms`` (p50/p99/max of the received samples' age in the callback: the other end's
``put`` to this end's callback, one machine's clock) and the loop's ``overruns``.
``teleop-bench live`` measures the product's CPU per process at the same rate; the difference
is what the product adds over its transport (docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh

from teleop_bench.output import add_rate_and_json, json_path_ok, write_json
from teleop_core.wire import Kind, encoded_size
from teleop_runtime.argtypes import bounded_float
from teleop_runtime.closing import finish
from teleop_runtime.loop import control_loop
from teleop_runtime.settings import ZenohSettings
from teleop_runtime.zenoh_io import declare_control_publisher, zenoh_config

VEHICLE_ID = "car0"
SETTLE_S = 1.0
"""Time after both sessions are up before the window opens: the subscriptions reach the other
side and the loops reach their rate."""
LINGER_S = 2.0
"""Time each end goes on publishing after its window closed: the two processes start a moment
apart, and the other end's window must not see this one stop."""
ENDS = {"station": Kind.COMMAND, "vehicle": Kind.FEEDBACK}
"""Each end and the message it sends."""
STAMP = struct.Struct("<d")
"""The monotonic time just before the ``put``, at the start of each payload."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop-bench floor", description=__doc__.split("\n\n")[0].split(": ", 1)[1]
    )
    p.add_argument(
        "--duration",
        type=bounded_float("--duration", 1, 600, low_open=False),
        default=10.0,
        help="measured window, s (default 10)",
    )
    add_rate_and_json(p, "each end's publishing rate, Hz (the loop rate)")
    return p


def _thread_cpu(pid: int, tid: int, ticks: float) -> float:
    """One thread's CPU seconds: the kernel's scheduler clock (``schedstat``, nanoseconds) where
    the kernel keeps it, else ``ticks`` (``stat``'s user and system time, 10 ms clock ticks: a
    thread's share over a short window would be off by a tick's worth)."""
    try:
        return int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0]) * 1e-9
    except FileNotFoundError:
        return ticks


def thread_cpu_s(pid: int, names: dict[int, str]) -> dict[str, float]:
    """CPU seconds of each of process ``pid``'s threads so far, summed by name: ``names`` for
    the native thread ids given, else the kernel's name (zenoh names its threads ``tx-0``,
    ``rx-1``, ...; the Python threads zenoh calls back on are ``python``)."""
    out: dict[str, float] = {}
    for t in psutil.Process(pid).threads():
        try:
            name = names.get(t.id) or Path(f"/proc/{pid}/task/{t.id}/comm").read_text().strip()
            cpu = _thread_cpu(pid, t.id, t.user_time + t.system_time)
        except FileNotFoundError:  # the thread ended
            continue
        out[name] = out.get(name, 0.0) + cpu
    return out


def threads_pct(
    before: dict[str, float], after: dict[str, float], wall_s: float
) -> dict[str, float]:
    """Each thread name's share of a core between two :func:`thread_cpu_s` readings ``wall_s``
    apart, %; names that took no CPU are left out."""
    return {
        name: round(100.0 * (t - before.get(name, 0.0)) / wall_s, 2)
        for name, t in sorted(after.items())
        if t > before.get(name, 0.0)
    }


def peer(end: str, listen: str, connect: str, rate_hz: float, duration_s: float) -> dict[str, Any]:
    """One end: publish this end's message at ``rate_hz`` and count the other's, for
    :data:`SETTLE_S`, ``duration_s`` and :data:`LINGER_S`; returns this end's figures."""
    other = next(e for e in ENDS if e != end)
    pad = bytes(encoded_size(ENDS[end], VEHICLE_ID) - STAMP.size)
    ages: list[float] = []
    lock = threading.Lock()
    pid = os.getpid()
    names = {threading.get_native_id(): "main"}

    def on_sample(sample: zenoh.Sample) -> None:
        age = time.monotonic() - STAMP.unpack_from(sample.payload.to_bytes())[0]
        with lock:
            ages.append(age)

    loop_tid = [0]

    def step(_now: float) -> None:
        if not loop_tid[0]:
            loop_tid[0] = threading.get_native_id()
        pub.put(STAMP.pack(time.monotonic()) + pad)

    conf = zenoh_config("peer", [listen] if listen else [], [connect] if connect else [])
    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"floor/{other}", on_sample)
        pub = declare_control_publisher(session, f"floor/{end}")
        loop = control_loop(ZenohSettings(), 1.0 / rate_hz, step, _fail, "loop")
        loop.start()
        time.sleep(SETTLE_S)
        names[loop_tid[0]] = "loop"
        with lock:
            got0 = len(ages)
        cpu0, threads0, wall0 = time.process_time(), thread_cpu_s(pid, names), time.monotonic()
        time.sleep(duration_s)
        cpu1, threads1, wall1 = time.process_time(), thread_cpu_s(pid, names), time.monotonic()
        with lock:
            got1 = len(ages)
        time.sleep(LINGER_S)
        loop.stop()
        pub.undeclare()  # type: ignore[no-untyped-call]
        sub.undeclare()  # type: ignore[no-untyped-call]
    wall = wall1 - wall0
    threads = threads_pct(threads0, threads1, wall)
    window = np.asarray(ages[got0:got1]) * 1e3
    return {
        "end": end,
        "payload_bytes": STAMP.size + len(pad),
        "cpu_pct": 100.0 * (cpu1 - cpu0) / wall,
        "threads_pct": threads,
        "received_per_s": (got1 - got0) / wall,
        "ages_s": ages[got0:got1],
        "latency_ms": {
            q: float(np.percentile(window, n)) if window.size else float("nan")
            for q, n in (("p50", 50), ("p99", 99), ("max", 100))
        },
        "overruns": loop.overruns,
        "window_s": wall,
        "policy": loop.policy,
    }


def _fail(exc: BaseException) -> None:
    print(f"teleop-bench floor: the loop failed: {exc!r}", file=sys.stderr, flush=True)
    os._exit(1)


def measure(rate_hz: float, duration_s: float, keep_ages: bool = False) -> dict[str, Any]:
    """Both ends as processes of this interpreter; their figures and the machine's, and with
    ``keep_ages`` each end's received samples' ages (``ages_s``, s; the live bench's baseline)."""
    from teleop_bench.live import free_port, machine

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    argv = [sys.executable, "-m", "teleop_bench.floor", "--peer"]
    common = [str(rate_hz), str(duration_s)]
    procs = {
        "station": subprocess.Popen(
            [*argv, "station", endpoint, "", *common], stdout=subprocess.PIPE, text=True
        ),
        "vehicle": subprocess.Popen(
            [*argv, "vehicle", "", endpoint, *common], stdout=subprocess.PIPE, text=True
        ),
    }
    fig: dict[str, Any] = {"rate_hz": rate_hz, "duration_s": duration_s, "machine": machine()}
    try:
        for end, p in procs.items():
            out, _ = p.communicate(timeout=duration_s + 60)
            if p.returncode != 0:
                raise RuntimeError(f"the {end} end exited with {p.returncode}")
            fig[end] = json.loads(out.strip().splitlines()[-1])
            if not keep_ages:
                del fig[end]["ages_s"]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
    return fig


def report(fig: dict[str, Any]) -> list[str]:
    lines = [f"zenoh alone, {fig['rate_hz']:g} Hz each way, {fig['duration_s']:g} s:"]
    for end in ENDS:
        f = fig[end]
        top = sorted(f["threads_pct"].items(), key=lambda kv: -kv[1])
        split = ", ".join(f"{name} {pct:.1f}" for name, pct in top if pct >= 0.1)
        lines.append(
            f"  {end}: CPU {f['cpu_pct']:.1f} % ({split}), {f['payload_bytes']} B out, "
            f"{f['received_per_s']:.0f}/s in (age p50 {f['latency_ms']['p50']:.3f} p99 "
            f"{f['latency_ms']['p99']:.3f} ms), {f['overruns']} overruns"
        )
    return lines


def main(argv: Sequence[str]) -> int:
    if argv[:1] == ["--peer"]:
        end, listen, connect, rate, duration = argv[1:6]
        print(json.dumps(peer(end, listen, connect, float(rate), float(duration))), flush=True)
        return 0
    args = build_parser().parse_args(argv)
    if not json_path_ok("teleop-bench floor", args.json):
        return 2
    fig = measure(args.rate, args.duration)
    for line in report(fig):
        print(line)
    write_json(args.json, fig)
    return 0


if __name__ == "__main__":  # each end's process (``--peer``): it ends as the station and car do
    finish(main(sys.argv[1:]))
