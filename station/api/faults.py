"""Fault injection over REST: ``POST /api/faults`` starts one, ``GET`` lists the active ones with
their remaining time, ``DELETE /api/faults`` ends them all and ``DELETE /api/faults/{id}`` one.

Each request is validated whole (422 naming the field, nothing applied). Mutating routes need the
token like every other. ``docs/reliability.md`` describes each fault and what the car does.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Annotated, Any, Literal

from fastapi import APIRouter, Body, HTTPException, Path, status
from pydantic import BaseModel, ConfigDict, Field

from station.api.deps import Authorized, Client, Runtime
from station.faults import Direction, FullError, Side, where
from teleop_core.faults import MAX_CLOCK_OFFSET_S, MAX_FAULT_DELAY_S, Fault, FaultKind

if TYPE_CHECKING:
    from station.runtime import StationRuntime

router = APIRouter(prefix="/api/faults", tags=["faults"])

Unit = Annotated[float, Field(ge=0, le=1)]
Duration = Annotated[float, Field(gt=0, le=3600)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


class Outage(_Strict):
    """Nothing gets through for ``duration_s``."""

    kind: Literal["outage"]
    direction: Direction = "both"
    duration_s: Duration


class BurstLoss(_Strict):
    """Gilbert–Elliott: per sample good -> bad with ``p_enter``, bad -> good with ``p_exit``;
    lost with ``loss_bad`` / ``loss_good`` in each state."""

    kind: Literal["burst_loss"]
    direction: Direction = "both"
    duration_s: Duration | None = None
    p_enter: Unit
    p_exit: Annotated[float, Field(gt=0, le=1)]
    loss_bad: Unit = 1.0
    loss_good: Unit = 0.0


class Duplicate(_Strict):
    kind: Literal["duplicate"]
    direction: Direction = "both"
    duration_s: Duration | None = None
    probability: Unit


class Reorder(_Strict):
    """A fraction ``probability`` of samples is held up to ``max_extra_s`` longer."""

    kind: Literal["reorder"]
    direction: Direction = "both"
    duration_s: Duration | None = None
    probability: Unit
    max_extra_s: Annotated[float, Field(gt=0, le=MAX_FAULT_DELAY_S)]


class DelayStep(_Strict):
    """``step_s`` on top of the configured delay, at once (no ramp)."""

    kind: Literal["delay_step"]
    direction: Direction = "both"
    duration_s: Duration | None = None
    step_s: Annotated[float, Field(gt=0, le=MAX_FAULT_DELAY_S)]


class ClockOffset(_Strict):
    """``offset_s`` added to every stamp ``side`` sends."""

    kind: Literal["clock_offset"]
    side: Side
    duration_s: Duration | None = None
    offset_s: Annotated[float, Field(ge=-MAX_CLOCK_OFFSET_S, le=MAX_CLOCK_OFFSET_S)]


FaultRequest = Annotated[
    Outage | BurstLoss | Duplicate | Reorder | DelayStep | ClockOffset,
    Field(discriminator="kind"),
]


class ActiveFault(BaseModel):
    """A fault as started: its request, id, start (station clock, s) and remaining time (s;
    null: until cleared)."""

    model_config = ConfigDict(extra="allow")

    id: int
    kind: str
    duration_s: float | None
    started_s: float
    remaining_s: float | None


class FaultList(BaseModel):
    active: list[ActiveFault]


def _fault(req: Outage | BurstLoss | Duplicate | Reorder | DelayStep | ClockOffset) -> Fault:
    kind = FaultKind(req.kind)
    if isinstance(req, BurstLoss):
        return Fault(
            0, kind, p_enter=req.p_enter, p_exit=req.p_exit, loss_bad=req.loss_bad,
            loss_good=req.loss_good,
        )  # fmt: skip
    if isinstance(req, Duplicate):
        return Fault(0, kind, probability=req.probability)
    if isinstance(req, Reorder):
        return Fault(0, kind, probability=req.probability, delay_s=req.max_extra_s)
    if isinstance(req, DelayStep):
        return Fault(0, kind, delay_s=req.step_s)
    if isinstance(req, ClockOffset):
        return Fault(0, kind, offset_s=req.offset_s)
    return Fault(0, kind)


def _active(rt: Runtime) -> FaultList:
    now = time.monotonic()
    return FaultList(active=[ActiveFault(**d) for d in rt.faults.as_list(now)])


@router.get("", response_model=FaultList)
async def list_faults(rt: Runtime) -> FaultList:
    return _active(rt)


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=ActiveFault,
    dependencies=[Authorized],
    responses={
        409: {"description": "too many faults at once"},
        422: {"description": "a field is invalid; nothing was applied"},
    },
)
async def add_fault(
    rt: Runtime, client: Client, req: Annotated[FaultRequest, Body()]
) -> ActiveFault:
    """Start one fault now; it is visible in ``GET /api/faults``, ``/api/state`` (``faults``)
    and the telemetry frame until it ends."""
    forward, back = where(
        FaultKind(req.kind), getattr(req, "direction", None), getattr(req, "side", None)
    )
    now = time.monotonic()
    try:
        entry = rt.faults.add(
            _fault(req), forward, back, req.duration_s, req.model_dump(mode="json"), now
        )
    except FullError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    rt.event("fault", f"{entry.fault.id} {req.kind}")
    rt.audit.record("fault_injected", "rest", client, f"{entry.fault.id} {req.kind}")
    return ActiveFault(**entry.as_dict(now))


@router.delete("", response_model=FaultList, dependencies=[Authorized])
async def clear_faults(rt: Runtime, client: Client) -> FaultList:
    """End every fault at once."""
    if rt.faults.clear():
        rt.event("faults_cleared")
        rt.audit.record("fault_cleared", "rest", client, "all")
    return _active(rt)


@router.delete(
    "/{fault_id}",
    response_model=FaultList,
    dependencies=[Authorized],
    responses={404: {"description": "no such active fault"}},
)
async def end_fault(rt: Runtime, client: Client, fault_id: Annotated[int, Path(ge=0)]) -> FaultList:
    if not rt.faults.remove(fault_id):
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no active fault {fault_id}")
    rt.event("fault_end", str(fault_id))
    rt.audit.record("fault_cleared", "rest", client, str(fault_id))
    return _active(rt)


def state(rt: StationRuntime, now_s: float) -> dict[str, Any]:
    """The ``faults`` entry of ``/api/state`` and the telemetry frame: the active faults, the
    back link's injected counts (here) and the forward link's (from the vehicle's status)."""
    vs = rt.link.status
    return {
        "active": rt.faults.as_list(now_s),
        "injected": {
            "back": rt.controller.faults.counters.as_dict(),
            "forward": (vs or {}).get("faults", {}).get("injected"),
        },
        "dropped": {
            "back": rt.controller.back.counters.faulted,
            "forward": (vs or {}).get("faults", {}).get("dropped"),
        },
    }
