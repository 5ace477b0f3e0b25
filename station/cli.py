"""``teleop-station``: the operator station (FastAPI + zenoh + operator loop + viser).

Every option is also settable from the environment (prefix ``STATION_``). Invalid settings, or a
non-loopback bind without a token, exit 2 saying why.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from typing import Any

import uvicorn
from pydantic import ValidationError

from station.settings import StationSettings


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
    p.add_argument("--record-dir", dest="record_dir")
    p.add_argument("--log-level", default=os.environ.get("STATION_LOG_LEVEL", "info"))
    return p


def settings_from(args: argparse.Namespace) -> StationSettings:
    given = {k: v for k, v in vars(args).items() if v is not None and k != "log_level"}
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
    try:
        settings = settings_from(args)
    except ValidationError as exc:
        print(f"teleop-station: invalid setting: {_describe(exc)}", file=sys.stderr)
        raise SystemExit(2) from None
    logging.basicConfig(
        level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )
    serve(settings)


def serve(settings: StationSettings) -> None:
    """Run uvicorn until SIGINT/SIGTERM; the lifespan stops the car first on the way out."""
    from station.app import create_app
    from station.runtime import StationRuntime

    runtime = StationRuntime(settings)
    app = create_app(settings, runtime)
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_level="warning",
        lifespan="on",
        timeout_graceful_shutdown=2,
    )
    server = uvicorn.Server(config)

    original_startup = server.startup

    async def startup(sockets: Any = None) -> None:
        await original_startup(sockets)
        for s in server.servers:
            for sock in s.sockets:
                runtime.bound_port = sock.getsockname()[1]
                break
        view = app.state.view
        print(
            f"teleop-station: dashboard http://{settings.host}:{runtime.bound_port}/"
            + (f"  live view http://{settings.host}:{view.port}/" if view is not None else ""),
            flush=True,
        )

    server.startup = startup  # type: ignore[method-assign]
    server.run()  # uvicorn turns SIGINT and SIGTERM into a graceful shutdown (the lifespan's exit)
