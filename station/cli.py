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
from typing import NoReturn

import uvicorn
from fastapi import FastAPI

from station.runtime import StationRuntime
from station.settings import StationSettings
from teleop_runtime.cli import add_settings_arguments, load
from teleop_runtime.closing import finish
from teleop_runtime.linksec import INSECURE_WARNING
from teleop_runtime.logfmt import LOG_FORMATS, configure_logging
from teleop_runtime.realtime import freeze_heap
from teleop_runtime.settings import link_refusal_of

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop-station",
        description=__doc__.split("\n\n")[0] + " Every setting is a flag below and an "
        "environment variable STATION_<NAME>; the flag wins.",
    )
    add_settings_arguments(
        p,
        StationSettings,
        aliases={"zenoh_config_file": ["--zenoh-config"], "allowed_hosts": ["--allowed-host"]},
    )
    p.add_argument(
        "--log-level",
        default=os.environ.get("STATION_LOG_LEVEL", "info"),
        help="logging level (default: info; env STATION_LOG_LEVEL)",
    )
    p.add_argument(
        "--log-format",
        choices=LOG_FORMATS,
        default=os.environ.get("STATION_LOG_FORMAT", "text"),
        help="text, or json: one JSON object per line, the audit trail's fields included "
        "(default: text; env STATION_LOG_FORMAT)",
    )
    return p


def settings_from(args: argparse.Namespace) -> StationSettings:
    """The settings the command line gives over the environment; exits 2 naming a bad one."""
    return load(StationSettings, args, "teleop-station")


def main(argv: Sequence[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.log_format not in LOG_FORMATS:
        print(f"teleop-station: invalid setting log_format: {args.log_format}", file=sys.stderr)
        raise SystemExit(2)
    settings = settings_from(args)
    try:
        refusal = link_refusal_of(settings)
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


def run() -> NoReturn:
    """The command line's entry point: :func:`main`, then the process ends once the station's
    shutdown is done (:func:`~teleop_runtime.closing.finish`)."""
    main()
    finish(0)


def _exit_now(limit_s: float) -> None:
    log.error(
        "shutdown still running after %.2f s: exiting now (the car was sent its e-stop)", limit_s
    )
    finish(1)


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
        # stop the car now, not after uvicorn's graceful wait for open connections (seconds).
        # From a thread of its own: the handler runs in the main thread between two bytecodes,
        # perhaps of a REST handler inside the controller's lock, which it would then wait
        # for forever; the thread takes the lock as soon as the handler has returned.
        threading.Thread(
            target=self.runtime.controller.estop, name="signal-estop", daemon=True
        ).start()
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

    async def shutdown(self, sockets: list[socket.socket] | None = None) -> None:
        # uvicorn waits for open responses before the lifespan ends: end the video streams
        self.runtime.video.close_streams()
        await super().shutdown(sockets)

    async def startup(self, sockets: list[socket.socket] | None = None) -> None:
        await super().startup(sockets)
        for s in self.servers:
            for sock in s.sockets:
                self.runtime.bound_port = sock.getsockname()[1]
                break
        host = self.runtime.settings.host
        view = self.app.state.view
        fox = self.app.state.foxglove
        print(
            f"teleop-station: dashboard http://{host}:{self.runtime.bound_port}/"
            + (f"  live view http://{host}:{view.port}/" if view is not None else "")
            + (f"  foxglove ws://{host}:{fox.port}" if fox is not None else ""),
            flush=True,
        )


def server_config(app: FastAPI, settings: StationSettings) -> uvicorn.Config:
    """uvicorn's configuration of the station's server, as its settings describe it."""
    return uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level="warning",
        lifespan="on",
        timeout_graceful_shutdown=2,
        ws_per_message_deflate=settings.ws_deflate,
    )


def serve(settings: StationSettings) -> None:
    """Run uvicorn until SIGINT/SIGTERM; the lifespan stops the car first on the way out."""
    from station.app import create_app

    runtime = StationRuntime(settings)
    app = create_app(settings, runtime)
    freeze_heap()  # before the loop starts: the collection it does takes tens of ms
    StationServer(server_config(app, settings), runtime, app).run()
