"""``create_app(settings)``: the FastAPI application and its lifespan.

The lifespan opens the long-lived resources in order (runtime: zenoh session and operator loop;
viser live view; telemetry hub) and closes them in reverse order; the runtime's stop commands
the car to stop first.
"""

from __future__ import annotations

import logging
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from station.api import dashboard, faults, routes, ws
from station.runtime import StationRuntime
from station.settings import StationSettings

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


def create_app(settings: StationSettings, runtime: StationRuntime | None = None) -> FastAPI:
    rt = runtime or StationRuntime(settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        rt.start()
        view = None
        if settings.viser:
            from station.view import LiveView

            view = LiveView(rt, settings.host, settings.viser_port)
            app.state.view = view
        fox = None
        if settings.foxglove_port is not None:
            from station.foxglove_live import FoxgloveLive

            fox = FoxgloveLive(rt, settings.host, settings.foxglove_port)
            app.state.foxglove = fox
        hub = ws.TelemetryHub(rt)
        app.state.telemetry = hub
        hub.start()
        try:
            yield
        finally:
            await hub.stop()
            if fox is not None:
                fox.stop()
            if view is not None:
                view.stop()
            rt.stop()

    app = FastAPI(
        title="teleop-station",
        version="0.1.0",
        description="Operator station: wave variables with Smith and minimum-jerk predictors "
        "over a delayed zenoh link.",
        lifespan=lifespan,
        responses={
            400: {"description": "the request body could not be parsed"},
            401: {"description": "missing or wrong bearer token (mutating routes, token set)"},
        },
    )
    app.state.runtime = rt
    app.state.view = None
    app.state.foxglove = None
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.include_router(routes.router)
    app.include_router(ws.router)
    app.include_router(dashboard.router)
    app.include_router(faults.router)
    web = settings.web_dir or WEB_DIR
    if (web / "index.html").exists():
        app.mount("/static", StaticFiles(directory=web), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(web / "index.html")

    return app


def _json_safe(value: Any) -> Any:
    """NaN and infinities (which a request may carry and the 422 echoes) as strings."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 (``detail`` lists each field's ``loc`` and ``msg``), safe for any input."""
    return JSONResponse(
        status_code=422, content={"detail": _json_safe(jsonable_encoder(exc.errors()))}
    )
