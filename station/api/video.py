"""The car's camera over HTTP: the latest frame, an MJPEG stream, and the frames' ages.

The image routes carry what the car sees, so they are guarded like the WebSockets: with a token
configured, ``Authorization: Bearer <token>`` or ``?token=`` (an ``<img>`` cannot send a
header), else 401; a foreign ``Origin`` or a cross-site ``Sec-Fetch-Site`` is 403, so another
site's page cannot embed the stream. ``Host`` is checked before any route (``station.api.guard``).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Request, status
from fastapi.responses import Response, StreamingResponse

from station.api.deps import Runtime, _bearer, _token_ok, allowed_origins, bearer_scheme
from station.api.guard import SAME_SITE_FETCH
from station.video import ShownFrame, VideoFeed

router = APIRouter(prefix="/api")

BOUNDARY = "frame"
KEEPALIVE_S = 1.0
"""An MJPEG stream without frames checks this often whether its client is gone, s."""


async def require_viewer(request: Request, _: Annotated[Any, Depends(bearer_scheme)]) -> None:
    """The image routes' guard (module docstring)."""
    runtime = request.app.state.runtime
    origin = request.headers.get("origin")
    if origin is not None and origin not in allowed_origins(runtime):
        raise HTTPException(status.HTTP_403_FORBIDDEN, f"cross-origin request from {origin}")
    site = request.headers.get("sec-fetch-site")
    if site is not None and site.lower() not in SAME_SITE_FETCH:
        raise HTTPException(
            status.HTTP_403_FORBIDDEN, f"cross-site request (Sec-Fetch-Site: {site})"
        )
    given = _bearer(request.headers.get("authorization")) or request.query_params.get("token")
    if not _token_ok(runtime.settings.token, given):
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            "missing or wrong token (Authorization: Bearer, or ?token=)",
            headers={"WWW-Authenticate": "Bearer"},
        )


Viewer = Depends(require_viewer)


def _headers(feed: VideoFeed, shown: ShownFrame) -> dict[str, str]:
    age = feed.served_now(shown, time.monotonic())
    return {
        "X-Frame-Age-S": f"{age:.6f}",
        "X-Frame-Seq": str(shown.frame.seq),
        "Cache-Control": "no-store",
    }


@router.get(
    "/video/frame.jpg",
    dependencies=[Viewer],
    response_class=Response,
    responses={
        200: {"content": {"image/jpeg": {}}, "description": "the latest frame shown"},
        401: {"description": "missing or wrong token"},
        404: {"description": "no camera frame yet"},
    },
)
async def frame_jpg(rt: Runtime) -> Response:
    """The latest camera frame as released by the back-link emulation; ``X-Frame-Age-S`` is
    its age since capture (station clock, s), ``X-Frame-Seq`` its number."""
    shown = rt.video.latest
    if shown is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no camera frame yet")
    return Response(shown.frame.jpeg, media_type="image/jpeg", headers=_headers(rt.video, shown))


async def _parts(request: Request, feed: VideoFeed) -> AsyncIterator[bytes]:
    loop = asyncio.get_running_loop()
    event = feed.waiter(loop)
    sent: int | None = None
    try:
        while not feed.streams_closed:
            shown = feed.latest
            if shown is not None and shown.frame.seq != sent:
                sent = shown.frame.seq
                head = "".join(
                    f"{k}: {v}\r\n"
                    for k, v in {
                        "Content-Type": "image/jpeg",
                        "Content-Length": str(len(shown.frame.jpeg)),
                        **_headers(feed, shown),
                    }.items()
                )
                yield f"--{BOUNDARY}\r\n{head}\r\n".encode() + shown.frame.jpeg + b"\r\n"
            try:
                await asyncio.wait_for(event.wait(), KEEPALIVE_S)
            except TimeoutError:
                if await request.is_disconnected():
                    return
            event.clear()
    finally:
        feed.forget(loop, event)


# not in the OpenAPI document, like the WebSockets: a response that never ends is no operation
# a schema client (Swagger, schemathesis) can call
@router.get("/video.mjpeg", dependencies=[Viewer], include_in_schema=False)
async def video_mjpeg(request: Request, rt: Runtime) -> StreamingResponse:
    """MJPEG (``multipart/x-mixed-replace``): every frame as the back-link emulation releases
    it; each part has ``X-Frame-Age-S`` and ``X-Frame-Seq`` like ``frame.jpg``."""
    return StreamingResponse(
        _parts(request, rt.video),
        media_type=f"multipart/x-mixed-replace; boundary={BOUNDARY}",
        headers={"Cache-Control": "no-store"},
    )


@router.get("/video")
async def video_state(rt: Runtime) -> dict[str, Any]:
    """The video's counters, fps, outage flag and the served frames' age and its split
    (``encode``, ``transport``, ``emulated``, ``serve``; p50 and p99, s): as in ``/api/state``;
    and ``camera``, what the car's last status says of its camera (``running``, ``failed``, or
    null: no camera or no status)."""
    status = rt.link.status
    return {**rt.video.state(time.monotonic()), "camera": (status or {}).get("camera")}
