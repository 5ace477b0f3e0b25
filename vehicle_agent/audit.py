"""The car's side of the audit trail: one structured log line (logger ``vehicle_agent.audit``)
each time its safety state changes: armed, disarmed, e-stop or watchdog latched, or a new
station session taken over. The station records the same changes as it sees them; these
lines are what the car itself did, with its own clock."""

from __future__ import annotations

import logging

from vehicle_agent.watchdog import SafetyLatch

log = logging.getLogger("vehicle_agent.audit")

State = tuple[bool, bool, bool, int | None]


class SafetyAudit:
    """Call :meth:`observe` once per tick (a tuple comparison; it logs only on a change)."""

    def __init__(self, vehicle_id: str) -> None:
        self.vehicle_id = vehicle_id
        self._seen: State = (False, False, False, None)

    def observe(self, safety: SafetyLatch, session: int | None, now_s: float) -> None:
        state = (safety.armed, safety.estop, safety.watchdog_tripped, session)
        if state == self._seen:
            return
        old, self._seen = self._seen, state
        actions = []
        if state[0] != old[0]:
            actions.append("arm" if state[0] else "disarm")
        if state[1] and not old[1]:
            actions.append("latch e-stop")
        if state[2] and not old[2]:
            actions.append("latch watchdog")
        if state[3] != old[3]:
            actions.append("session")
        for action in actions:
            log.info(
                "audit %s on %s",
                action,
                self.vehicle_id,
                extra={
                    "fields": {
                        "audit": True,
                        "action": action,
                        "source": "vehicle",
                        "vehicle_id": self.vehicle_id,
                        "t_vehicle_s": now_s,
                        "session": session,
                    }
                },
            )

    def handover(self, sessions: tuple[int | None, int] | None, now_s: float) -> None:
        """The owner released the car to a requesting station."""
        old, new = sessions if sessions is not None else (None, 0)
        log.info(
            "audit handover on %s",
            self.vehicle_id,
            extra={
                "fields": {
                    "audit": True,
                    "action": "handover",
                    "source": "vehicle",
                    "vehicle_id": self.vehicle_id,
                    "t_vehicle_s": now_s,
                    "session": new,
                    "from_session": old,
                }
            },
        )
