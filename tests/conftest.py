"""How the suite is shared out over the test workers (``-n 2 --dist loadgroup
--no-loadscope-reorder``, pyproject.toml; measurements in docs/performance.md).

- Each test file is one unit of work, run by one worker (its module-scoped processes start
  once), except the files that open Chromium: they are one unit together (they take turns on
  one browser lock, tests/station/browser.py, so spread over two workers one would only wait).
- Units start longest first (:data:`SECONDS`), so the last ones to start are short and the
  workers finish at about the same time. Units not listed follow in collection order.
"""

from __future__ import annotations

import pytest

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
