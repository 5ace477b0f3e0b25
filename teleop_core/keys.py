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
``alive``          liveliness token            (none)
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
    alive: str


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
        alive=f"{root}/alive",
    )


ALL_VEHICLES_ALIVE = f"{PREFIX}/*/alive"
"""Liveliness selector matching every vehicle's token (for discovery by a station)."""
