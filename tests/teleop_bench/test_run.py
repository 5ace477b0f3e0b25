"""The bench's split of a case file over its worker processes."""

from __future__ import annotations

from teleop_bench.cases import default_cases
from teleop_bench.run import case_cost, chunks, run_cases, step_cost, total_steps
from teleop_core.modes import Mode, Predictor
from teleop_core.sim import SimCase


def test_a_minimum_jerk_or_guarded_case_costs_more_per_step() -> None:
    wave = SimCase("w", mode=Mode.WAVE)
    assert step_cost(SimCase("g", mode=Mode.WAVE, energy_guard=True)) > step_cost(wave)
    assert step_cost(SimCase("s", mode=Mode.WAVE_SMITH)) > step_cost(wave)
    mj = SimCase("m", mode=Mode.WAVE_MJ, predictor=Predictor.MJ)
    zoh = SimCase("z", mode=Mode.WAVE_MJ, predictor=Predictor.ZOH)
    assert step_cost(mj) > step_cost(zoh) > step_cost(wave)
    assert case_cost(SimCase("long", duration_s=60.0)) == 2 * case_cost(
        SimCase("w", duration_s=30.0)
    )


def test_chunks_split_every_case_once_at_about_equal_cost() -> None:
    cases = [s.to_core() for s in default_cases()]
    parts = chunks(cases, 2)
    assert sorted(i for p in parts for i in p) == list(range(len(cases)))
    costs = [sum(case_cost(cases[i]) for i in p) for p in parts]
    assert max(costs) <= 1.02 * sum(costs) / 2
    # the 60 s maneuvers, the costliest cases, are not all in one chunk
    maneuvers = [sum(cases[i].scenario == "maneuver" for i in p) for p in parts]
    assert min(maneuvers) > 0


def test_chunks_of_few_cases() -> None:
    cases = [SimCase("a"), SimCase("b", duration_s=60.0)]
    assert chunks(cases, 4) == [[1], [0]]
    assert chunks(cases, 1) == [[0, 1]]
    assert chunks([], 2) == []


def test_the_progress_bar_total_is_the_steps_the_chunks_report() -> None:
    cases = [
        SimCase("a", duration_s=2.0),
        SimCase("b", duration_s=3.0, mode=Mode.WAVE_SMITH),
        SimCase("c", duration_s=1.0, dt_s=0.002),
        SimCase("d", duration_s=2.5, dt_s=0.002, mode=Mode.RAW),
    ]
    for workers in (1, 2):
        done: list[int] = []
        outcomes, _, _ = run_cases(cases, workers, done.append)
        assert len(outcomes) == len(cases)
        assert sum(done) == total_steps(cases, workers)
    assert total_steps(cases, 2) > total_steps(cases, 1)  # two chunks: two batches per dt
    assert total_steps([], 2) == 0
