"""Headless Debian Chromium through Playwright, as the machine's probe starts it."""

from __future__ import annotations

import fcntl
import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from playwright.sync_api import Browser, sync_playwright

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--headless=new",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


LOCK = Path(tempfile.gettempdir()) / "teleop-tests-chromium.lock"
_held = 0


@contextmanager
def one_browser_at_a_time() -> Iterator[None]:
    """The parallel test workers' browser sessions take turns (a lock file; re-entrant within
    a process): headless Chromium renders in software, and two at once on a 2-core machine
    starve each other's pages past their timeouts."""
    global _held
    if _held:
        yield
        return
    with open(LOCK, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        _held += 1
        try:
            yield
        finally:
            _held -= 1


def _browser_threads() -> Iterator[int]:
    """The thread ids of every Chromium process on the machine (one browser runs at a time)."""
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            if not os.readlink(f"/proc/{pid}/exe").startswith("/usr/lib/chromium/"):
                continue
            for tid in os.listdir(f"/proc/{pid}/task"):
                yield int(tid)
        except OSError:  # gone, or not ours to read
            continue


class EvenPriority(threading.Thread):
    """Keeps the browser's threads at nice 0, as the station, the car and the test run.

    Run as root, Chromium raises its compositor, IO and GPU threads to nice -8 (about six times
    the CPU share of a nice-0 thread), and on the 2-core test machine its software rendering
    then starves the processes under test beside it: the station's and the car's zenoh and
    server threads, and the tests' own. New threads are brought back within a period."""

    def __init__(self, period_s: float = 0.1) -> None:
        super().__init__(name="browser-priority", daemon=True)
        self.period_s = period_s
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.wait(self.period_s):
            for tid in _browser_threads():
                try:
                    if os.getpriority(os.PRIO_PROCESS, tid) != 0:
                        os.setpriority(os.PRIO_PROCESS, tid, 0)
                except OSError:  # the thread ended
                    continue


@contextmanager
def chromium(*extra_args: str) -> Iterator[Browser]:
    with one_browser_at_a_time(), sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[*ARGS, *extra_args])
        even = EvenPriority()
        even.start()
        try:
            yield browser
        finally:
            even.stop.set()
            browser.close()
