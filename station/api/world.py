"""The car in its world (docs/course.md): ``GET /api/world`` (pose, trail, ghost, progress,
off track) and ``GET /api/world/track`` (the track's centreline and borders), read-only.

The dashboard's map asks for the world ten times a second, and the trail holds up to 600
points: the map asks only for the points after those it has (``trail_since``), and the answer
is written with ``json.dumps`` directly, not through FastAPI's ``jsonable_encoder``, which walks
every point and takes several times as long on the event loop while every other request and
WebSocket waits (docs/course.md)."""

from __future__ import annotations

import json
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Response, status

from station.api.deps import Runtime

router = APIRouter(prefix="/api/world", tags=["world"])


WORLD_SCHEMA = {"content": {"application/json": {"schema": {"type": "object"}}}}


@router.get("", response_class=Response, responses={200: WORLD_SCHEMA})
async def world_state(
    rt: Runtime,
    trail_since: Annotated[
        int | None,
        Query(
            ge=0,
            description="the number of the first trail point wanted (`trail_end` of the "
            "previous answer); absent: the whole trail",
        ),
    ] = None,
) -> Response:
    """The car's latest pose from its status, its trail, the Smith ghost (null without Smith).
    ``trail`` holds the points numbered ``trail_from`` to ``trail_end`` (exclusive) of those the
    station holds, ``trail_start`` to ``trail_end``: the points after ``trail_since`` when the
    station still holds them all, else the whole trail."""
    body = json.dumps(rt.world.state(trail_since), allow_nan=False, separators=(",", ":"))
    return Response(body, media_type="application/json")


@router.get("/track", responses={404: {"description": "no known track yet"}})
async def world_track(rt: Runtime) -> dict[str, Any]:
    """The track's polylines ``[[x, y], ...]`` (m): ``centre``, ``left``, ``right``."""
    g = rt.world.geometry()
    if g is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no track: the car reports none we know")
    return g
