"""How the suite is shared out over the test workers (``-n 2 --dist loadgroup
--no-loadscope-reorder``, pyproject.toml; measurements in docs/performance.md).

- Each test file is one unit of work, run by one worker (its module-scoped processes start
  once), except the files that open Chromium: they are one unit together (they take turns on
  one browser lock, tests/station/browser.py, so spread over two workers one would only wait).
- Units start longest first (:data:`SECONDS`), so the last ones to start are short and the
  workers finish at about the same time. Units not listed follow in collection order.

A test that fails and passes on a rerun (``--reruns 2``) is named in the summary with why its
failed try failed (the section "why tests were rerun"); the whole report of that try is in
``test-artifacts/reruns/``, so a flaky test in a CI log can be diagnosed.
"""

from __future__ import annotations

import gc
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from teleop_runtime.realtime import freeze_heap
from tests.precompile import JOBS, is_warm

BROWSER_FILES = frozenset(
    {
        "tests/station/test_dashboard_browser.py",
        "tests/station/test_docs_browser.py",
        "tests/station/test_fleet_browser.py",
        "tests/station/test_live_view_browser.py",
        "tests/station/test_security_api.py",
        "tests/station/test_video_process.py",
    }
)
"""The test files that start Chromium (through tests/station/browser.py)."""

BROWSER_GROUP = "chromium"

SECONDS = {
    BROWSER_GROUP: 400,
    "tests/reliability/test_processes.py": 125,
    "tests/reliability/test_sigterm.py": 110,
    "tests/reliability/test_link_faults.py": 90,
    "tests/packaging/test_car_extra.py": 60,
    "tests/reliability/test_openapi_fuzz.py": 60,
    "tests/teleop_bench/test_live_bench.py": 50,
    "tests/docker/test_topology.py": 45,
    "tests/station/test_station_api.py": 35,
    "tests/station/test_station_process.py": 30,
    "tests/vehicle_agent/test_ros2_backend.py": 27,
    "tests/teleop_bench/test_bench.py": 26,
    "tests/reliability/test_flood.py": 24,
    "tests/teleop_runtime/test_link_security.py": 22,
    "tests/vehicle_agent/test_agent_zenoh.py": 16,
    "tests/teleop_core/test_course.py": 16,
    "tests/teleop_bench/test_course_bench.py": 15,
}
"""Seconds a unit takes in the full suite on the 2-core test machine (rounded; from
``--durations``), for the order in which units start. Only the order matters: a stale figure
makes the workers finish less evenly, never a test fail."""


def unit(nodeid: str) -> str:
    """The unit of work (xdist group) of a test: its file, or the browser group."""
    path = nodeid.split("::", 1)[0]
    return BROWSER_GROUP if path in BROWSER_FILES else path


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    order = {id(item): i for i, item in enumerate(items)}
    for item in items:
        item.add_marker(pytest.mark.xdist_group(unit(item.nodeid)))
    items.sort(key=lambda it: (-SECONDS.get(unit(it.nodeid), 0), order[id(it)]))


ROOT = Path(__file__).resolve().parents[1]

RERUN_LOGS = ROOT / "test-artifacts" / "reruns"
"""Where the full report of each failed try of a test that was rerun goes."""

_reruns: list[tuple[str, str]] = []


def _reason(text: str, lines: int = 12) -> str:
    """The report's error lines (pytest's ``E`` lines), at most ``lines`` of them."""
    errors = [ln[1:].strip() for ln in text.splitlines() if ln.startswith("E ")]
    kept = errors[:lines] or text.strip().splitlines()[-lines:]
    more = len(errors) - len(kept)
    return "\n".join(kept) + (f"\n... {more} more lines" if more > 0 else "")


def _precompile(config: pytest.Config) -> None:
    """Fill numba's cache (tests/precompile.py) with one process per core, before the workers
    start, when it is cold (a clean clone, or a compiled source changed)."""
    jobs = [job for job in JOBS if not is_warm(job)]
    if not jobs:
        return
    start = time.monotonic()
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "tests.precompile", job],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for job in jobs
    ]
    outputs = [p.communicate(timeout=900)[0] for p in procs]
    tr = config.pluginmanager.get_plugin("terminalreporter")
    write = tr.write_line if tr is not None else print
    for job, p, out in zip(jobs, procs, outputs, strict=True):
        if p.returncode != 0:  # the tests that need it compile it (and show what is wrong)
            write(f"precompile {job} failed ({p.returncode}):\n" + out[-3000:])
    write(f"numba's cache filled before the tests in {time.monotonic() - start:.0f} s")


def pytest_sessionstart(session: pytest.Session) -> None:
    if not hasattr(session.config, "workerinput"):  # the controller, before any worker runs
        shutil.rmtree(RERUN_LOGS, ignore_errors=True)
        _precompile(session.config)


@pytest.fixture(scope="module", autouse=True)
def frozen_heap() -> Iterator[None]:
    """Each module runs with the worker's heap frozen (``gc.freeze``, as the station's and the
    car's command lines freeze theirs before their loops start) and the automatic collector
    off; the next module's start collects what this one left.

    A full collection walks every object made since the freeze with the GIL held, and with what
    a module's tests make it can stall a station running in this process past the car's 0.3 s
    watchdog (docs/performance.md, "The test suite's wall time"). The price is some time and
    memory per module."""
    freeze_heap()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    """A try that failed and is run again: keep its reason for the summary (``-raR`` names the
    test only) and its whole report in ``test-artifacts/reruns/``."""
    if str(report.outcome) != "rerun":  # pytest-rerunfailures' outcome, not in pytest's type
        return
    text = report.longreprtext
    RERUN_LOGS.mkdir(parents=True, exist_ok=True)
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", report.nodeid)[-150:]
    n = sum(1 for nodeid, _ in _reruns if nodeid == report.nodeid) + 1
    (RERUN_LOGS / f"{name}-{n}.txt").write_text(f"{report.nodeid} ({report.when})\n\n{text}\n")
    _reruns.append((report.nodeid, f"{report.when}: {_reason(text)}"))


def pytest_terminal_summary(terminalreporter: Any) -> None:
    if not _reruns:
        return
    terminalreporter.section("why tests were rerun")
    for nodeid, why in _reruns:
        terminalreporter.write_line(f"{nodeid}, {why}")
    terminalreporter.write_line(f"(whole reports in {RERUN_LOGS})")
