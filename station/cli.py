"""``teleop-station``: the operator station (FastAPI + zenoh + operator loop + viser).

Every option is also settable from the environment (prefix ``STATION_``). Invalid settings, or a
non-loopback bind without a token, exit 2 saying why.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Generator, Sequence
from types import FrameType

import uvicorn
from fastapi import FastAPI
from pydantic import ValidationError

from station.runtime import StationRuntime
from station.settings import StationSettings
from teleop_runtime.linksec import INSECURE_WARNING
from teleop_runtime.logfmt import LOG_FORMATS, configure_logging
from teleop_runtime.realtime import freeze_heap
from teleop_runtime.settings import link_refusal_of

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop-station", description=__doc__.split("\n\n")[0])
    p.add_argument("--host")
    p.add_argument("--port", type=int)
    p.add_argument("--viser-port", type=int, dest="viser_port")
    p.add_argument("--no-viser", action="store_false", dest="viser", default=None)
    p.add_argument("--vehicle-id", dest="vehicle_id")
    p.add_argument("--listen", action="append", help="zenoh endpoint to listen on (repeatable)")
    p.add_argument("--connect", action="append", help="zenoh endpoint to connect to (repeatable)")
    p.add_argument("--mode", choices=["peer", "client"], help="zenoh mode")
    p.add_argument("--token", help="bearer token (required off loopback)")
    p.add_argument("--input", choices=["g29", "browser", "script", "none"])
    p.add_argument("--rate", type=float, help="operator loop rate, Hz")
    p.add_argument(
        "--loop-priority",
        dest="loop_priority",
        type=int,
        help="SCHED_FIFO priority of the loop thread, 0 = normal scheduling (default 20)",
    )
    p.add_argument("--record-dir", dest="record_dir")
    p.add_argument(
        "--allowed-host",
        action="append",
        dest="allowed_hosts",
        help="a Host name requests may carry besides loopback and --host (repeatable)",
    )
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
    p.add_argument("--log-level", default=os.environ.get("STATION_LOG_LEVEL", "info"))
    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default=os.environ.get("STATION_LOG_FORMAT", "text"),
        help="text, or json: one JSON object per line (the audit trail's fields included)",
    )
    return p


def settings_from(args: argparse.Namespace) -> StationSettings:
    given = {
        k: v
        for k, v in vars(args).items()
        if v is not None and k not in ("log_level", "log_format")
    }
    return StationSettings(**given)


def _describe(exc: ValidationError) -> str:
    parts = []
    for e in exc.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "settings"
        msg = e["msg"].removeprefix("Value error, ")
        name, sep, rest = msg.partition(": ")
        if not e["loc"] and sep and " " not in name:
            loc, msg = name, rest
        parts.append(f"{loc}: {msg}")
    return "; ".join(parts)


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.log_format not in LOG_FORMATS:
        print(f"teleop-station: invalid setting log_format: {args.log_format}", file=sys.stderr)
        raise SystemExit(2)
    try:
        settings = settings_from(args)
        refusal = link_refusal_of(settings)
    except ValidationError as exc:
        print(f"teleop-station: invalid setting: {_describe(exc)}", file=sys.stderr)
        raise SystemExit(2) from None
    except ValueError as exc:
        print(f"teleop-station: invalid setting {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if refusal is not None:
        print(f"teleop-station: refusing an unauthenticated zenoh link: {refusal}", file=sys.stderr)
        raise SystemExit(2)
    configure_logging(args.log_level, args.log_format)
    if settings.insecure_link:
        log.warning(INSECURE_WARNING)
    serve(settings)


def _exit_now(limit_s: float) -> None:
    log.error(
        "shutdown still running after %.2f s: exiting now (the car was sent its e-stop)", limit_s
    )
    logging.shutdown()
    os._exit(1)


class StationServer(uvicorn.Server):
    """uvicorn's server, printing the URLs it really bound, and exiting 0 after the graceful
    shutdown that SIGINT or SIGTERM starts (uvicorn itself re-raises the signal afterwards, so
    the process would report death by signal to systemd or Docker after a clean stop)."""

    def __init__(self, config: uvicorn.Config, runtime: StationRuntime, app: FastAPI) -> None:
        super().__init__(config)
        self.runtime = runtime
        self.app = app

    @contextlib.contextmanager
    def capture_signals(self) -> Generator[None, None, None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        handlers = {
            sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)
        }
        try:
            yield
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)

    def _on_signal(self, sig: int, frame: FrameType | None) -> None:
        # stop the car now, not after uvicorn's graceful wait for open connections (seconds)
        self.runtime.controller.estop()
        if self.should_exit and sig == signal.SIGINT:
            self.force_exit = True  # a second Ctrl-C
        if not self.should_exit:
            # the shutdown's waits (connections, viser, loop, time sync) are each bounded, but
            # their sum is not: this bounds the whole, so a supervisor sees the exit in time
            limit = self.runtime.settings.shutdown_timeout_s
            timer = threading.Timer(limit, _exit_now, args=(limit,))
            timer.daemon = True
            timer.start()
        self.should_exit = True

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        for s in self.servers:
            for sock in s.sockets:
                self.runtime.bound_port = sock.getsockname()[1]
                break
        host = self.runtime.settings.host
        view = self.app.state.view
        print(
            f"teleop-station: dashboard http://{host}:{self.runtime.bound_port}/"
            + (f"  live view http://{host}:{view.port}/" if view is not None else ""),
            flush=True,
        )


def serve(settings: StationSettings) -> None:
    """Run uvicorn until SIGINT/SIGTERM; the lifespan stops the car first on the way out."""
    from station.app import create_app

    runtime = StationRuntime(settings)
    app = create_app(settings, runtime)
    freeze_heap()  # before the loop starts: the collection it does takes tens of ms
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level="warning",
        lifespan="on",
        timeout_graceful_shutdown=2,
    )
    StationServer(config, runtime, app).run()
