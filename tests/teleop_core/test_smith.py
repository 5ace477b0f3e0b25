"""The Smith predictor's history lookup ``yhat(t - age)`` against its definition: the model's wave
as recorded after each step, interpolated linearly, the rest value where nothing is known."""

from __future__ import annotations

import math

import numpy as np

from teleop_core import law
from teleop_core.vehicle import VehicleBatch, VehicleParams

DT = 0.01


class SmithPredictor:
    """The law's Smith model and history for ``B`` operators, one piece at a time."""

    def __init__(self, model: VehicleBatch, b: float, dt: float, history_s: float) -> None:
        batch = len(model)
        ones = np.ones(batch, dtype=bool)
        self.p = law.OperatorParams(
            b=np.full((batch, 2), b),
            matched=ones,
            wave=ones,
            smith=ones,
            guard=~ones,
            tank_cap=np.zeros((batch, 2)),
            filter_alpha=np.zeros(batch),
            tdpa=np.zeros(batch, dtype=bool),
            model=law.vehicle_rows(model),
            model_integrating=ones,
            pedal=np.ones((batch, 2)),
        )
        self.st = law.operator_state(batch, int(np.ceil(history_s / dt)))
        self.size = self.st.hist.shape[1]
        self.dt = dt

    @property
    def step(self) -> int:
        return int(self.st.step[0])

    @property
    def current(self) -> np.ndarray:
        return self.st.current

    def advance(self, u: np.ndarray) -> None:
        law.smith_advance(self.st, self.p, u, self.dt)

    def settle(self, y: np.ndarray) -> None:
        law.smith_settle(self.st, self.p, y)

    def delayed(self, ages: np.ndarray) -> np.ndarray:
        out = np.zeros((ages.shape[0], 2))
        law.smith_delayed(self.st, ages, self.dt, out)
        return out


def _driven(batch: int, steps: int, history_s: float) -> tuple[SmithPredictor, list[np.ndarray]]:
    """A predictor driven by a random wave for ``steps`` steps, and its ``current`` after each
    (index k: after k steps)."""
    sp = SmithPredictor(VehicleBatch.of([VehicleParams()] * batch), 5.0, DT, history_s)
    rng = np.random.default_rng(11)
    seen = [sp.current.copy()]
    for _ in range(steps):
        sp.advance(rng.uniform(-2.0, 2.0, size=(batch, 2)))
        seen.append(sp.current.copy())
    return sp, seen


def _expected(sp: SmithPredictor, seen: list[np.ndarray], row: int, age: float) -> np.ndarray:
    s = age / DT
    if not math.isfinite(age) or s > sp.step:
        return seen[0][row]  # never settled: the rest value is the start's
    s = min(max(s, 0.0), float(min(sp.step, sp.size - 1)))
    lo = math.floor(s)
    frac = s - lo
    return (1.0 - frac) * seen[sp.step - lo][row] + frac * seen[sp.step - lo - 1][row]


def test_lookup_matches_the_recorded_model_output() -> None:
    sp, seen = _driven(batch=1, steps=40, history_s=1.0)
    ages = [0.0, 0.004, 0.01, 0.123, 0.35, 0.399, 0.4, 0.401, 2.0, -0.02, math.nan, math.inf]
    ages.append(-math.inf)
    for age in ages:
        got = sp.delayed(np.array([age]))
        assert got.shape == (1, 2)
        assert np.allclose(got[0], _expected(sp, seen, 0, age), rtol=0, atol=1e-12), age


def test_a_batch_mixes_known_and_unknown_ages() -> None:
    sp, seen = _driven(batch=4, steps=30, history_s=1.0)
    ages = np.array([0.055, math.nan, 0.5, 0.29])  # 0.5 s is before the start (30 steps)
    got = sp.delayed(ages)
    for row, age in enumerate(ages):
        assert np.allclose(got[row], _expected(sp, seen, row, float(age)), rtol=0, atol=1e-12)


def test_the_ring_buffer_wraps_at_every_slot() -> None:
    """Long after the history filled up, every lag within it (each of the ring's slots as the
    newer end of the interpolation, including the first) reads the right steps."""
    sp, seen = _driven(batch=1, steps=500, history_s=0.3)
    assert sp.step > 3 * sp.size
    for lag in range(sp.size - 1):
        age = (lag + 0.25) * DT
        want = _expected(sp, seen, 0, age)
        assert np.allclose(sp.delayed(np.array([age]))[0], want, rtol=0, atol=1e-12), lag


def test_after_settle_older_ages_give_the_rest_value() -> None:
    sp, _ = _driven(batch=1, steps=20, history_s=1.0)
    sp.settle(np.array([[1.2, 0.1]]))
    rest = sp.current.copy()
    for _ in range(5):
        sp.advance(np.zeros((1, 2)))
    assert np.array_equal(sp.delayed(np.array([0.08]))[0], rest[0])  # 8 steps: before the settle
    assert not np.array_equal(sp.delayed(np.array([0.0]))[0], rest[0])  # now: the model moved
    rng = np.random.default_rng(5)
    for _ in range(3 * sp.size):
        sp.advance(rng.uniform(-2.0, 2.0, size=(1, 2)))
    # older than the ring holds but after the settle: the oldest step the ring has; before the
    # settle (older still): the rest value, not the ring's oldest step
    since = sp.step - 20
    assert not np.array_equal(sp.delayed(np.array([(since - 5) * DT]))[0], rest[0])
    assert np.array_equal(sp.delayed(np.array([(since + 5) * DT]))[0], rest[0])
