"""What every request must satisfy before any route runs, so that a web page the operator
happens to visit cannot use the API (``docs/security.md``):

* its ``Host`` is an allowed host (loopback names, the bound address, ``allowed_hosts``), else
  400: a page whose name was rebound to 127.0.0.1 (DNS rebinding) sends its own name;
* a mutating request (``POST``, ``PUT``, ``PATCH``, ``DELETE``) is same-origin: an ``Origin``
  header, if present, is this server's own origin (or in ``allowed_origins``), and a
  ``Sec-Fetch-Site`` header, if present, says ``same-origin`` or ``none``; otherwise 403.
  Requests without either header do not come from a browser page (curl, scripts) and pass;
* a mutating request's body is JSON: a ``Content-Type`` other than ``application/json``, or a
  body without one, is 415. That also turns every cross-origin write into a request a browser
  must preflight, which this server never grants.

A pure ASGI middleware: it answers before FastAPI's routing, for HTTP and WebSocket alike (a
WebSocket with a foreign ``Host`` is closed before it is accepted).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Collection
from typing import Any

from starlette.types import ASGIApp, Receive, Scope, Send

MUTATING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})
SAME_SITE_FETCH = frozenset({"same-origin", "none"})


def host_name(host_header: str) -> str:
    """The name part of a ``Host`` header, lower case: ``[::1]:80`` -> ``::1``."""
    h = host_header.strip().lower()
    if h.startswith("["):
        return h[1 : h.find("]")] if "]" in h else h
    name, sep, port = h.rpartition(":")
    return name if sep and port.isdigit() and ":" not in name else h


def allowed_hosts(bound: str, extra: Collection[str]) -> frozenset[str]:
    return LOOPBACK_HOSTS | {host_name(bound)} | {host_name(h) for h in extra}


def refusal(
    method: str,
    headers: dict[str, str],
    hosts: Collection[str],
    origins: Collection[str],
    scheme: str = "http",
) -> tuple[int, str] | None:
    """``(status, reason)`` if the request must be refused, else None (see the module doc)."""
    host = headers.get("host")
    if host is None or host_name(host) not in hosts:
        return 400, (
            f"host {host!r} is not allowed: use a loopback address or the bound one, "
            "or add the name to STATION_ALLOWED_HOSTS"
        )
    if method not in MUTATING:
        return None
    origin = headers.get("origin")
    if origin is not None:
        own = {f"{scheme}://{host.strip().lower()}"}
        if origin.lower() not in own and origin not in origins:
            return 403, f"cross-origin request from {origin} refused"
    site = headers.get("sec-fetch-site")
    if site is not None and site.lower() not in SAME_SITE_FETCH:
        return 403, f"cross-site request (Sec-Fetch-Site: {site}) refused"
    ctype = headers.get("content-type")
    has_body = headers.get("content-length", "0") != "0" or "transfer-encoding" in headers
    if ctype is not None:
        if ctype.split(";", 1)[0].strip().lower() != "application/json":
            return 415, f"Content-Type {ctype} refused: send the body as application/json"
    elif has_body:
        return 415, "a body needs Content-Type: application/json"
    return None


class BrowserGuard:
    """The checks of the module docstring around ``app``. ``hosts`` and ``origins`` are called
    per request (the bound port is known only once the server runs)."""

    def __init__(
        self,
        app: ASGIApp,
        hosts: Callable[[], Collection[str]],
        origins: Callable[[], Collection[str]],
    ) -> None:
        self.app = app
        self.hosts = hosts
        self.origins = origins

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope["headers"]}
        method = scope.get("method", "GET") if scope["type"] == "http" else "GET"
        scheme = "https" if scope.get("scheme") in ("https", "wss") else "http"
        why = refusal(method, headers, self.hosts(), self.origins(), scheme)
        if why is None:
            await self.app(scope, receive, send)
            return
        status, reason = why
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 1008, "reason": reason})
            return
        body = json.dumps({"detail": reason}).encode()
        start: dict[str, Any] = {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
        }
        await send(start)
        await send({"type": "http.response.body", "body": body})
