"""``vehicle-agent``: run the vehicle agent until SIGINT or SIGTERM.

Exit codes: 0 after a clean stop, 1 if the loop or the backend failed, 2 on invalid settings
(the message names the setting, as the command-line option and the environment variable).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Any

import zenoh
from pydantic import ValidationError

from teleop_runtime.linksec import INSECURE_WARNING
from teleop_runtime.logfmt import LOG_FORMATS, configure_logging
from teleop_runtime.realtime import freeze_heap
from teleop_runtime.settings import link_refusal_of
from vehicle_agent.agent import VehicleAgent, limits_from
from vehicle_agent.backends import make_backend
from vehicle_agent.settings import VehicleSettings

log = logging.getLogger("vehicle_agent")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="vehicle-agent",
        description="Vehicle side of the wave-variable teleoperation link. Every option can "
        "also be set as VEHICLE_<NAME> in the environment (e.g. VEHICLE_WATCHDOG_S=0.3).",
    )
    p.add_argument("--backend", choices=["sim", "vesc"], help="drive backend (default sim)")
    p.add_argument("--vehicle-id", dest="vehicle_id", help="vehicle id in the keys (car0)")
    p.add_argument(
        "--listen", action="append", metavar="ENDPOINT", help="zenoh endpoint to listen on"
    )
    p.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to"
    )
    p.add_argument("--mode", choices=["peer", "client"], help="zenoh mode (default peer)")
    p.add_argument(
        "--multicast-scouting",
        dest="multicast_scouting",
        action="store_const",
        const=True,
        help="enable zenoh multicast scouting (off by default)",
    )
    p.add_argument("--rate", type=float, help="loop rate, Hz (default 200)")
    p.add_argument(
        "--loop-priority",
        dest="loop_priority",
        type=int,
        help="SCHED_FIFO priority of the loop thread, 0 = normal scheduling (default 20)",
    )
    p.add_argument("--serial", help="VESC serial port (default /dev/ttyACM0)")
    p.add_argument("--watchdog-s", dest="watchdog_s", type=float, help="watchdog timeout, s")
    p.add_argument("--decel", type=float, help="braking deceleration, m/s² (default 5)")
    p.add_argument("--max-speed", dest="max_speed", type=float, help="speed limit, m/s")
    p.add_argument("--max-steer-rad", dest="max_steer_rad", type=float, help="steering limit")
    p.add_argument("--max-accel", dest="max_accel", type=float, help="acceleration limit")
    p.add_argument("--seed", type=int, help="seed of the link emulator's random draws")
    p.add_argument(
        "--zenoh-config",
        dest="zenoh_config_file",
        metavar="FILE",
        help="zenoh JSON5 config the zenoh options are written over (TLS, access control)",
    )
    p.add_argument(
        "--insecure-link",
        dest="insecure_link",
        action="store_const",
        const=True,
        help="accept a non-loopback zenoh endpoint without mutual TLS (anyone reaching it "
        "can drive the car)",
    )
    p.add_argument("--log-level", default="INFO", help="logging level (default INFO)")
    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default="text",
        help="text, or json: one JSON object per line",
    )
    return p


def _setting_error(e: ValidationError) -> str:
    lines = []
    for err in e.errors():
        loc = [str(x) for x in err["loc"]]
        msg = err["msg"]
        name = loc[0] if loc else msg.split(":", 1)[0].removeprefix("Value error, ")
        if not loc and ":" in msg:
            msg = msg.split(":", 1)[1].strip()
        option = "--" + name.replace("_", "-")
        lines.append(f"invalid setting {name} ({option} / VEHICLE_{name.upper()}): {msg}")
    return "\n".join(lines)


def load_settings(argv: Sequence[str] | None = None) -> tuple[VehicleSettings, str]:
    """Parse the command line over the environment; exits 2 naming a bad setting."""
    args = _parser().parse_args(argv)
    overrides: dict[str, Any] = {
        k: v
        for k, v in vars(args).items()
        if v is not None and k not in ("log_level", "log_format")
    }
    try:
        settings = VehicleSettings(**overrides)
        limits_from(settings)
        refusal = link_refusal_of(settings)
    except ValidationError as e:
        print(f"vehicle-agent: {_setting_error(e)}", file=sys.stderr)
        raise SystemExit(2) from None
    except (ValueError, ImportError) as e:
        print(f"vehicle-agent: invalid setting {e}", file=sys.stderr)
        raise SystemExit(2) from None
    if refusal is not None:
        print(f"vehicle-agent: refusing an unauthenticated zenoh link: {refusal}", file=sys.stderr)
        raise SystemExit(2)
    return settings, str(args.log_level)


def main(argv: Sequence[str] | None = None) -> int:
    settings, level = load_settings(argv)
    configure_logging(level, _parser().parse_args(argv).log_format)
    if settings.insecure_link:
        log.warning(INSECURE_WARNING)
    done = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        log.info("received %s, stopping", signal.Signals(signum).name)
        done.set()

    try:
        backend = make_backend(settings)
    except Exception as e:
        log.error("cannot open the %s backend: %s", settings.backend, e)
        return 1
    previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    agent = VehicleAgent(settings, backend)
    freeze_heap()  # before the loop starts: the collection it does takes tens of ms
    try:
        try:
            agent.start()
        except zenoh.ZError as e:
            log.error("cannot open zenoh: %s", e)
            return 1
        log.info("ready")
        while not done.is_set() and not agent.failed.is_set():
            done.wait(0.05)
    finally:
        agent.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if agent.failed.is_set():
        log.error("stopped after a loop error")
        return 1
    log.info("clean exit")
    return 0


if __name__ == "__main__":
    sys.exit(main())
