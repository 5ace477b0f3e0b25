"""The audit trail's order: whatever threads record at once, the log and the sinks receive the
records in the order of their ``seq``, as ``GET /api/events`` lists them."""

from __future__ import annotations

import logging
import sys
import threading
from collections.abc import Iterator

import pytest

from station.audit import AuditEvent, AuditLog


class Seqs(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.seqs: list[int] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.seqs.append(record.fields["seq"])  # type: ignore[attr-defined]


@pytest.fixture
def logged() -> Iterator[Seqs]:
    handler = Seqs()
    logger = logging.getLogger("station.audit")
    logger.addHandler(handler)
    old_level = logger.level
    logger.setLevel(logging.INFO)
    try:
        yield handler
    finally:
        logger.removeHandler(handler)
        logger.setLevel(old_level)


def test_records_of_concurrent_threads_reach_log_and_sinks_in_seq_order(logged: Seqs) -> None:
    audit = AuditLog(keep=10_000)
    sunk: list[int] = []

    def sink(event: AuditEvent) -> None:
        sunk.append(event.seq)

    audit.sinks.append(sink)
    threads, per_thread = 4, 500
    start = threading.Barrier(threads)

    def work(k: int) -> None:
        start.wait()
        for i in range(per_thread):
            audit.record("config", "rest", f"127.0.0.1:{k}", str(i))

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as the interpreter can
    try:
        pool = [threading.Thread(target=work, args=(k,)) for k in range(threads)]
        for t in pool:
            t.start()
        for t in pool:
            t.join()
    finally:
        sys.setswitchinterval(old)
    every = list(range(1, threads * per_thread + 1))
    assert [e.seq for e in audit.last(threads * per_thread)] == every
    assert logged.seqs == every
    assert sunk == every
