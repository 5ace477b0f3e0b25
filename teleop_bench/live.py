"""``teleop-bench live [--duration S] [--rate HZ] [--flood HZ] [--video] [--json F]``: live bench.

One run on this machine (docs/performance.md):

1. **zenoh baseline**: the live traffic over zenoh alone (:mod:`teleop_bench.floor`: two peer
   processes on loopback, each publishing its end's payload size with the control QoS from a
   loop scheduled as the live loops, at the loop rate, both ways); latency = the receiver's
   callback - the sender's time just before ``put``, both directions pooled.
2. **the stack**: ``vehicle-agent --backend sim`` and ``teleop-station --no-viser`` as processes,
   peers on loopback; the bench arms the car, drives it through ``/ws/input`` (smooth throttle
   and steering sweeps, so the predictors refit all the time) with a telemetry client attached,
   and reads the processes' timing probes (``GET /api/perf``, the vehicle's ``perf`` queryable,
   :mod:`teleop_runtime.perf`) every second.
3. **phases**: half of ``--duration`` at zero emulated delay (latency), then a quarter each at
   0.5 s and 1 s (delay accuracy), after the ramp (``LiveLink.DEFAULT_SLEW``) and settling;
   with ``--flood HZ`` then :data:`FLOOD_S` (less for runs under a minute) without and as long
   with a flood of that many REST requests per second (:mod:`teleop_bench.flood`, its own
   process), for the station loop's jitter under load (not part of the other figures).

Figures (``--json``): ``zenoh_baseline_ms`` p50/p99; ``added_latency_ms`` p50/p99 = the stack's
age of a sample when it reaches the other process (tick start at the sender -> zenoh callback
at the receiver, both directions pooled) minus the baseline at the same percentile;
``stack_latency_ms`` also gives the age when the receiving control law acts on it (adds the wait
for the receiver's next tick, up to one period); ``loop_jitter_ms`` per loop = ``|t_k - t_{k-1} -
T|``; ``delay_error_ms`` = ``|age when acted on - configured delay|``, forward (vehicle) and back
(station) pooled; ``cpu_pct`` = process CPU time / wall time over the driven part (100 = one
core); ``rss_growth_mb`` = least-squares slope of RSS (sampled every second after a warm-up of
a fifth of the run, at most 60 s) times the time after the warm-up, and
``rss_growth_by_phase_mb`` the same within each phase (zero delay, 0.5 s, 1 s);
``threads_pct`` per process = ``cpu_pct`` split by thread (``loop``, ``main``: the station's
REST and WebSocket server, zenoh's threads by their names); ``loop_busy_ms`` per loop = each
tick's busy time, ``fit_busy_ms`` the same of the vehicle's
ticks in which the law made a minimum-jerk fit, and ``ticks_over_period`` how many ticks of
each kind were busier than the period (``ticks``, ``over``), and for the fitting ticks how many
ran over by no more than the fit's cost (``over_by_the_fit``, ``fit_cost_ms``: the median busy
time of the fitting ticks minus that of all the car's ticks); ``flood``
(with ``--flood``) = the rate asked and reached, the answers' status counts, and the station
loop's jitter p99 just before and during the flood.

``--video`` runs the whole thing twice, without and then with the car's camera (``--camera
sim``, 640x480 at 30 fps) and a client reading ``GET /api/video.mjpeg`` as the dashboard does;
its figures are both runs' (``without_video``, ``with_video``), the change of the control
figures between them (``control_change``: loop jitter p99 and added latency p99, ms), and
``video``: the frames' age at display (``X-Frame-Age-S`` of each part as served) minus the
configured back delay per phase, p50/p99/max in ms, the station's split of the age (encode,
transport, emulated, serve) at the end of each phase, the frame rate served, and the camera
process's CPU time over wall time (``camera_cpu_pct``) beside the vehicle agent's CPU rise
(``vehicle_cpu_rise_pct``, with minus without: the camera's own process is not in it).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import zenoh
from tqdm import tqdm

from teleop_bench import floor
from teleop_bench.flood import command as flood_command
from teleop_bench.output import json_path_ok, write_json
from teleop_core.keys import vehicle_keys
from teleop_core.livelink import LiveLink
from teleop_core.params import LOOP_RATE_HZ
from teleop_core.wire import Kind, encoded_size
from teleop_runtime.argtypes import bounded_float
from teleop_runtime.closing import die_with_parent
from teleop_runtime.zenoh_io import zenoh_config

VEHICLE_ID = "car0"
DELAYS_S = (0.5, 1.0)
SETTLE_S = 0.5
"""Beyond the ramp and the new delay itself, before delay samples count."""
MIN_PHASE_S = 1.0
INPUT_RATE_HZ = 50.0
STARTUP_TIMEOUT_S = 30.0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop-bench live", description=__doc__.split("\n\n")[0].split(": ", 1)[1]
    )
    p.add_argument(
        "--duration",
        type=bounded_float("--duration", 0, 3600),
        default=60.0,
        help="driven time, s (default 60)",
    )
    p.add_argument(
        "--rate",
        type=bounded_float("--rate", 0.0, LOOP_RATE_HZ.upper),
        default=LOOP_RATE_HZ.default,
        help=f"loop rate of both processes, Hz (default {LOOP_RATE_HZ.default:g})",
    )
    p.add_argument(
        "--flood",
        type=bounded_float("--flood", 0, 5000),
        default=None,
        help="then flood the REST API with this many requests/s and measure the loop under it",
    )
    p.add_argument(
        "--video",
        action="store_true",
        help="run twice, without and with the car's sim camera streamed to an MJPEG client",
    )
    p.add_argument("--json", type=Path, help="write the figures to this file")
    return p


# statistics -------------------------------------------------------------------------------------


def pct(values: Sequence[float], q: float, scale: float = 1000.0) -> float:
    """``q``-th percentile times ``scale`` (ms by default); NaN for no samples."""
    if not values:
        return math.nan
    return float(np.percentile(np.asarray(values, dtype=np.float64), q)) * scale


def summary(values: Sequence[float]) -> dict[str, float]:
    return {"p50": pct(values, 50), "p99": pct(values, 99), "max": pct(values, 100)}


RSS_SERIES_S = 30.0
"""Spacing of the RSS series in the JSON (its shape tells a leak from a warm-up), s."""


def over_period(busy_s: Sequence[float], period_s: float) -> dict[str, int]:
    """How many of the ticks whose busy times are ``busy_s`` took longer than the period."""
    return {"ticks": len(busy_s), "over": sum(1 for x in busy_s if x > period_s)}


def overrun_by_the_fit(
    fit_busy_s: Sequence[float], all_busy_s: Sequence[float], period_s: float
) -> dict[str, float]:
    """The fitting ticks that a fit made overrun: the fit's cost is estimated as the median busy
    time of the ticks with a fit minus that of all the car's ticks (``fit_cost_ms``), and a
    fitting tick counts (``over_by_the_fit``) when it ran over the period by no more than that,
    so that without its fit it would have ended in time."""
    if not fit_busy_s or not all_busy_s:
        return {"fit_cost_ms": math.nan, "over_by_the_fit": 0}
    cost = max(0.0, float(np.median(fit_busy_s)) - float(np.median(all_busy_s)))
    over = sum(1 for x in fit_busy_s if period_s < x <= period_s + cost)
    return {"fit_cost_ms": cost * 1e3, "over_by_the_fit": over}


def rss_series(samples: Sequence[tuple[float, int]], every_s: float) -> list[list[float]]:
    """``[[t since the first sample (s), RSS (MB)], ...]``, one sample per ``every_s``."""
    if not samples:
        return []
    t0, out, next_t = samples[0][0], [], 0.0
    for t, r in samples:
        if t - t0 >= next_t:
            out.append([round(t - t0, 1), round(r / 2**20, 2)])
            next_t += every_s
    return out


def growth_mb(samples: Sequence[tuple[float, int]], warmup_s: float) -> float:
    """Least-squares RSS slope after ``warmup_s`` times the time it covers, MB."""
    t0 = samples[0][0] if samples else 0.0
    kept = [(t, r) for t, r in samples if t - t0 >= warmup_s]
    if len(kept) < 2:
        kept = list(samples)
    if len(kept) < 2:
        return 0.0
    t = np.array([k[0] for k in kept])
    r = np.array([k[1] for k in kept], dtype=np.float64) / 2**20
    slope = float(np.polyfit(t - t[0], r, 1)[0])
    return slope * float(t[-1] - t[0])


def phase_growth(
    samples: dict[str, list[tuple[float, int]]],
    windows: dict[str, tuple[float, float]],
    warmup_s: float,
) -> dict[str, dict[str, float]]:
    """RSS growth within each phase (label -> process -> MB, as :func:`growth_mb`), the same
    warm-up from the first sample applied: a leak shows within a phase, while the working set
    that follows the emulated delay (samples in flight) only steps between phases."""
    out: dict[str, dict[str, float]] = {}
    for label, (start, end) in windows.items():
        out[label] = {}
        for name, series in samples.items():
            after = series[0][0] + warmup_s if series else 0.0
            kept = [x for x in series if max(start, after) <= x[0] <= end]
            out[label][name] = growth_mb(kept, 0.0)
    return out


# zenoh baseline ---------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def zenoh_baseline(rate_hz: float, duration_s: float) -> list[float]:
    """One-way latencies, s, of the live traffic over zenoh alone, both directions pooled
    (:func:`teleop_bench.floor.measure`: two processes, as the station and the car are; two
    sessions in this process would share its interpreter and its zenoh runtime)."""
    fig = floor.measure(rate_hz, duration_s, keep_ages=True)
    return [age for end in floor.ENDS for age in fig[end]["ages_s"]]


# the processes ----------------------------------------------------------------------------------


@dataclass
class Collected:
    """Samples per probe and process, s."""

    station: dict[str, list[float]] = field(default_factory=dict)
    vehicle: dict[str, list[float]] = field(default_factory=dict)

    def add(self, which: str, perf: dict[str, Any]) -> None:
        into = self.station if which == "station" else self.vehicle
        for k, v in perf.items():
            if isinstance(v, list):
                into.setdefault(k, []).extend(float(x) for x in v)


class Stack:
    """The two processes, the input and telemetry clients, and the probes' readers."""

    def __init__(self, rate_hz: float, workdir: Path, video: bool = False) -> None:
        self.rate_hz = rate_hz
        self.video = video
        self.frames: list[tuple[float, float]] = []
        """(arrival at the client, X-Frame-Age-S) of each MJPEG part read (``--video``)."""
        self.workdir = workdir
        self.zenoh_port = free_port()
        self.http_port = free_port()
        self.base = f"http://127.0.0.1:{self.http_port}"
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.session: zenoh.Session | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.scheduling: dict[str, str | None] = {}
        """Each loop thread's scheduling policy, as its probe last reported it."""
        self.loop_threads: dict[str, int | None] = {}
        """Each loop thread's native id, as its probe last reported it."""
        self.input_sent = 0
        self.failed_drains = 0
        self.telemetry_frames = 0
        self.rss: dict[str, list[tuple[float, int]]] = {"station": [], "vehicle": []}

    def start(self) -> None:
        endpoint = f"tcp/127.0.0.1:{self.zenoh_port}"
        rate = f"{self.rate_hz:g}"
        py = sys.executable
        self._spawn(
            "vehicle",
            [
                *(py, "-m", "vehicle_agent.cli", "--backend", "sim", "--vehicle-id", VEHICLE_ID),
                *("--listen", endpoint, "--rate", rate, "--log-level", "WARNING"),
                *(("--camera", "sim") if self.video else ()),
            ],
        )
        self._spawn(
            "station",
            [
                *(py, "-m", "station", "--connect", endpoint, "--port", str(self.http_port)),
                *("--no-viser", "--rate", rate, "--vehicle-id", VEHICLE_ID, "--input", "browser"),
                *("--record-dir", str(self.workdir / "recordings"), "--log-level", "warning"),
            ],
        )
        deadline = time.monotonic() + STARTUP_TIMEOUT_S
        while True:
            self._check_alive()
            with contextlib.suppress(OSError, ValueError):
                health = self.http("GET", "/api/health")
                if health["vehicle"]["connected"]:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError("the station did not see the vehicle within 30 s")
            time.sleep(0.2)
        self.session = zenoh.open(zenoh_config("peer", [], [endpoint]))
        while True:
            with contextlib.suppress(RuntimeError):
                self.vehicle_perf()
                break
            if time.monotonic() > deadline:
                raise RuntimeError("the vehicle's perf queryable did not answer within 30 s")

    def _spawn(self, name: str, argv: list[str]) -> None:
        log = (self.workdir / f"{name}.log").open("wb")
        self.procs[name] = subprocess.Popen(
            argv, stdout=log, stderr=subprocess.STDOUT, preexec_fn=die_with_parent
        )

    def _check_alive(self) -> None:
        for name, p in self.procs.items():
            if p.poll() is not None:
                tail = (self.workdir / f"{name}.log").read_text(errors="replace")[-2000:]
                raise RuntimeError(f"the {name} exited with {p.returncode}:\n{tail}")

    def http(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(req, timeout=15.0) as resp:
            return json.loads(resp.read())

    def vehicle_perf(self) -> dict[str, Any]:
        assert self.session is not None
        for reply in self.session.get(vehicle_keys(VEHICLE_ID).perf, timeout=2.0):
            if reply.ok is not None:
                perf: dict[str, Any] = json.loads(reply.ok.payload.to_bytes())
                return perf
        raise RuntimeError("the vehicle's perf queryable did not answer")

    def drain(self, into: Collected | None) -> None:
        """Read both probes; a read that times out (a starved machine) is retried on the next
        drain, and the rings keep the samples meanwhile."""
        try:
            station, vehicle = self.http("GET", "/api/perf"), self.vehicle_perf()
        except (OSError, RuntimeError):
            self.failed_drains += 1
            return
        self.scheduling = {
            "station": station.get("scheduling"),
            "vehicle": vehicle.get("scheduling"),
        }
        self.loop_threads = {
            "station": station.get("loop_thread_id"),
            "vehicle": vehicle.get("loop_thread_id"),
        }
        if into is not None:
            into.add("station", station)
            into.add("vehicle", vehicle)

    def drive(self) -> None:
        """Arm, and start the input sender, the telemetry reader and the RSS sampler."""
        self.http("POST", "/api/arm")
        targets = [self._send_input, self._read_telemetry, self._sample_rss]
        if self.video:
            targets.append(self._read_video)
        for target in targets:
            t = threading.Thread(target=target, daemon=True)
            t.start()
            self._threads.append(t)

    def _send_input(self) -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.http_port}/ws/input") as ws:
            t0 = time.monotonic()
            k = 0
            while not self._stop.is_set():
                t = time.monotonic() - t0
                throttle = 0.25 + 0.2 * math.sin(2 * math.pi * t / 4.0)
                steering = 0.4 * math.sin(2 * math.pi * t / 2.7)
                ws.send(json.dumps({"throttle": throttle, "steering": steering}))
                self.input_sent += 1
                k += 1
                self._stop.wait(max(0.0, t0 + k / INPUT_RATE_HZ - time.monotonic()))

    def _read_telemetry(self) -> None:
        from websockets.sync.client import connect

        with connect(f"ws://127.0.0.1:{self.http_port}/ws/telemetry") as ws:
            while not self._stop.is_set():
                with contextlib.suppress(TimeoutError):
                    ws.recv(timeout=0.5)
                    self.telemetry_frames += 1

    def _read_video(self) -> None:
        """Read ``/api/video.mjpeg`` as a browser would, keeping each part's age."""
        with urllib.request.urlopen(self.base + "/api/video.mjpeg", timeout=10.0) as resp:
            while not self._stop.is_set():
                headers: dict[str, str] = {}
                while True:
                    line = resp.readline()
                    if not line:
                        return
                    text = line.decode("latin-1").strip()
                    if not text and headers:
                        break
                    name, sep, value = text.partition(":")
                    if sep:
                        headers[name.strip().lower()] = value.strip()
                resp.read(int(headers["content-length"]))
                self.frames.append((time.monotonic(), float(headers["x-frame-age-s"])))

    def _sample_rss(self) -> None:
        ps = {name: psutil.Process(p.pid) for name, p in self.procs.items()}
        while not self._stop.wait(1.0):
            t = time.monotonic()
            for name, proc in ps.items():
                with contextlib.suppress(psutil.Error):
                    self.rss[name].append((t, proc.memory_info().rss))

    def camera_cpu_s(self) -> float:
        """CPU time of the vehicle's camera process so far, s (0 without video)."""
        if not self.video:
            return 0.0
        video = self.vehicle_perf().get("video") or {}
        return float(video.get("cpu_s", 0.0))

    def cpu_seconds(self) -> dict[str, float]:
        out = {}
        for name, p in self.procs.items():
            c = psutil.Process(p.pid).cpu_times()
            out[name] = c.user + c.system
        return out

    def thread_cpu_seconds(self) -> dict[str, dict[str, float]]:
        """Per process, the CPU seconds of its threads so far by name: ``loop`` (the control
        loop, as its probe names it), ``main`` (the station's REST and WebSocket server; the
        car's main thread, which waits), zenoh's threads by their own names."""
        out = {}
        for name, p in self.procs.items():
            names = {p.pid: "main"}
            loop = self.loop_threads.get(name)
            if loop is not None:
                names[loop] = "loop"
            out[name] = floor.thread_cpu_s(p.pid, names)
        return out

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        if self.session is not None:
            self.session.close()  # type: ignore[no-untyped-call]
            self.session = None
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs.values():
            try:
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def measure(stack: Stack, seconds: float, into: Collected, bar: tqdm[Any] | None = None) -> None:
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        step = min(1.0, left)
        time.sleep(step)
        stack._check_alive()
        stack.drain(into)
        if bar is not None:
            bar.update(step)


# the run ----------------------------------------------------------------------------------------


def machine() -> dict[str, str]:
    return {
        "uname": " ".join(platform.uname()),
        "python": sys.version.split()[0],
        "cpus": str(os.cpu_count()),
        "cpu_model": next(
            (
                line.split(":", 1)[1].strip()
                for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")
            ),
            platform.processor(),
        )
        if Path("/proc/cpuinfo").exists()
        else platform.processor(),
    }


FLOOD_S = 10.0
"""Length of each flood phase (before, during), s; shorter for runs under a minute."""


def flood_seconds(duration_s: float) -> float:
    return min(FLOOD_S, max(3.0, duration_s / 6))


def flood_phase(stack: Stack, rate_hz: float, seconds: float) -> dict[str, Any]:
    """The station loop's jitter for ``seconds`` quiet, then ``seconds`` under a REST flood of
    ``rate_hz`` requests/s from a separate process."""
    before, during = Collected(), Collected()
    measure(stack, seconds, before)
    proc = subprocess.Popen(
        flood_command(stack.base, rate_hz, seconds),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=die_with_parent,
    )
    measure(stack, seconds, during)
    out, err = proc.communicate(timeout=seconds + 30)
    if proc.returncode != 0:
        raise RuntimeError(f"the flood failed: {err[-2000:]}")
    result = json.loads(out)
    p99 = {
        name: pct(c.station.get("loop_jitter_s", []), 99)
        for name, c in (("before", before), ("during", during))
    }
    return {
        "rate_hz_asked": rate_hz,
        "rate_hz": result["rate"],
        "status": result["status"],
        "seconds": seconds,
        "station_loop_jitter_p99_ms": p99,
        "rise_ms": p99["during"] - p99["before"],
        "station_loop_jitter_max_ms": pct(during.station.get("loop_jitter_s", []), 100),
    }


def run_live(
    duration_s: float, rate_hz: float, flood_hz: float | None = None, video: bool = False
) -> dict[str, Any]:
    size = encoded_size(Kind.COMMAND, VEHICLE_ID)
    baseline_s = min(max(2.0, 0.1 * duration_s), 20.0)
    baseline = zenoh_baseline(rate_hz, baseline_s)
    zero_s = max(MIN_PHASE_S, 0.5 * duration_s)
    delay_s = max(MIN_PHASE_S, 0.25 * duration_s)
    settles = [abs(d - p) / LiveLink.DEFAULT_SLEW + d + SETTLE_S
               for d, p in zip(DELAYS_S, (0.0, *DELAYS_S[:-1]), strict=True)]  # fmt: skip
    total_s = zero_s + len(DELAYS_S) * delay_s + sum(settles)
    # on a terminal only (disable=None): the driven part, phase by phase
    bar = tqdm(total=round(total_s), unit="s", desc="driving", file=sys.stderr, disable=None)
    with tempfile.TemporaryDirectory(prefix="teleop-bench-live-") as tmp:
        stack = Stack(rate_hz, Path(tmp), video)
        splits: dict[str, Any] = {}
        try:
            stack.start()
            stack.drive()
            time.sleep(1.0)  # armed, moving
            stack.drain(None)
            cam0 = stack.camera_cpu_s()
            cpu0, threads0 = stack.cpu_seconds(), stack.thread_cpu_seconds()
            t_cpu0 = time.monotonic()
            zero = Collected()
            measure(stack, zero_s, zero, bar)
            windows = {"0": (t_cpu0, time.monotonic())}
            if video:
                splits["0"] = stack.http("GET", "/api/video")
            delayed: dict[float, Collected] = {}
            ramps = Collected()
            previous = 0.0
            for d in DELAYS_S:
                stack.http("PATCH", "/api/config", {"delay_s": d})
                ramp = abs(d - previous) / LiveLink.DEFAULT_SLEW
                settle = ramp + d + SETTLE_S
                bar.set_postfix_str(f"delay {d:g} s")
                time.sleep(settle)
                bar.update(settle)
                stack.drain(ramps)  # loop timing keeps counting; latencies of the ramp do not
                delayed[d] = Collected()
                t_phase = time.monotonic()
                measure(stack, delay_s, delayed[d], bar)
                windows[f"{d:g}"] = (t_phase, time.monotonic())
                if video:
                    splits[f"{d:g}"] = stack.http("GET", "/api/video")
                previous = d
            cpu1, threads1 = stack.cpu_seconds(), stack.thread_cpu_seconds()
            t_cpu1 = time.monotonic()
            cam1 = stack.camera_cpu_s()
            final_state = stack.http("GET", "/api/state")
            flood = flood_phase(stack, flood_hz, flood_seconds(duration_s)) if flood_hz else None
        finally:
            bar.close()
            stack.close()
    wall = t_cpu1 - t_cpu0
    cpu = {k: 100.0 * (cpu1[k] - cpu0[k]) / wall for k in cpu0}
    warmup = min(60.0, 0.2 * (zero_s + len(DELAYS_S) * delay_s))
    # the driven part only, like the CPU figure: a --flood phase after it has its own memory use
    driven = {k: [x for x in v if x[0] <= t_cpu1] for k, v in stack.rss.items()}
    rss = {k: growth_mb(v, warmup) for k, v in driven.items()}
    by_phase = phase_growth(driven, windows, warmup)
    fig = figures(
        baseline=baseline,
        zero=zero,
        delayed=delayed,
        ramps=ramps,
        cpu=cpu,
        rss_growth=rss,
        rss_by_phase=by_phase,
        rss_samples=driven,
        settings={
            "duration_s": duration_s,
            "rate_hz": rate_hz,
            "baseline_s": baseline_s,
            "zero_delay_s": zero_s,
            "per_delay_s": delay_s,
            "delays_s": list(DELAYS_S),
            "payload_bytes": size,
            "mode": final_state["config"]["mode"],
            "predictor": final_state["config"]["predictor"],
            "input": f"browser via /ws/input at {INPUT_RATE_HZ:g} Hz, sine sweeps",
            "telemetry_client": True,
            "input_sent": stack.input_sent,
            "telemetry_frames": stack.telemetry_frames,
            "failed_drains": stack.failed_drains,
            "scheduling": stack.scheduling,
            "date": time.strftime("%Y-%m-%d %H:%M:%S %z"),
            "machine": machine(),
        },
    )
    fig["threads_pct"] = {k: floor.threads_pct(threads0[k], threads1[k], wall) for k in threads0}
    if flood is not None:
        fig["flood"] = flood
    if video:
        fig["video"] = video_figures(stack.frames, windows, splits, (cam1 - cam0) / wall)
    return fig


def video_figures(
    frames: list[tuple[float, float]],
    windows: dict[str, tuple[float, float]],
    splits: dict[str, Any],
    camera_cpu_share: float,
) -> dict[str, Any]:
    """Per phase (configured delay): the frames' age when served minus that delay (ms), the
    rate they were served at, and the station's split at the phase's end."""
    phases: dict[str, Any] = {}
    for name, (t0, t1) in windows.items():
        d = float(name)
        excess = [age - d for t, age in frames if t0 <= t <= t1]
        split = splits.get(name, {}).get("split_s", {})
        phases[name] = {
            "age_minus_delay_ms": summary(excess),
            "fps_served": len(excess) / (t1 - t0) if t1 > t0 else math.nan,
            "split_ms": {
                k: {q: (None if v is None else 1000.0 * v) for q, v in qs.items()}
                for k, qs in split.items()
            },
        }
    excess_all = [age - float(n) for n, (t0, t1) in windows.items() for t, age in frames
                  if t0 <= t <= t1]  # fmt: skip
    return {
        "frames_read": len(frames),
        "age_minus_delay_ms": {"p50": pct(excess_all, 50), "p99": pct(excess_all, 99)},
        "by_delay": phases,
        "camera_cpu_pct": 100.0 * camera_cpu_share,
    }


def compare_video(without: dict[str, Any], with_video: dict[str, Any]) -> dict[str, Any]:
    """``--video``: both runs, and how the control figures changed with video on (ms)."""
    jw, jv = without["loop_jitter_p99_ms"], with_video["loop_jitter_p99_ms"]
    return {
        "without_video": without,
        "with_video": with_video,
        "control_change": {
            "loop_jitter_p99_ms": {w: jv[w] - jw[w] for w in jw},
            "added_latency_p99_ms": (
                with_video["added_latency_ms"]["p99"] - without["added_latency_ms"]["p99"]
            ),
            "delay_error_p99_ms": (
                with_video["delay_error_ms"]["p99"] - without["delay_error_ms"]["p99"]
            ),
        },
        "video": {
            **with_video["video"],
            "vehicle_cpu_rise_pct": (
                with_video["cpu_pct"]["vehicle"] - without["cpu_pct"]["vehicle"]
            ),
            "station_cpu_rise_pct": (
                with_video["cpu_pct"]["station"] - without["cpu_pct"]["station"]
            ),
        },
    }


def figures(
    *,
    baseline: list[float],
    zero: Collected,
    delayed: dict[float, Collected],
    ramps: Collected,
    cpu: dict[str, float],
    rss_growth: dict[str, float],
    rss_by_phase: dict[str, dict[str, float]],
    rss_samples: dict[str, list[tuple[float, int]]],
    settings: dict[str, Any],
) -> dict[str, Any]:
    every = [zero, ramps, *delayed.values()]

    def pooled(which: str, key: str) -> list[float]:
        return [x for c in every for x in getattr(c, which).get(key, [])]

    jitter = {w: summary(pooled(w, "loop_jitter_s")) for w in ("station", "vehicle")}
    busy_s = {w: pooled(w, "loop_busy_s") for w in ("station", "vehicle")}
    busy = {w: summary(v) for w, v in busy_s.items()}
    period_s = 1.0 / settings["rate_hz"]
    fit_busy = pooled("vehicle", "fit_busy_s")
    overruns = {
        **{w: over_period(v, period_s) for w, v in busy_s.items()},
        "vehicle_fit_ticks": {
            **over_period(fit_busy, period_s),
            **overrun_by_the_fit(fit_busy, busy_s["vehicle"], period_s),
        },
    }
    fwd_arrival = zero.vehicle.get("arrival_s", [])
    back_arrival = zero.station.get("arrival_s", [])
    arrival = fwd_arrival + back_arrival
    base = {"p50": pct(baseline, 50), "p99": pct(baseline, 99)}
    errors: list[float] = []
    detail: dict[str, Any] = {}
    for d, c in delayed.items():
        fwd = [abs(x - d) for x in c.vehicle.get("release_s", [])]
        back = [abs(x - d) for x in c.station.get("release_s", [])]
        errors += fwd + back
        detail[f"{d:g}"] = {"forward": summary(fwd), "back": summary(back)}
    first = {k: (v[0][1] / 2**20 if v else math.nan) for k, v in rss_samples.items()}
    last = {k: (v[-1][1] / 2**20 if v else math.nan) for k, v in rss_samples.items()}
    series = {k: rss_series(v, RSS_SERIES_S) for k, v in rss_samples.items()}
    return {
        "settings": settings,
        "loop_jitter_p99_ms": {w: jitter[w]["p99"] for w in jitter},
        "loop_jitter_ms": jitter,
        "loop_busy_ms": busy,
        "fit_busy_ms": summary(fit_busy),
        "ticks_over_period": overruns,
        "added_latency_ms": {q: pct(arrival, n) - base[q] for q, n in (("p50", 50), ("p99", 99))},
        "zenoh_baseline_ms": base,
        "stack_latency_ms": {
            "forward_arrival": summary(fwd_arrival),
            "back_arrival": summary(back_arrival),
            "forward_acted_on": summary(zero.vehicle.get("release_s", [])),
            "back_acted_on": summary(zero.station.get("release_s", [])),
            "station_handoff": summary(zero.station.get("handoff_s", [])),
            "vehicle_handoff": summary(zero.vehicle.get("handoff_s", [])),
        },
        "delay_error_ms": {"p50": pct(errors, 50), "p99": pct(errors, 99)},
        "delay_error_detail_ms": detail,
        "cpu_pct": cpu,
        "rss_growth_mb": rss_growth,
        "rss_growth_by_phase_mb": rss_by_phase,
        "rss_mb": {"first": first, "last": last, f"every_{RSS_SERIES_S:g}_s": series},
        "samples": {
            "baseline": len(baseline),
            "arrival": len(arrival),
            "delay": len(errors),
            "station_ticks": len(pooled("station", "loop_jitter_s")),
            "vehicle_ticks": len(pooled("vehicle", "loop_jitter_s")),
        },
    }


def report(fig: dict[str, Any]) -> Iterator[str]:
    s = fig["settings"]
    yield f"teleop-bench live: {s['duration_s']:g} s at {s['rate_hz']:g} Hz"
    j = fig["loop_jitter_ms"]
    for w in ("station", "vehicle"):
        yield (
            f"  {w} loop jitter p50 {j[w]['p50']:.3f} p99 {j[w]['p99']:.3f} "
            f"max {j[w]['max']:.3f} ms; cpu {fig['cpu_pct'][w]:.1f}% of a core; "
            f"rss growth {fig['rss_growth_mb'][w]:+.2f} MB (within phases "
            + " / ".join(f"{v[w]:+.2f}" for v in fig["rss_growth_by_phase_mb"].values())
            + ")"
        )
    for w, threads in fig.get("threads_pct", {}).items():
        top = sorted(threads.items(), key=lambda kv: -kv[1])
        yield f"  {w} threads: " + ", ".join(f"{n} {v:.1f}" for n, v in top if v >= 0.1) + " %"
    o, fb = fig["ticks_over_period"], fig["fit_busy_ms"]
    yield (
        f"  ticks over the period: station {o['station']['over']} of {o['station']['ticks']}, "
        f"vehicle {o['vehicle']['over']} of {o['vehicle']['ticks']}, of which ticks with a "
        f"minimum-jerk fit {o['vehicle_fit_ticks']['over']} of {o['vehicle_fit_ticks']['ticks']} "
        f"(their busy time p50 {fb['p50']:.3f} p99 {fb['p99']:.3f} ms), "
        f"{o['vehicle_fit_ticks']['over_by_the_fit']} of them over by no more than the fit's "
        f"cost ({o['vehicle_fit_ticks']['fit_cost_ms']:.3f} ms)"
    )
    b, a, e = fig["zenoh_baseline_ms"], fig["added_latency_ms"], fig["delay_error_ms"]
    yield f"  zenoh baseline p50 {b['p50']:.3f} p99 {b['p99']:.3f} ms"
    yield f"  added latency  p50 {a['p50']:.3f} p99 {a['p99']:.3f} ms"
    yield f"  delay error    p50 {e['p50']:.3f} p99 {e['p99']:.3f} ms"
    f = fig.get("flood")
    if f is not None:
        j99 = f["station_loop_jitter_p99_ms"]
        yield (
            f"  flood {f['rate_hz']:.0f} req/s: station loop jitter p99 {j99['before']:.3f} -> "
            f"{j99['during']:.3f} ms (rise {f['rise_ms']:+.3f} ms)"
        )


def video_report(fig: dict[str, Any]) -> Iterator[str]:
    v, c = fig["video"], fig["control_change"]
    yield (
        f"  video: {v['frames_read']} frames read; age at display - back delay "
        f"p50 {v['age_minus_delay_ms']['p50']:.1f} p99 {v['age_minus_delay_ms']['p99']:.1f} ms"
    )
    for d, ph in v["by_delay"].items():
        a = ph["age_minus_delay_ms"]
        yield (
            f"    delay {d} s: p50 {a['p50']:.1f} p99 {a['p99']:.1f} max {a['max']:.1f} ms, "
            f"{ph['fps_served']:.1f} fps served"
        )
    yield (
        f"  camera process {v['camera_cpu_pct']:.1f}% of a core; vehicle agent "
        f"{v['vehicle_cpu_rise_pct']:+.1f}%, station {v['station_cpu_rise_pct']:+.1f}% with video"
    )
    j = c["loop_jitter_p99_ms"]
    yield (
        f"  with video: loop jitter p99 station {j['station']:+.3f} vehicle {j['vehicle']:+.3f} "
        f"ms, added latency p99 {c['added_latency_p99_ms']:+.3f} ms"
    )


def _exit_on_sigterm(signum: int, _frame: object) -> None:
    """SIGTERM (``timeout``, a CI runner, ``kill``) unwinds like Ctrl-C: the ``finally`` that
    stops the station and vehicle processes runs, instead of leaving them orphaned."""
    raise SystemExit(128 + signum)


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    if not json_path_ok("teleop-bench live", args.json):
        return 2
    if args.video:
        without = run_live(args.duration, args.rate, args.flood)
        fig = compare_video(without, run_live(args.duration, args.rate, args.flood, video=True))
        lines = [
            "without video:",
            *report(without),
            "with video:",
            *report(fig["with_video"]),
            *video_report(fig),
        ]
    else:
        fig = run_live(args.duration, args.rate, args.flood)
        lines = list(report(fig))
    for line in lines:
        print(line)
    write_json(args.json, fig)
    return 0
