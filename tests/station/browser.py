"""Headless Debian Chromium through Playwright, as the machine's probe starts it."""

from __future__ import annotations

import fcntl
import tempfile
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


@contextmanager
def chromium(*extra_args: str) -> Iterator[Browser]:
    with one_browser_at_a_time(), sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=[*ARGS, *extra_args])
        try:
            yield browser
        finally:
            browser.close()
