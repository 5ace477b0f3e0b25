"""Zenoh key expressions of one vehicle, shared by the station and the vehicle agent.

Everything about vehicle ``<id>`` lives under ``teleop/<id>/`` (see ``docs/vehicle_agent.md``):

=================  =========================  ==================================================
key                direction                  payload
=================  =========================  ==================================================
``command``        station -> vehicle          :class:`teleop_core.wire.OperatorCommand`, binary
``feedback``       vehicle -> station          :class:`teleop_core.wire.VehicleFeedback`, binary
``config``         station -> vehicle          :class:`teleop_core.wire.LinkConfig`, JSON
``faults``         station -> vehicle          :class:`teleop_core.faults.FaultConfig`, JSON
``time``           queryable on the vehicle    :class:`teleop_core.wire.TimeReply`, binary
``status``         vehicle -> anyone, 10 Hz    :class:`teleop_core.wire.Status`, JSON
``perf``           queryable on the vehicle    timing samples (``teleop_runtime.perf``), JSON
``video``          vehicle -> station          :class:`teleop_core.wire.VideoFrame`, binary
``track``          queryable on the vehicle    :class:`teleop_core.wire.TrackMessage`, JSON
``control``        station -> vehicle          :class:`teleop_core.wire.ControlMessage`, JSON
``alive``          liveliness token            (none): the car is up
``alive/<backend>/<owner>/<state>``  liveliness   what the car is (:func:`describe_alive`)
=================  =========================  ==================================================

Pure: strings only, no zenoh import.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "teleop"
VEHICLE_ID_MAX_LEN = 32
_VEHICLE_ID = re.compile(r"[A-Za-z0-9_-]{1,32}")


def validate_vehicle_id(vehicle_id: str) -> str:
    """Return ``vehicle_id`` if it is 1 to 32 characters of ``[A-Za-z0-9_-]``, else ValueError.

    The restriction keeps the id a single key chunk (no ``/``, ``*``, ``$``, ``#`` or ``?``) and
    short enough for the binary header (:mod:`teleop_core.wire`).
    """
    if not isinstance(vehicle_id, str) or _VEHICLE_ID.fullmatch(vehicle_id) is None:
        raise ValueError(
            f"require vehicle id of 1 to {VEHICLE_ID_MAX_LEN} characters [A-Za-z0-9_-], "
            f"got {vehicle_id!r}"
        )
    return vehicle_id


@dataclass(frozen=True)
class VehicleKeys:
    """The key expressions of one vehicle (build with :func:`vehicle_keys`)."""

    vehicle_id: str
    root: str
    command: str
    feedback: str
    config: str
    faults: str
    time: str
    status: str
    perf: str
    video: str
    track: str
    alive: str
    control: str


def vehicle_keys(vehicle_id: str) -> VehicleKeys:
    """Key expressions under ``teleop/<vehicle_id>/``; raises ValueError on a bad id."""
    root = f"{PREFIX}/{validate_vehicle_id(vehicle_id)}"
    return VehicleKeys(
        vehicle_id=vehicle_id,
        root=root,
        command=f"{root}/command",
        feedback=f"{root}/feedback",
        config=f"{root}/config",
        faults=f"{root}/faults",
        time=f"{root}/time",
        status=f"{root}/status",
        perf=f"{root}/perf",
        video=f"{root}/video",
        track=f"{root}/track",
        alive=f"{root}/alive",
        control=f"{root}/control",
    )


ALL_VEHICLES_ALIVE = f"{PREFIX}/*/alive"
"""Liveliness selector matching every vehicle's token (for discovery by a station)."""
ALL_VEHICLES_DESCRIBED = f"{PREFIX}/*/alive/**"
"""Liveliness selector matching every vehicle's plain and descriptive tokens."""
ALL_VEHICLES_STATUS = f"{PREFIX}/*/status"
"""Every vehicle's status."""

ALIVE_STATES = ("armed", "disarmed", "latched")
_CHUNK_BAD = re.compile(r"[^A-Za-z0-9_.:-]")


def key_chunk(text: str) -> str:
    """``text`` as one key chunk: characters other than ``[A-Za-z0-9_.:-]`` become ``_``
    (never ``/``, ``*``, ``$``, ``#`` or ``?``); empty text becomes ``_``."""
    return _CHUNK_BAD.sub("_", text)[:64] or "_"


def describe_alive(vehicle_id: str, backend: str, owner: str | None, state: str) -> str:
    """The descriptive liveliness key ``teleop/<id>/alive/<backend>/<owner>/<state>``: owner is
    the driving station's name (``free`` for none), state one of :data:`ALIVE_STATES`."""
    if state not in ALIVE_STATES:
        raise ValueError(f"require state in {ALIVE_STATES}, got {state!r}")
    owner_chunk = "free" if owner is None else key_chunk(owner)
    return f"{vehicle_keys(vehicle_id).alive}/{key_chunk(backend)}/{owner_chunk}/{state}"


def parse_alive(key: str) -> tuple[str, dict[str, str] | None] | None:
    """``(vehicle_id, None)`` for a plain token, ``(vehicle_id, {"backend", "owner", "state"})``
    for a descriptive one, None for anything else."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX or parts[2] != "alive":
        return None
    try:
        vid = validate_vehicle_id(parts[1])
    except ValueError:
        return None
    if len(parts) == 3:
        return vid, None
    if len(parts) != 6 or parts[5] not in ALIVE_STATES:
        return None
    return vid, {"backend": parts[3], "owner": parts[4], "state": parts[5]}
