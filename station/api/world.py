"""The car in its world (docs/course.md): ``GET /api/world`` (pose, trail, ghost, progress,
off track) and ``GET /api/world/track`` (the track's centreline and borders), read-only."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, status

from station.api.deps import Runtime

router = APIRouter(prefix="/api/world", tags=["world"])


@router.get("")
async def world_state(rt: Runtime) -> dict[str, Any]:
    """The car's latest pose from its status, its trail, the Smith ghost (null without Smith)."""
    return rt.world.state()


@router.get("/track", responses={404: {"description": "no known track yet"}})
async def world_track(rt: Runtime) -> dict[str, Any]:
    """The track's polylines ``[[x, y], ...]`` (m): ``centre``, ``left``, ``right``."""
    g = rt.world.geometry()
    if g is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, "no track: the car reports none we know")
    return g
