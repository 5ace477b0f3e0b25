"""REST routes: health, configuration, state, arm/e-stop, runs, recordings."""

from __future__ import annotations

import math
import time
from typing import Annotated, Any

from fastapi import APIRouter, Body, HTTPException, Query, status
from fastapi.responses import FileResponse
from pydantic import BaseModel, Field

from station.api import faults
from station.api.deps import Authorized, Client, Runtime
from station.config import ConfigError, ConfigPatch, LiveConfig
from station.runs import RunRequest

router = APIRouter(prefix="/api")


class VehicleHealth(BaseModel):
    id: str
    role: str
    """``owner`` (this station drives it), ``observer`` (another does), ``free``, ``unknown``."""
    connected: bool
    alive: bool
    feedback_age_s: float | None
    status: dict[str, Any] | None


class Health(BaseModel):
    status: str
    vehicle: VehicleHealth


class Accepted(BaseModel):
    id: str


class ArmState(BaseModel):
    armed: bool
    estop: bool


class RecordingState(BaseModel):
    recording: bool
    path: str | None


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


@router.get("/health", response_model=Health)
async def health(rt: Runtime) -> Health:
    now = time.monotonic()
    c = rt.controller
    age = now - c.feedback_at
    return Health(
        status="ok",
        vehicle=VehicleHealth(
            id=rt.vehicle_id,
            role=rt.ownership.role,
            connected=c.vehicle_connected(now),
            alive=rt.link.alive,
            feedback_age_s=_finite(age),
            status=rt.link.status,
        ),
    )


@router.get("/config", response_model=LiveConfig)
async def get_config(rt: Runtime) -> LiveConfig:
    return rt.store.current


@router.patch(
    "/config",
    response_model=LiveConfig,
    dependencies=[Authorized],
    responses={422: {"description": "a field is invalid; nothing was applied"}},
)
def patch_config(rt: Runtime, client: Client, patch: Annotated[ConfigPatch, Body()]) -> LiveConfig:
    """Partial update, validated whole: any invalid field gives 422 naming it, and nothing is
    applied. Link settings reach the vehicle at once (and are re-published every 0.5 s)."""
    update = patch.model_dump(exclude_unset=True)
    try:
        new = rt.store.patch(update, source="api")
    except ConfigError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=exc.errors) from None
    rt.audit.record("config", "rest", client, " ".join(f"{k}={v}" for k, v in update.items()))
    return new


@router.get("/state")
async def get_state(rt: Runtime) -> dict[str, Any]:
    snap = rt.controller.snapshot.as_dict()
    now = time.monotonic()
    c = rt.controller
    snap["vehicle"] = {
        "connected": c.vehicle_connected(now),
        "alive": rt.link.alive,
        "status": rt.link.status,
    }
    snap["loop"] = rt.stats.as_dict(rt.loop, now)
    snap["link"] = {
        "received": c.received,
        "dropped": c.drop_counts(),
        "status_dropped": rt.link.status_dropped,
        "time_queries": rt.link.time_queries,
        "time_replies": rt.link.time_replies,
    }
    snap["config"] = rt.store.current.model_dump(mode="json")
    snap["config_version"] = rt.store.version
    snap["faults"] = faults.state(rt, now)
    snap["insecure_link"] = rt.settings.insecure_link
    snap["video"] = rt.video.state(now)
    snap["control"] = rt.control_state()
    snap["vehicle_id"] = rt.vehicle_id
    return snap


@router.get("/perf")
async def get_perf(rt: Runtime) -> dict[str, Any]:
    """Timing samples gathered since the previous call (``teleop_runtime.perf.PerfProbe``; the
    live benchmark reads them, docs/performance.md): the loop's period jitter and busy time,
    tick start -> command handed to zenoh, feedback age on arrival and when acted on, s."""
    return rt.perf.drain(
        ticks=rt.loop.ticks,
        overruns=rt.loop.overruns,
        rate_hz=rt.settings.rate,
        scheduling=rt.loop.policy,
    )


OBSERVER_409: dict[int | str, dict[str, Any]] = {
    409: {"description": "another station drives the car (this one observes): nothing changed"}
}


@router.post("/arm", response_model=ArmState, dependencies=[Authorized], responses=OBSERVER_409)
async def arm(rt: Runtime, client: Client) -> ArmState:
    """The explicit arm: clears the station's e-stop and the vehicle's latches. The car then
    holds still until the operator's input has been neutral once. 409 on an observer."""
    try:
        rt.arm("rest", client)
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return ArmState(armed=rt.controller.armed, estop=rt.controller.estopped)


@router.post("/disarm", response_model=ArmState, dependencies=[Authorized])
async def disarm(rt: Runtime, client: Client) -> ArmState:
    rt.disarm("rest", client)
    return ArmState(armed=rt.controller.armed, estop=rt.controller.estopped)


@router.post("/estop", response_model=ArmState, dependencies=[Authorized])
async def estop(rt: Runtime, client: Client) -> ArmState:
    """Latched until the next arm; never rate-limited."""
    rt.estop("rest", client)
    return ArmState(armed=rt.controller.armed, estop=rt.controller.estopped)


@router.post(
    "/runs",
    status_code=status.HTTP_202_ACCEPTED,
    response_model=Accepted,
    dependencies=[Authorized],
    responses={
        409: {
            "description": "a run is already going, or the car is not armed (disarmed, "
            "latched, or its arm not yet confirmed); nothing changed"
        },
        422: {"description": "a field is invalid; nothing started"},
    },
)
def start_run(rt: Runtime, client: Client, req: Annotated[RunRequest, Body()]) -> Accepted:
    """Start a scripted run on the armed car. A run never arms the car or clears a latch:
    arm first (``POST /api/arm``), wait for the car to confirm, then start the run."""
    try:
        run = rt.start_run(req, client)
    except ConfigError as exc:
        errors = [{**e, "loc": ["body", "config", *e["loc"][1:]]} for e in exc.errors]
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=errors) from None
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return Accepted(id=run.id)


@router.get("/runs")
async def list_runs(rt: Runtime) -> list[dict[str, Any]]:
    return [r.as_dict() for r in rt.runs.all()]


def _run(rt: Runtime, run_id: str) -> Any:
    run = rt.runs.get(run_id)
    if run is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND, detail=f"no run {run_id}")
    return run


@router.get("/runs/{run_id}", responses={404: {"description": "no such run"}})
async def get_run(rt: Runtime, run_id: str) -> dict[str, Any]:
    result: dict[str, Any] = _run(rt, run_id).as_dict()
    return result


def _recorded_run(rt: Runtime, run_id: str) -> Any:
    """The run whose recording is complete: 404 if unknown, 409 while it still records."""
    run = _run(rt, run_id)
    if run.status == "running":
        raise HTTPException(status.HTTP_409_CONFLICT, detail="the run is still recording")
    return run


@router.get(
    "/runs/{run_id}/recording.mcap",
    response_class=FileResponse,
    responses={404: {"description": "no such run"}, 409: {"description": "still running"}},
)
def run_mcap(rt: Runtime, run_id: str) -> FileResponse:
    run = _recorded_run(rt, run_id)
    return FileResponse(
        run.recording, media_type="application/octet-stream", filename=f"{run.id}.mcap"
    )


@router.get(
    "/runs/{run_id}/recording.csv",
    response_class=FileResponse,
    responses={404: {"description": "no such run"}, 409: {"description": "still running"}},
)
def run_csv(rt: Runtime, run_id: str) -> FileResponse:
    run = _recorded_run(rt, run_id)
    return FileResponse(rt.export_run_csv(run), media_type="text/csv", filename=f"{run.id}.csv")


class AuditRecord(BaseModel):
    seq: int
    time_unix_s: float
    t_station_s: float
    action: str
    source: str
    client: str | None
    detail: str


@router.get("/events", response_model=list[AuditRecord])
async def events(
    rt: Runtime, limit: Annotated[int, Query(ge=1, le=1000)] = 100
) -> list[AuditRecord]:
    """The newest ``limit`` audit records (safety actions), oldest first."""
    return [AuditRecord(**e.as_dict()) for e in rt.audit.last(limit)]


@router.post("/recording/start", response_model=RecordingState, dependencies=[Authorized])
def recording_start(rt: Runtime, client: Client) -> RecordingState:
    """Record the whole session (every tick) until stopped."""
    path = rt.start_session_recording()
    rt.audit.record("recording_start", "rest", client, str(path))
    return RecordingState(recording=True, path=str(path))


@router.post("/recording/stop", response_model=RecordingState, dependencies=[Authorized])
def recording_stop(rt: Runtime, client: Client) -> RecordingState:
    path = rt.stop_session_recording()
    rt.audit.record("recording_stop", "rest", client, "" if path is None else str(path))
    return RecordingState(recording=False, path=None if path is None else str(path))


class ControlState(BaseModel):
    role: str
    vehicle_id: str
    session: int
    owner: dict[str, Any] | None
    owner_name: str | None
    owner_since_unix_s: float | None
    requests: list[dict[str, Any]]
    releasing: bool
    requesting: bool
    refusal: str | None


def _control(rt: Runtime) -> ControlState:
    return ControlState(**rt.control_state())


@router.get("/control", response_model=ControlState)
async def get_control(rt: Runtime) -> ControlState:
    """Who drives the car: this station's role, the owner as the car names it, the requests."""
    return _control(rt)


@router.post(
    "/control/request",
    response_model=ControlState,
    dependencies=[Authorized],
    responses={409: {"description": "this station drives the car, or nobody does"}},
)
def control_request(rt: Runtime, client: Client) -> ControlState:
    """An observer asks the owner for the car; the owner's dashboard shows the request."""
    try:
        rt.request_control(client)
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return _control(rt)


@router.post(
    "/control/release",
    response_model=ControlState,
    dependencies=[Authorized],
    responses={
        409: {
            "description": "this station does not drive the car, nobody asks for it, or it "
            "is armed or moving; nothing changed"
        }
    },
)
def control_release(rt: Runtime, client: Client) -> ControlState:
    """The owner lets the car go to the station that asks: the car changes owner once it is
    disarmed and standing still, and the new owner must arm."""
    try:
        rt.release_control(client)
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return _control(rt)


@router.get("/vehicles")
async def vehicles(rt: Runtime) -> list[dict[str, Any]]:
    """Every car that is up (its zenoh liveliness token): id, backend, owner, state, speed, link
    delay, latch; ``selected`` marks the car this station drives or observes."""
    rows = rt.link.fleet.vehicles(time.monotonic())
    for row in rows:
        row["selected"] = row["id"] == rt.vehicle_id
    return rows


class VehicleChoice(BaseModel):
    vehicle_id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_-]{1,32}$")]


@router.post(
    "/vehicle",
    dependencies=[Authorized],
    responses={409: {"description": "the station is driving (armed or a run going)"}},
)
def choose_vehicle(
    rt: Runtime, client: Client, choice: Annotated[VehicleChoice, Body()]
) -> dict[str, Any]:
    """Drive (or observe) another car: only when not driving. The new car starts disarmed."""
    try:
        rt.switch_vehicle(choice.vehicle_id, client)
    except RuntimeError as exc:
        raise HTTPException(status.HTTP_409_CONFLICT, detail=str(exc)) from None
    return {"vehicle_id": rt.vehicle_id}
