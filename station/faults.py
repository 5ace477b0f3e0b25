"""The station's fault board: the faults injected through ``POST /api/faults``, split by where
each direction is emulated (forward on the vehicle, back here).

The board is the one owner of the fault configuration. The runtime applies the back part to the
operator's back-link emulator at a tick boundary and publishes the forward part to the vehicle
(:class:`teleop_core.faults.FaultConfig`) at once on a change and with every configuration
re-publication, so the vehicle's lease (``FAULT_LEASE_S``) stays renewed while the station runs.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Literal

from teleop_core.faults import MAX_FAULTS, Fault, FaultConfig, FaultKind

Direction = Literal["forward", "back", "both"]
Side = Literal["station", "vehicle"]


@dataclass(frozen=True)
class BoardEntry:
    """One injected fault: its request as given, and where it acts."""

    fault: Fault
    """Kind and parameters (``until_s`` on the station clock)."""
    forward: bool
    back: bool
    started_s: float
    duration_s: float | None
    request: dict[str, Any]

    def remaining_s(self, now_s: float) -> float | None:
        return None if self.duration_s is None else max(self.fault.until_s - now_s, 0.0)

    def as_dict(self, now_s: float) -> dict[str, Any]:
        return {
            "id": self.fault.id,
            **self.request,
            "started_s": self.started_s,
            "remaining_s": self.remaining_s(now_s),
        }


class FullError(RuntimeError):
    """The board already holds :data:`teleop_core.faults.MAX_FAULTS` faults."""


class FaultBoard:
    """Thread-safe; ``version`` changes on every add, removal and expiry seen."""

    def __init__(self, vehicle_id: str) -> None:
        self.vehicle_id = vehicle_id
        self._lock = threading.Lock()
        self._entries: dict[int, BoardEntry] = {}
        self._next_id = 1
        self.version = 0
        self.on_expired: Callable[[list[int]], None] | None = None
        """Called with the ids of faults that ran out (not those removed), outside the lock."""

    def add(
        self,
        fault: Fault,
        forward: bool,
        back: bool,
        duration_s: float | None,
        request: dict[str, Any],
        now_s: float,
    ) -> BoardEntry:
        """Start ``fault`` (its id is assigned here) now, for ``duration_s`` (None: until
        cleared); FullError when the board is full."""
        with self._lock:
            expired = self._prune(now_s)
            if len(self._entries) >= MAX_FAULTS:
                raise FullError(f"at most {MAX_FAULTS} faults at once")
            until = math.inf if duration_s is None else now_s + duration_s
            entry = BoardEntry(
                replace(fault, id=self._next_id, until_s=until),
                forward,
                back,
                now_s,
                duration_s,
                request,
            )
            self._entries[entry.fault.id] = entry
            self._next_id += 1
            self.version += 1
        self._expired(expired)
        return entry

    def remove(self, fault_id: int) -> bool:
        with self._lock:
            found = self._entries.pop(fault_id, None) is not None
            if found:
                self.version += 1
            return found

    def clear(self) -> int:
        with self._lock:
            n = len(self._entries)
            if n:
                self._entries.clear()
                self.version += 1
            return n

    def _prune(self, now_s: float) -> list[int]:
        gone = [i for i, e in self._entries.items() if e.fault.until_s <= now_s]
        for i in gone:
            del self._entries[i]
        if gone:
            self.version += 1
        return gone

    def _expired(self, ids: list[int]) -> None:
        if ids and self.on_expired is not None:
            self.on_expired(ids)

    def active(self, now_s: float) -> list[BoardEntry]:
        with self._lock:
            expired = self._prune(now_s)
            entries = list(self._entries.values())
        self._expired(expired)
        return entries

    def back_faults(self, now_s: float) -> list[Fault]:
        """The faults the station's back-link emulator applies (station clock)."""
        return [e.fault for e in self.active(now_s) if e.back]

    def forward_config(self, now_s: float) -> FaultConfig:
        """The vehicle's part, with remaining times (the vehicle counts on its own clock)."""
        entries = [e for e in self.active(now_s) if e.forward]
        return FaultConfig(
            vehicle_id=self.vehicle_id,
            version=self.version,
            faults=tuple(
                (replace(e.fault, until_s=math.inf), e.remaining_s(now_s)) for e in entries
            ),
        )

    def as_list(self, now_s: float) -> list[dict[str, Any]]:
        return [e.as_dict(now_s) for e in self.active(now_s)]


def where(kind: FaultKind, direction: Direction | None, side: Side | None) -> tuple[bool, bool]:
    """(forward, back): which emulators act on a fault. A clock offset acts on the side whose
    clock it shifts (the vehicle's with the forward direction's faults)."""
    if kind is FaultKind.CLOCK_OFFSET:
        return side == "vehicle", side == "station"
    return direction in ("forward", "both"), direction in ("back", "both")
