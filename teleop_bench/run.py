"""Running cases: chunks of the batch in worker processes (the compiled loop is single-threaded),
a shared step counter for the progress bar, and the wall time of each chunk."""

from __future__ import annotations

import multiprocessing as mp
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor, wait
from multiprocessing.sharedctypes import Synchronized

from teleop_core.modes import Mode, Predictor
from teleop_core.passivity import guard_by_default
from teleop_core.sim import CaseOutcome, SimCase, batch_key, simulate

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


def total_steps(cases: Sequence[SimCase], workers: int = 1) -> int:
    """Steps the batches of :func:`run_cases` take (what its progress counts): each chunk
    (:func:`chunks`) simulates its cases in batches (:func:`teleop_core.sim.batch_key`), each
    batch to its longest case."""
    total = 0
    for part in chunks(cases, workers):
        longest: dict[tuple[float, bool], int] = {}
        for c in (cases[i] for i in part):
            key = batch_key(c)
            longest[key] = max(longest.get(key, 0), round(c.duration_s / c.dt_s))
        total += sum(longest.values())
    return total


MODE_STEP_COST = {
    Mode.RAW: 0.9,
    Mode.RAW_TDPA: 0.95,
    Mode.WAVE: 1.0,
    Mode.WAVE_FILTER: 1.0,
    Mode.WAVE_SMITH: 2.6,
    Mode.WAVE_MJ: 4.1,
    Mode.WAVE_PREDICTORS: 4.5,
}
"""CPU time of one step of a case in each mode, relative to a plain wave case, with the mode's
own passivity layer and the default predictors (measured on single-mode batches,
docs/performance.md): the Smith model's step, the vehicle predictor's bookkeeping and the
minimum-jerk fit cost several times the rest of the loop."""
GUARD_STEP_COST = 0.5
"""What the passivity layer adds to a step (or saves, where a case turns its mode's off)."""
PREDICTOR_STEP_SAVING = {Predictor.MJ: 0.0, Predictor.LINEAR: 0.6, Predictor.ZOH: 1.0}
"""What a speed predictor other than the minimum-jerk fit saves of a predictor mode's step."""
LINK_NOISE_STEP_COST = 0.2
"""What jitter or loss adds (the links' random draws)."""
MANEUVER_STEP_COST = 0.3
"""What a moving steering channel adds (scenario maneuver)."""


def step_cost(case: SimCase) -> float:
    """The relative CPU time of one step of ``case`` in the compiled loop (a plain wave case
    is 1): its mode, passivity layer, speed predictor, link noise and scenario."""
    cost = MODE_STEP_COST[case.mode]
    if case.mode.uses_waves and case.guarded != guard_by_default(case.mode):
        cost += GUARD_STEP_COST if case.guarded else -GUARD_STEP_COST
    if case.mode.uses_vehicle_predictor:
        cost -= PREDICTOR_STEP_SAVING[case.predictor]
    if case.jitter_s > 0 or case.loss > 0:
        cost += LINK_NOISE_STEP_COST
    if case.scenario == "maneuver":
        cost += MANEUVER_STEP_COST
    return cost


def case_cost(case: SimCase) -> float:
    """The relative CPU time of a whole case: its steps times :func:`step_cost` (a batch steps
    each case only up to its own end, so a case's cost does not depend on the others')."""
    return round(case.duration_s / case.dt_s) * step_cost(case)


def chunks(cases: Sequence[SimCase], n: int) -> list[list[int]]:
    """Split case indices into at most ``n`` chunks of about equal :func:`case_cost`.

    Longest processing time first: the costliest case goes to the chunk with the least cost
    so far (within 4/3 of the best split; with many small cases at the end, close to it). A
    chunk's indices are in the order of ``cases``.
    """
    parts = max(1, min(n, len(cases)))
    costs = [case_cost(c) for c in cases]
    load = [0.0] * parts
    out: list[list[int]] = [[] for _ in range(parts)]
    for i in sorted(range(len(cases)), key=lambda i: (-costs[i], i)):
        k = min(range(parts), key=lambda j: (load[j], j))
        out[k].append(i)
        load[k] += costs[i]
    return [sorted(part) for part in out if part]


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run_cases(
    cases: Sequence[SimCase], workers: int, progress: Callable[[int], None] | None = None
) -> tuple[list[CaseOutcome], list[float], float]:
    """Outcomes in order, each case's share of its chunk's wall time, and the total wall time."""
    start = time.perf_counter()
    if not cases:
        return [], [], 0.0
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
            wait(futures, timeout=0.1)  # returns as soon as the last chunk is done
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
