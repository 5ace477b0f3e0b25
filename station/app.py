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

import fastapi_offline
from fastapi import FastAPI, Request
from fastapi.encoders import jsonable_encoder
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

from station.api import dashboard, faults, routes, video, world, ws
from station.api.deps import allowed_origins
from station.api.guard import BrowserGuard, allowed_hosts
from station.runtime import StationRuntime
from station.settings import StationSettings

log = logging.getLogger(__name__)

WEB_DIR = Path(__file__).resolve().parent.parent / "web"
DOCS_ASSETS = Path(fastapi_offline.__file__).resolve().parent / "static"
"""Swagger UI's and ReDoc's files, served by the station itself (no CDN: works offline)."""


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
        docs_url=None,
        redoc_url=None,
        responses={
            400: {"description": "the body could not be parsed, or the Host is not allowed"},
            401: {"description": "missing or wrong bearer token (mutating routes, token set)"},
            403: {"description": "a cross-origin mutating request (foreign Origin)"},
            415: {"description": "a mutating request's body is not application/json"},
        },
    )
    hosts = allowed_hosts(settings.host, settings.allowed_hosts)
    app.add_middleware(
        BrowserGuard,
        hosts=lambda: hosts,
        origins=lambda: allowed_origins(rt),
    )
    app.state.runtime = rt
    app.state.view = None
    app.state.foxglove = None
    app.add_exception_handler(RequestValidationError, _validation_error)  # type: ignore[arg-type]
    app.include_router(routes.router)
    app.include_router(ws.router)
    app.include_router(dashboard.router)
    app.include_router(faults.router)
    app.include_router(video.router)
    app.include_router(world.router)
    _docs(app)
    web = settings.web_dir or WEB_DIR
    if (web / "index.html").exists():
        app.mount("/static", StaticFiles(directory=web), name="static")

        @app.get("/", include_in_schema=False)
        def index() -> FileResponse:
            return FileResponse(web / "index.html")

    return app


def _docs(app: FastAPI) -> None:
    """``/docs`` (Swagger UI) and ``/redoc`` from the station's own copies of their files."""
    app.mount("/docs-assets", StaticFiles(directory=DOCS_ASSETS), name="docs-assets")
    openapi_url = app.openapi_url or "/openapi.json"

    @app.get("/docs", include_in_schema=False)
    async def swagger() -> HTMLResponse:
        return _local_only(
            get_swagger_ui_html(
                openapi_url=openapi_url,
                title=f"{app.title} - Swagger UI",
                swagger_js_url="/docs-assets/swagger-ui-bundle.js",
                swagger_css_url="/docs-assets/swagger-ui.css",
                swagger_favicon_url="/docs-assets/favicon.png",
            )
        )

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return _local_only(
            get_redoc_html(
                openapi_url=openapi_url,
                title=f"{app.title} - ReDoc",
                redoc_js_url="/docs-assets/redoc.standalone.js",
                redoc_favicon_url="/docs-assets/favicon.png",
                with_google_fonts=False,
            )
        )


DOCS_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' blob:; worker-src 'self' blob:; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; connect-src 'self'"
)
"""The docs pages may load nothing from elsewhere (ReDoc's bundle links its logo from a CDN)."""


def _local_only(page: HTMLResponse) -> HTMLResponse:
    page.headers["Content-Security-Policy"] = DOCS_CSP
    return page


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
