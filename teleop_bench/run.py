"""Running cases: chunks of the batch in worker processes (the core is single-threaded numpy),
a shared step counter for the progress bar, and the wall time of each chunk."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from multiprocessing.sharedctypes import Synchronized

from teleop_core.sim import CaseOutcome, SimCase, simulate

_counter: Synchronized[int] | None = None


def _init(counter: Synchronized[int]) -> None:
    global _counter
    _counter = counter


def _count(steps: int) -> None:
    if _counter is not None:
        with _counter.get_lock():
            _counter.value += steps


def _run_chunk(cases: list[SimCase]) -> tuple[list[CaseOutcome], float]:
    start = time.perf_counter()
    out = simulate(cases, progress=_count)
    return out, time.perf_counter() - start


def total_steps(cases: Sequence[SimCase]) -> int:
    """Steps the batches take: each group of equal ``dt_s`` runs to its longest case."""
    longest: dict[float, int] = {}
    for c in cases:
        longest[c.dt_s] = max(longest.get(c.dt_s, 0), round(c.duration_s / c.dt_s))
    return sum(longest.values())


BATCH_OVERHEAD_CASES = 40
"""A numpy step costs about as much fixed overhead as this many cases of per-element work, so a
batch's cost is ``steps × (overhead + cases)``."""


def chunks(cases: Sequence[SimCase], n: int) -> list[list[int]]:
    """Split case indices into at most ``n`` chunks with the smallest slowest chunk.

    A batch runs to its longest case, so cases are sorted longest first and cut into contiguous
    runs; the cuts minimize the largest ``steps × (overhead + cases)`` (dynamic programming).
    """
    steps = [round(c.duration_s / c.dt_s) for c in cases]
    order = sorted(range(len(cases)), key=lambda i: -steps[i])
    total = len(order)
    parts = max(1, min(n, total))

    def cost(a: int, b: int) -> int:  # cases order[a:b], the longest first
        return steps[order[a]] * (BATCH_OVERHEAD_CASES + b - a)

    inf = float("inf")
    best = [[inf] * (total + 1) for _ in range(parts + 1)]
    cut = [[0] * (total + 1) for _ in range(parts + 1)]
    best[0][0] = 0.0
    for k in range(1, parts + 1):
        for b in range(1, total + 1):
            for a in range(k - 1, b):
                value = max(best[k - 1][a], cost(a, b))
                if value < best[k][b]:
                    best[k][b], cut[k][b] = value, a
    k = min(range(1, parts + 1), key=lambda j: (best[j][total], j))
    out: list[list[int]] = []
    b = total
    while k > 0:
        a = cut[k][b]
        out.append(order[a:b])
        b, k = a, k - 1
    return out[::-1]


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_cases(
    cases: Sequence[SimCase], workers: int, progress: Callable[[int], None] | None = None
) -> tuple[list[CaseOutcome], list[float], float]:
    """Outcomes in order, each case's share of its chunk's wall time, and the total wall time."""
    start = time.perf_counter()
    parts = chunks(cases, workers)
    outcomes: list[CaseOutcome | None] = [None] * len(cases)
    walls = [0.0] * len(cases)
    if len(parts) == 1:
        out, wall = simulate(list(cases), progress=progress), 0.0
        wall = time.perf_counter() - start
        return out, [wall / len(cases)] * len(cases), wall
    ctx = mp.get_context("fork")
    counter: Synchronized[int] = ctx.Value("q", 0)
    with ProcessPoolExecutor(
        len(parts), mp_context=ctx, initializer=_init, initargs=(counter,)
    ) as pool:
        futures: list[Future[tuple[list[CaseOutcome], float]]] = [
            pool.submit(_run_chunk, [cases[i] for i in part]) for part in parts
        ]
        seen = 0
        while not all(f.done() for f in futures):
            time.sleep(0.1)
            now = counter.value
            if progress is not None and now > seen:
                progress(now - seen)
            seen = now
        if progress is not None and counter.value > seen:
            progress(counter.value - seen)
        for part, fut in zip(parts, futures, strict=True):
            out, wall = fut.result()
            for i, o in zip(part, out, strict=True):
                outcomes[i] = o
                walls[i] = wall / len(part)
    done = [o for o in outcomes if o is not None]
    return done, walls, time.perf_counter() - start
