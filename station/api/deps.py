"""Dependencies shared by the routes: the runtime, the client's address, and the token and
``Origin`` checks (the ``Host``, same-origin and content-type checks run before any route, in
:mod:`station.api.guard`).

They are ``async def``: FastAPI runs a plain ``def`` dependency or route in a worker thread,
and the hop (two thread wake-ups and GIL hand-overs per request) costs more than the work. Every
route that only reads or writes memory is ``async def`` for the same reason; those that touch
files (recordings) stay ``def`` so a slow disk never blocks the event loop.
"""

from __future__ import annotations

import hashlib
import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, WebSocket, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from station.runtime import StationRuntime


async def get_runtime(request: Request) -> StationRuntime:
    runtime: StationRuntime = request.app.state.runtime
    return runtime


Runtime = Annotated[StationRuntime, Depends(get_runtime)]


async def client_address(request: Request) -> str | None:
    """``host:port`` of the peer that sent the request (for the audit trail)."""
    c = request.client
    return None if c is None else f"{c.host}:{c.port}"


Client = Annotated[str | None, Depends(client_address)]


def _token_ok(expected: str | None, given: str | None) -> bool:
    """Constant-time: both sides are hashed first, so neither the content nor the length of
    the expected token shows in the time a comparison takes."""
    if expected is None:
        return True
    if given is None:
        return False
    a = hashlib.sha256(given.encode()).digest()
    b = hashlib.sha256(expected.encode()).digest()
    return hmac.compare_digest(a, b)


def _bearer(header: str | None) -> str | None:
    if header is None:
        return None
    scheme, _, value = header.partition(" ")
    return value.strip() if scheme.lower() == "bearer" else None


bearer_scheme = HTTPBearer(
    auto_error=False,
    description="The station's token (``--token`` / ``STATION_TOKEN``); needed by every "
    "mutating route when one is set.",
)
"""Declared so that OpenAPI lists the scheme (Swagger's Authorize button sends it)."""


async def require_token(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer_scheme)],
) -> None:
    """Mutating routes: with a token configured, ``Authorization: Bearer <token>`` or 401."""
    expected = request.app.state.runtime.settings.token
    given = None if credentials is None else credentials.credentials
    if not _token_ok(expected, given):
        raise HTTPException(
            status_code=status.HTTP_401_UNAUTHORIZED,
            detail="missing or wrong bearer token",
            headers={"WWW-Authenticate": "Bearer"},
        )


Authorized = Depends(require_token)


def allowed_origins(runtime: StationRuntime) -> set[str]:
    s = runtime.settings
    port = runtime.bound_port or s.port
    own = {f"http://{h}:{port}" for h in (s.host, "127.0.0.1", "localhost", "[::1]")}
    return own | set(s.allowed_origins)


def websocket_refusal(ws: WebSocket, runtime: StationRuntime) -> str | None:
    """Why a WebSocket must be refused (foreign ``Origin``, missing or wrong token), or None.

    Browsers cannot set headers on a WebSocket, so the token may also come as ``?token=``.
    """
    origin = ws.headers.get("origin")
    if origin is not None and origin not in allowed_origins(runtime):
        return f"origin {origin} not allowed"
    given = _bearer(ws.headers.get("authorization")) or ws.query_params.get("token")
    if not _token_ok(runtime.settings.token, given):
        return "missing or wrong token"
    return None
