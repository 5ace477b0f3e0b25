"""``teleop-bench fleet --cars N``: N simulated cars and one station each through a zenoh router.

The bench process opens the router (a zenoh session in router mode on a loopback port, as
``docker/zenoh-router.json5`` configures it) and starts two worker processes, one holding every
car (``VehicleAgent`` with the simulator backend) and one holding every station
(``StationRuntime`` without its web server): the fewest processes that still let the two sides
run on the machine's two cores. Every car and every station is its own zenoh session in client
mode, so all traffic crosses the router, as in the compose demo. Both loops run at ``--rate``
(50 Hz by default); car ``k``'s station drives it with a slow sine on the throttle.

After a warm-up each worker drains its processes' timing probes (``teleop_runtime.perf``) for
``--duration`` seconds and reports, pooled over its cars or stations: the age of each command
(at the car) and each feedback (at the station) on arrival, from the sender's tick start (both
sides share the machine's monotonic clock); the sender's tick start to zenoh handoff; the loop's
period jitter; and the process's CPU time. ``--direct`` runs the same without a router (each
station a peer connected straight to its car's loopback port): the difference of the arrival
ages is the latency the router adds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from teleop_bench.output import json_path_ok, write_json

WARMUP_S = 3.0
"""From every car and station having heard its peer to the start of the measurement, s
(``--warmup``)."""
STATIONS_LINGER_S = 1.0
"""The stations drive on this long after their window, so that the cars' ends before theirs."""
CONNECT_TIMEOUT_S = 60.0
MAX_CARS = 64


def _pct(values: Sequence[float]) -> dict[str, float]:
    if not values:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    a = np.asarray(values, dtype=np.float64) * 1000.0
    return {
        "p50": float(np.percentile(a, 50)),
        "p99": float(np.percentile(a, 99)),
        "max": float(a.max()),
        "n": int(a.size),
    }


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


# workers -----------------------------------------------------------------------------------------


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _cars(ids: list[str], endpoints: list[str], mode: str, rate: float) -> list[Any]:
    from vehicle_agent.agent import VehicleAgent
    from vehicle_agent.backends import make_backend
    from vehicle_agent.settings import VehicleSettings

    agents = []
    for i, vid in enumerate(ids):
        if mode == "client":
            kw: dict[str, Any] = {"mode": "client", "connect": endpoints}
        else:
            kw = {"mode": "peer", "listen": [endpoints[i]]}
        s = VehicleSettings(backend="sim", vehicle_id=vid, rate=rate, seed=i, **kw)
        agent = VehicleAgent(s, make_backend(s))
        agent.start()
        agents.append(agent)
    return agents


def _stations(ids: list[str], endpoints: list[str], mode: str, rate: float, tmp: Path) -> list[Any]:
    from station.runtime import StationRuntime
    from station.settings import StationSettings

    runtimes = []
    for i, vid in enumerate(ids):
        connect = endpoints if mode == "client" else [endpoints[i]]
        s = StationSettings(
            vehicle_id=vid,
            station_name=f"bench-{vid}",
            mode="client" if mode == "client" else "peer",
            connect=connect,
            rate=rate,
            viser=False,
            input="browser",
            record_dir=tmp / vid,
            seed=i,
        )
        rt = StationRuntime(s)
        rt.start()
        runtimes.append(rt)
    return runtimes


def _ready(role: str, things: list[Any]) -> bool:
    now = time.monotonic()
    if role == "cars":
        return all(a.controller.received > 0 for a in things)
    return all(rt.controller.vehicle_connected(now) for rt in things)


def _drive(runtimes: list[Any], t: float) -> None:
    """Each station's operator: a slow sine on throttle and steering from neutral (an arm holds
    the car until the input was neutral once), amplitudes per car."""
    for k, rt in enumerate(runtimes):
        a = 0.2 + 0.1 * math.cos(k)
        rt.browser.submit(a * math.sin(0.5 * t), a * math.sin(0.3 * t), time.monotonic())


def worker(argv: Sequence[str]) -> int:
    """``python -m teleop_bench.fleet worker ROLE IDS ENDPOINTS MODE RATE SECONDS WARMUP``."""
    role, ids_s, eps_s, mode, rate_s, seconds_s, warmup_s = argv
    ids, endpoints = ids_s.split(","), eps_s.split(",")
    rate, seconds, warmup = float(rate_s), float(seconds_s), float(warmup_s)
    with tempfile.TemporaryDirectory() as tmp:
        things = (
            _cars(ids, endpoints, mode, rate)
            if role == "cars"
            else _stations(ids, endpoints, mode, rate, Path(tmp))
        )
        try:
            deadline = time.monotonic() + CONNECT_TIMEOUT_S
            while not _ready(role, things):
                if time.monotonic() > deadline:
                    print(json.dumps({"error": f"{role}: peers not heard"}), flush=True)
                    return 1
                time.sleep(0.05)
            t0 = time.monotonic()
            if role == "stations":
                for rt in things:
                    rt.arm("station")
            while time.monotonic() - t0 < warmup:
                if role == "stations":
                    _drive(things, time.monotonic() - t0)
                    if time.monotonic() - t0 > 0.5 * warmup:
                        for rt in things:  # an arm whose pulse was lost: the operator repeats it
                            fb = rt.controller.feedback
                            if fb is None or not fb.armed:
                                rt.arm("station")
                time.sleep(0.02)
            for th in things:
                th.perf.drain()
            cpu0, wall0 = _cpu_s(), time.monotonic()
            while time.monotonic() - wall0 < seconds:
                if role == "stations":
                    _drive(things, time.monotonic() - t0)
                time.sleep(0.02)
            samples = [th.perf.drain() for th in things]
            cpu, wall = _cpu_s() - cpu0, time.monotonic() - wall0
            if role == "stations":
                # each side starts once it heard the other, so the cars' window can end a moment
                # after this one; a station that closes e-stops its car, which would then count
                # as latched: drive on (unmeasured) while the cars finish
                while time.monotonic() - wall0 < seconds + STATIONS_LINGER_S:
                    _drive(things, time.monotonic() - t0)
                    time.sleep(0.02)

            def pooled(key: str) -> list[float]:
                return [v for s in samples for v in s[key]]

            overruns = sum(th.loop.overruns for th in things)
            armed = latched = None
            if role == "cars":
                armed = sum(bool(a.controller.safety.armed) for a in things)
                latched = sum(bool(a.controller.safety.latched) for a in things)
            print(
                json.dumps(
                    {
                        "role": role,
                        "n": len(things),
                        "arrival_ms": _pct(pooled("arrival_s")),
                        "handoff_ms": _pct(pooled("handoff_s")),
                        "loop_jitter_ms": _pct(pooled("loop_jitter_s")),
                        "loop_busy_ms": _pct(pooled("loop_busy_s")),
                        "cpu_pct": 100.0 * cpu / wall,
                        "overruns": overruns,
                        "armed": armed,
                        "latched": latched,
                        "lost": sum(s["lost"] for s in samples),
                    }
                ),
                flush=True,
            )
        finally:
            for th in things:
                if role == "cars":
                    th.close()
                else:
                    th.stop()
    return 0


# the bench ---------------------------------------------------------------------------------------


def _router(endpoint: str) -> Any:
    import zenoh

    conf = zenoh.Config.from_file(
        str(Path(__file__).resolve().parents[1] / "docker/zenoh-router.json5")
    )
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    return zenoh.open(conf)


def run_fleet(
    cars: int, seconds: float, rate: float, direct: bool, warmup: float = WARMUP_S
) -> dict[str, Any]:
    ids = [f"car{k}" for k in range(cars)]
    router = None
    if direct:
        endpoints = [f"tcp/127.0.0.1:{_free_port()}" for _ in ids]
        mode = "peer"
    else:
        endpoints = [f"tcp/127.0.0.1:{_free_port()}"]
        router = _router(endpoints[0])
        mode = "client"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    common = [",".join(ids), ",".join(endpoints), mode, str(rate), str(seconds), str(warmup)]
    procs = {
        role: subprocess.Popen(
            [sys.executable, "-m", "teleop_bench.fleet", "worker", role, *common],
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
        )
        for role in ("cars", "stations")
    }
    out: dict[str, Any] = {}
    try:
        limit = CONNECT_TIMEOUT_S + warmup + seconds + 60.0
        for role, p in procs.items():
            stdout, _ = p.communicate(timeout=limit)
            lines = [ln for ln in stdout.decode().splitlines() if ln.startswith("{")]
            if p.returncode != 0 or not lines:
                raise RuntimeError(f"the {role} worker failed ({p.returncode}): {stdout[-2000:]!r}")
            out[role] = json.loads(lines[-1])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(5)
        if router is not None:
            router.close()
    return {
        "cars": cars,
        "rate_hz": rate,
        "duration_s": seconds,
        "topology": "direct" if direct else "router",
        "command_arrival_ms": out["cars"]["arrival_ms"],
        "feedback_arrival_ms": out["stations"]["arrival_ms"],
        "station_handoff_ms": out["stations"]["handoff_ms"],
        "vehicle_handoff_ms": out["cars"]["handoff_ms"],
        "loop_jitter_ms": {
            "vehicle": out["cars"]["loop_jitter_ms"],
            "station": out["stations"]["loop_jitter_ms"],
        },
        "loop_busy_ms": {
            "vehicle": out["cars"]["loop_busy_ms"],
            "station": out["stations"]["loop_busy_ms"],
        },
        "cpu_pct": {"cars": out["cars"]["cpu_pct"], "stations": out["stations"]["cpu_pct"]},
        "overruns": {"cars": out["cars"]["overruns"], "stations": out["stations"]["overruns"]},
        "cars_armed": out["cars"]["armed"],
        "cars_latched": out["cars"]["latched"],
    }


def report(fig: dict[str, Any]) -> str:
    c, f, j = fig["command_arrival_ms"], fig["feedback_arrival_ms"], fig["loop_jitter_ms"]
    return (
        f"{fig['topology']:6s} N={fig['cars']:2d}  command age p50 {c['p50']:.3f} p99 "
        f"{c['p99']:.3f} ms  feedback age p50 {f['p50']:.3f} p99 {f['p99']:.3f} ms  loop jitter "
        f"p99 car {j['vehicle']['p99']:.3f} station {j['station']['p99']:.3f} ms  tick busy p50 "
        f"car {fig['loop_busy_ms']['vehicle']['p50']:.3f} station "
        f"{fig['loop_busy_ms']['station']['p50']:.3f} ms  cpu cars "
        f"{fig['cpu_pct']['cars']:.0f}% stations {fig['cpu_pct']['stations']:.0f}%  overruns "
        f"{fig['overruns']['cars']}/{fig['overruns']['stations']}  armed {fig['cars_armed']}/"
        f"{fig['cars']} latched {fig['cars_latched']}"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop-bench fleet", description=__doc__.split("\n\n")[0])
    p.add_argument("--cars", type=int, nargs="+", default=[1], help="fleet sizes N (e.g. 1 4 16)")
    p.add_argument("--duration", type=float, default=20.0, help="measured time per N, s")
    p.add_argument("--rate", type=float, default=50.0, help="loop rate of cars and stations, Hz")
    p.add_argument("--direct", action="store_true", help="also each N without the router")
    p.add_argument("--warmup", type=float, default=WARMUP_S, help="driven time before measuring, s")
    p.add_argument("--json", type=Path, help="write the figures to this file")
    return p


def main(argv: Sequence[str]) -> int:
    if argv and argv[0] == "worker":
        return worker(argv[1:])
    args = build_parser().parse_args(argv)
    bad = [n for n in args.cars if not 1 <= n <= MAX_CARS]
    if bad:
        print(f"teleop-bench fleet: --cars must be in [1, {MAX_CARS}], got {bad}", file=sys.stderr)
        return 2
    if not (math.isfinite(args.duration) and 0 < args.duration <= 3600):
        print("teleop-bench fleet: --duration must be in (0, 3600]", file=sys.stderr)
        return 2
    if not (math.isfinite(args.rate) and 0 < args.rate <= 1000):
        print("teleop-bench fleet: --rate must be in (0, 1000]", file=sys.stderr)
        return 2
    if not (math.isfinite(args.warmup) and 0 < args.warmup <= 600):
        print("teleop-bench fleet: --warmup must be in (0, 600]", file=sys.stderr)
        return 2
    if not json_path_ok("teleop-bench fleet", args.json):
        return 2
    figures = []
    for n in args.cars:
        for direct in (False, True) if args.direct else (False,):
            fig = run_fleet(n, args.duration, args.rate, direct, args.warmup)
            print(report(fig), flush=True)
            figures.append(fig)
    if args.json is not None:
        from teleop_bench.live import machine

        doc = {
            "command": "teleop-bench fleet " + " ".join(argv),
            "machine": machine(),
            "runs": figures,
        }
        write_json(args.json, doc)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
