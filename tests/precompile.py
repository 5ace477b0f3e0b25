"""Fill numba's disk cache before the suite's workers start: ``python -m tests.precompile
live|bench`` (tests/conftest.py runs both at once, one per core).

On a clean clone the cache is empty, and every process that first needs a compiled function
compiles it: the first few tests' stations, cars and bench runs, on both workers at once, each
compiling the same law while their tests' timeouts run (docs/performance.md, "The test
suite's wall time"). Compiling once, before any test, runs the product's own code paths
here with the argument types they use live:

- ``live``: the station's operator controller and the car's controller with the simulator
  backend ticking against each other (``teleop-bench tick``'s pair), the station's world view,
  and the car's camera renderer;
- ``bench``: a tracking case and a course case through the bench's simulator.

Each job that ran to its end leaves a stamp in the cache's directory with what the cache depends
on (the compiled sources' hash, numba's and Python's versions): the suite runs a job again only
when that changed, or when numba wrote one of its indexes after the stamp. Numba keeps one
version of each source file's functions: an edit compiled and then undone leaves the stamp
matching the sources while the cache holds the edit's code, and without this every test
process would compile the law again. A test that needs a signature not covered here compiles
it as before: this changes how long the suite takes, never what it tests.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path

CACHE = Path(__file__).resolve().parents[1] / "teleop_core" / "__pycache__"
"""Where numba keeps the core's compiled functions (next to their sources)."""


def _key() -> str:
    """What the cache's contents depend on: the compiled sources, numba and Python."""
    import numba

    from teleop_core.jit import SOURCES_HASH

    return f"{SOURCES_HASH} numba {numba.__version__} python {sys.version.split()[0]}\n"


def _stamp(job: str) -> Path:
    return CACHE / f"precompiled-{job}.txt"


def is_warm(job: str) -> bool:
    """``job`` ran to its end for the current sources, numba and Python, and numba has not
    rewritten an index of the cache since."""
    stamp = _stamp(job)
    try:
        if stamp.read_text() != _key():
            return False
        written = stamp.stat().st_mtime_ns
    except OSError:
        return False
    try:
        return all(index.stat().st_mtime_ns <= written for index in CACHE.glob("*.nbi"))
    except OSError:  # an index replaced while we looked: numba is writing
        return False


def live() -> None:
    from station.world import WorldView
    from teleop_bench.tick import measure
    from teleop_core.camera import Intrinsics, prepare_scene, render
    from teleop_core.track import load_track

    measure(100, 200.0)
    WorldView(history_steps=10)
    scene = prepare_scene(load_track("oval"), Intrinsics())
    render(scene, 0.0, 0.0, 0.0)


def bench() -> None:
    from teleop_bench.cases import parse_cases
    from teleop_core.sim import simulate

    specs = parse_cases(
        {
            "cases": [
                {"name": "t", "scenario": "tracking", "mode": "wave+predictors", "duration_s": 0.5},
                {"name": "c", "scenario": "course", "mode": "wave+predictors", "duration_s": 0.5},
            ]
        }
    )
    simulate([s.to_core() for s in specs])


JOBS: dict[str, Callable[[], None]] = {"live": live, "bench": bench}


def main(argv: list[str]) -> int:
    if len(argv) != 1 or argv[0] not in JOBS:
        print(f"usage: python -m tests.precompile {{{'|'.join(JOBS)}}}", file=sys.stderr)
        return 2
    job = argv[0]
    start = time.perf_counter()
    JOBS[job]()
    _stamp(job).write_text(_key())
    print(f"{job}: {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
