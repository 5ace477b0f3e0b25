"""``teleop-demo``: the station and a simulated vehicle as two processes, zenoh peers on loopback
with no router. Waits until the station sees the vehicle, prints the dashboard and viser URLs,
and stops both cleanly on Ctrl-C (or SIGTERM)."""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Sequence

from teleop_runtime.argtypes import bounded_float
from teleop_runtime.closing import SignalFlag, die_with_parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_for_vehicle(port: int, timeout_s: float, procs: Sequence[subprocess.Popen[bytes]]) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(p.poll() is not None for p in procs):
            return False
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/health", timeout=1) as r:
                if json.load(r)["vehicle"]["connected"]:
                    return True
        except (urllib.error.URLError, OSError, ValueError, KeyError):
            pass
        time.sleep(0.2)
    return False


def stop(procs: Sequence[subprocess.Popen[bytes]], timeout_s: float = 5.0) -> None:
    """Station first (it stops the car), then the vehicle; SIGKILL what outlives the timeout."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="teleop-demo", description=__doc__.split("\n\n")[0])
    ap.add_argument("--port", type=int, default=8000)
    ap.add_argument("--viser-port", type=int, default=8080)
    ap.add_argument("--zenoh-port", type=int, default=0, help="vehicle's zenoh port (0: any free)")
    ap.add_argument("--vehicle-id", default="car0")
    ap.add_argument(
        "--timeout",
        type=bounded_float("--timeout", 0),
        default=120.0,
        help="seconds to wait for the vehicle (default 120: a first start compiles the control "
        "law, about 20 s on two cores, longer on a busy machine)",
    )
    ap.add_argument(
        "--camera",
        choices=("sim", "none"),
        default="sim",
        help="the simulated car's camera (default: sim, the synthetic forward camera)",
    )
    args = ap.parse_args(argv)
    zport = args.zenoh_port or free_port()
    endpoint = f"tcp/127.0.0.1:{zport}"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    vehicle = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vehicle_agent.cli",
            "--backend",
            "sim",
            "--vehicle-id",
            args.vehicle_id,
            "--listen",
            endpoint,
            "--camera",
            args.camera,
        ],
        env=env,
        preexec_fn=die_with_parent,
    )
    station = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "station",
            "--port",
            str(args.port),
            "--viser-port",
            str(args.viser_port),
            "--vehicle-id",
            args.vehicle_id,
            "--connect",
            endpoint,
        ],
        env=env,
        preexec_fn=die_with_parent,
    )
    procs = [station, vehicle]
    stopping = SignalFlag()
    signal.signal(signal.SIGINT, stopping)
    signal.signal(signal.SIGTERM, stopping)
    code = 0
    try:
        if not wait_for_vehicle(args.port, args.timeout, procs):
            print("teleop-demo: the station did not see the vehicle in time", file=sys.stderr)
            code = 1
        else:
            print(
                f"teleop-demo: ready. dashboard http://127.0.0.1:{args.port}/  "
                f"live view http://127.0.0.1:{args.viser_port}/  (Ctrl-C to stop)",
                flush=True,
            )
            while not stopping and all(p.poll() is None for p in procs):
                time.sleep(0.2)
            if not stopping:
                print("teleop-demo: a process exited; stopping", file=sys.stderr)
                code = 1
    finally:
        stop(procs)
    raise SystemExit(code)


if __name__ == "__main__":
    main()
