"""``create_app(settings)``: the FastAPI application and its lifespan.

The lifespan opens the long-lived resources in order (runtime: zenoh session and operator loop;
viser live view; telemetry hub) and closes them in reverse order; the runtime's stop commands
the car to stop first.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

from station.api import routes, ws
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
        hub = ws.TelemetryHub(rt)
        app.state.telemetry = hub
        hub.start()
        try:
            yield
        finally:
            await hub.stop()
            if view is not None:
                view.stop()
            rt.stop()

    app = FastAPI(
        title="teleop-station",
        version="0.1.0",
        description="Operator station: wave variables with Smith and minimum-jerk predictors "
        "over a delayed zenoh link.",
        lifespan=lifespan,
    )
    app.state.runtime = rt
    app.state.view = None
    app.include_router(routes.router)
    app.include_router(ws.router)
    web = settings.web_dir or WEB_DIR
    if (web / "index.html").exists():
        app.mount("/static", StaticFiles(directory=web), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(web / "index.html")

    return app
