"""The audit trail: one structured record per safety action, kept, logged and recorded.

A safety action is anything that changes whether or how the car may move: arm, disarm,
e-stop, a configuration change, a fault injected or cleared, a run started or stopped, the
vehicle's session or latch changing. Each record names its ``source`` (who asked: ``rest``,
``websocket``, ``viser``, ``wheel``, ``vehicle``, ``station``) and, for network sources, the
client address. Records go to the ``station.audit`` logger (one line each; JSON lines with
``--log-format json``), to every open recording (topic ``/audit``) and to a bounded buffer that
``GET /api/events`` reads.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Literal

log = logging.getLogger("station.audit")

Source = Literal["rest", "websocket", "viser", "wheel", "vehicle", "station", "run"]

AUDIT_KEEP = 1000
"""Records kept for ``GET /api/events``."""


@dataclass(frozen=True)
class AuditEvent:
    seq: int
    """1, 2, ... in the order recorded."""
    time_unix_s: float
    """Wall clock, s since the epoch."""
    t_station_s: float
    """Station monotonic clock, s."""
    action: str
    source: Source
    client: str | None
    """``host:port`` of the client that asked, for network sources."""
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class AuditLog:
    """Thread-safe: REST, viser and the operator loop all record. The log, the sinks and
    ``GET /api/events`` see the records in one order, that of their ``seq``."""

    def __init__(self, keep: int = AUDIT_KEEP) -> None:
        if keep < 1:
            raise ValueError("require keep >= 1")
        self._lock = threading.Lock()
        """Guards the kept records (readers take it)."""
        self._order = threading.Lock()
        """Held from numbering a record until the log and every sink have it, so two threads'
        records cannot reach the log in one order and the sinks or the buffer in the other."""
        self._events: deque[AuditEvent] = deque(maxlen=keep)
        self._seq = 0
        self.sinks: list[Callable[[AuditEvent], None]] = []

    def record(
        self, action: str, source: Source, client: str | None = None, detail: str = ""
    ) -> AuditEvent:
        with self._order:
            with self._lock:
                self._seq += 1
                event = AuditEvent(
                    self._seq, time.time(), time.monotonic(), action, source, client, detail
                )
                self._events.append(event)
            log.info(
                "audit %s from %s%s%s",
                action,
                source,
                f" ({client})" if client else "",
                f": {detail}" if detail else "",
                extra={"fields": {"audit": True, **event.as_dict()}},
            )
            for sink in list(self.sinks):
                sink(event)
        return event

    def last(self, n: int) -> list[AuditEvent]:
        """The newest ``n`` records, oldest first."""
        if n < 0:
            raise ValueError("require n >= 0")
        with self._lock:
            events = list(self._events)
        return events[-n:] if n else []
