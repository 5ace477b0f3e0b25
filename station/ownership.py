"""Who drives the car, as this station sees it: the car's own word (its status' ``control``)
and, between statuses, the session its feedback acknowledges. Pure: no zenoh, no clocks."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

from teleop_core.wire import VehicleFeedback

Role = Literal["owner", "observer", "free", "unknown"]
"""``owner``: the car obeys this station; ``observer``: it obeys another one; ``free``: nobody
(this station's commands take it); ``unknown``: no word from the car."""


@dataclass(frozen=True)
class Ownership:
    role: Role
    vehicle_id: str
    owner: dict[str, Any] | None = None
    """The owner as the car names it (``session``, ``station``, ``identity``, ``since_s``)."""
    owner_since_unix_s: float | None = None
    """When the owner took the car, wall clock (from the car's ``since_s`` and the status' age)."""
    requests: list[dict[str, Any]] = field(default_factory=list)
    """Stations asking for the car, oldest first."""
    releasing: bool = False
    """The owner has let the car go (the car hands over once disarmed and standing)."""

    @property
    def owner_name(self) -> str:
        if self.owner is None:
            return "nobody"
        name = str(self.owner.get("station") or "another station")
        identity = self.owner.get("identity")
        return f"{name} ({identity})" if identity else name

    def refusal(self) -> str | None:
        """Why this station may not drive: ``car0 is driven by <owner> since <time>``."""
        if self.role != "observer":
            return None
        since = ""
        if self.owner_since_unix_s is not None:
            since = " since " + time.strftime(
                "%Y-%m-%d %H:%M:%S UTC", time.gmtime(self.owner_since_unix_s)
            )
        return f"{self.vehicle_id} is driven by {self.owner_name}{since}"

    def as_dict(self, session: int, requesting: bool) -> dict[str, Any]:
        return {
            "role": self.role,
            "vehicle_id": self.vehicle_id,
            "session": session,
            "owner": self.owner,
            "owner_name": self.owner_name if self.owner is not None else None,
            "owner_since_unix_s": self.owner_since_unix_s,
            "requests": self.requests,
            "releasing": self.releasing,
            "requesting": requesting,
            "refusal": self.refusal(),
        }


def ownership(
    vehicle_id: str,
    session: int,
    connected: bool,
    status: dict[str, Any] | None,
    status_age_s: float,
    feedback: VehicleFeedback | None,
    now_unix_s: float,
) -> Ownership:
    """This station's role for the car. The status' ``control`` names the owner (10 Hz); the
    feedback (every tick) acknowledges the session of the command the car acts on, which is the
    owner's, and decides between statuses and with a car that does not say."""
    if not connected:
        return Ownership("unknown", vehicle_id)
    control = status.get("control") if status is not None else None
    acked = feedback.session if feedback is not None and feedback.has_ack else None
    if not isinstance(control, dict):
        if acked is None:
            return Ownership("free", vehicle_id)
        return Ownership(
            "owner" if acked == session else "observer",
            vehicle_id,
            {"session": acked, "station": f"session {acked:08x}", "identity": "", "since_s": 0.0},
        )
    owner = control.get("owner")
    requests = list(control.get("requests") or [])
    since_unix = None
    if isinstance(owner, dict) and status is not None:
        since_unix = now_unix_s - status_age_s - (float(status["stamp_s"]) - owner["since_s"])
    owner_session = owner.get("session") if isinstance(owner, dict) else None
    # the feedback is newer than the status: a handover or a take shows there first
    if acked is not None and acked != owner_session:
        owner_session = acked
        owner = {"session": acked, "station": f"session {acked:08x}", "identity": "", "since_s": 0}
        since_unix = None
    role: Role
    if owner_session == session:
        role = "owner"
    elif owner_session is None or bool(control.get("free")):
        role = "free"
    else:
        role = "observer"
    return Ownership(
        role,
        vehicle_id,
        owner if isinstance(owner, dict) else None,
        since_unix,
        requests,
        bool(control.get("release")),
    )
