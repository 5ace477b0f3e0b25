"""What the dashboard page (``web/``) needs to know about this station beyond the REST API."""

from __future__ import annotations

from fastapi import APIRouter, Request
from pydantic import BaseModel

router = APIRouter(prefix="/api")


class UiInfo(BaseModel):
    viser_port: int | None
    """Port of the viser live view on this host; None when it is not running."""
    token_required: bool
    """Mutating routes and the WebSockets need the bearer token."""


@router.get("/ui", response_model=UiInfo)
async def ui_info(request: Request) -> UiInfo:
    view = request.app.state.view
    return UiInfo(
        viser_port=None if view is None else view.port,
        token_required=request.app.state.runtime.settings.token is not None,
    )
