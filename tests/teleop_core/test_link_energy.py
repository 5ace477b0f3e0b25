"""Delay line, newest-by-sequence receiver, channel energy and the energy guard."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import law
from teleop_core.link import DelayLink
from teleop_core.waves import wave_power
from tests.energy_reference import ChannelEnergy, EnergySent


class Guard:
    """The law's energy guard for one channel (``enabled=False``: delivers everything)."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self.delivered = np.zeros((1, 1))
        self.scaled = np.zeros((1, 1), dtype=np.int64)

    def deliver(self, v: np.ndarray, budget: np.ndarray, dt: float) -> np.ndarray:
        if not self.enabled:
            self.delivered += 0.5 * v * v * dt
            return v.copy()
        out = np.zeros_like(v)
        law.energy_guard(self.delivered, self.scaled, v, budget, dt, out)
        return out


def _rngs(n: int, seed: int = 0) -> list[np.random.Generator]:
    return [np.random.default_rng(seed + i) for i in range(n)]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 40), st.integers(0, 2), st.integers(0, 2**31))
def test_delay_line_shifts_by_exactly_n(n_delay: int, min_steps: int, seed: int) -> None:
    dt = 0.001
    link = DelayLink(1, 1, dt, 0.05, _rngs(1), min_steps=min_steps)
    link.set_delay(n_delay * dt)
    data = np.random.default_rng(seed).normal(size=120)
    shift = max(n_delay, min_steps)
    for k, value in enumerate(data):
        link.send(k, [[value]])
        link.receive(k)
        if k >= shift:
            assert link.held[0, 0] == data[k - shift]
            assert link.latest[0] == k - shift
            assert np.isclose(link.age_s(k)[0], shift * dt)
        else:
            assert link.latest[0] == -1 and np.isnan(link.age_s(k)[0])


def test_jitter_reorders_but_receiver_never_goes_back() -> None:
    link = DelayLink(1, 1, 0.001, 0.1, _rngs(1), jitter_s=0.005)
    link.set_delay(0.02)
    last = -1
    for k in range(3000):
        link.send(k, [[float(k)]])
        link.receive(k)
        assert link.latest[0] >= last
        assert link.held[0, 0] == max(link.latest[0], 0) or link.latest[0] == -1
        last = int(link.latest[0])
    assert link.dropped_stale[0] > 0  # reordering happened and the older samples were dropped


def test_loss_rate_matches_probability() -> None:
    link = DelayLink(2, 1, 0.001, 0.0, _rngs(2), loss=[0.0, 0.3])
    for k in range(20000):
        link.send(k, [[k], [k]])
        link.receive(k)
    assert link.received[0] == 20000
    assert abs(link.received[1] / 20000 - 0.7) < 0.02


def test_link_is_reproducible_per_case_whatever_the_batch() -> None:
    def run(batch_seeds: list[int]) -> np.ndarray:
        rngs = [np.random.default_rng(s) for s in batch_seeds]
        link = DelayLink(len(batch_seeds), 1, 0.001, 0.1, rngs, jitter_s=0.004, loss=0.1)
        link.set_delay(0.01)
        out = []
        for k in range(2000):
            link.send(k, np.full((len(batch_seeds), 1), float(k)))
            link.receive(k)
            out.append(link.latest.copy())
        return np.array(out)

    alone = run([7])[:, 0]
    together = run([3, 7, 11])[:, 1]
    assert np.array_equal(alone, together)


def test_link_rejects_bad_parameters() -> None:
    with pytest.raises(ValueError, match="delay_s >= 0"):
        DelayLink(1, 1, 0.001, 1.0, _rngs(1)).set_delay(-0.1)
    with pytest.raises(ValueError, match="max_delay_s"):
        DelayLink(1, 1, 0.001, 1.0, _rngs(1)).set_delay(2.0)
    with pytest.raises(ValueError, match="finite"):
        DelayLink(1, 1, 0.001, 1.0, _rngs(1)).set_delay(float("nan"))
    with pytest.raises(ValueError, match="loss"):
        DelayLink(1, 1, 0.001, 1.0, _rngs(1), loss=1.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 30), st.integers(0, 30), st.integers(0, 2**31))
def test_constant_delay_channel_is_passive(n_f: int, n_b: int, seed: int) -> None:
    """E_c = energy in flight >= 0 for any wave inputs (same quadrature both sides)."""
    dt = 0.001
    rng = np.random.default_rng(seed)
    fwd = DelayLink(1, 1, dt, 0.05, _rngs(1), min_steps=0)
    back = DelayLink(1, 1, dt, 0.05, _rngs(1), min_steps=1)
    fwd.set_delay(n_f * dt)
    back.set_delay(n_b * dt)
    energy = ChannelEnergy((1, 1))
    for k in range(300):
        back.receive(k)
        u_o = rng.normal(size=(1, 1)) * 3
        fwd.send(k, u_o)
        fwd.receive(k)
        u_r = rng.normal(size=(1, 1)) * 3
        back.send(k, u_r)
        energy.add(wave_power(u_o, back.held), wave_power(fwd.held, u_r), dt)
    assert energy.minimum.min() >= -1e-9


def test_hold_through_a_gap_generates_energy_and_the_guard_stops_it() -> None:
    dt = 0.01
    sent = EnergySent((1, 1))
    guard = Guard()
    off = Guard(enabled=False)
    budget = sent.add(np.ones((1, 1)), dt)  # one sample of energy 0.005 arrives ...
    for _ in range(10):  # ... and is held for ten steps
        out = guard.deliver(np.ones((1, 1)), budget, dt)
        off.deliver(np.ones((1, 1)), budget, dt)
    assert off.delivered[0, 0] == pytest.approx(10 * budget[0, 0])
    assert guard.delivered[0, 0] <= budget[0, 0] * (1 + 1e-9)
    assert out[0, 0] == 0.0 and guard.scaled[0, 0] >= 9


def test_guard_passes_a_clean_delay_untouched() -> None:
    dt = 0.001
    sent = EnergySent((1, 1))
    guard = Guard()
    rng = np.random.default_rng(1)
    history = []
    budgets = []
    for _ in range(500):
        u = rng.normal(size=(1, 1))
        history.append(u)
        budgets.append(sent.add(u, dt))
    for k in range(500 - 20):
        out = guard.deliver(history[k], budgets[k], dt)
        assert out[0, 0] == history[k][0, 0]
    assert guard.scaled[0, 0] == 0


def test_a_case_without_jitter_or_loss_draws_nothing() -> None:
    rngs = _rngs(2)
    before = [r.bit_generator.state for r in rngs]
    link = DelayLink(2, 1, 0.001, 0.1, rngs, jitter_s=[0.0, 0.004], loss=[0.0, 0.0])
    z, kept = link.draw_block()
    assert rngs[0].bit_generator.state == before[0]  # nothing drawn: its draws change nothing
    assert rngs[1].bit_generator.state != before[1]
    assert np.all(z[:, 0] == 0.0) and np.all(kept[:, 0])
    assert np.any(z[:, 1] != 0.0)


def test_a_tank_left_a_rounding_below_empty_delivers_zero_not_nan() -> None:
    """A delivery whose energy is within the tank's rounding tolerance above its level is
    passed unscaled, which can leave the level a rounding below zero. The next wave must find
    the tank empty (zero delivered, counted as scaled), not take the square root of a negative
    room: that NaN reached the live car's command and stayed in its integrators."""
    dt = 0.005
    room = 0.01
    level, seen = np.full((1, 1), room), np.zeros((1, 1))
    scaled = np.zeros((1, 1), dtype=np.int64)
    cap, out = np.full((1, 1), 1.0), np.zeros((1, 1))
    v = np.sqrt(2.0 * room * (1.0 + 5e-13) / dt)  # within the tolerance above the room
    law.energy_tank(level, seen, scaled, np.full((1, 1), v), np.zeros((1, 1)), cap, dt, out)
    assert out[0, 0] == v and scaled[0, 0] == 0  # passed whole
    assert level[0, 0] == 0.0  # not a rounding below it
    level[0, 0] = -1e-15  # as the unfloored level would have been
    law.energy_tank(level, seen, scaled, np.full((1, 1), 0.3), np.zeros((1, 1)), cap, dt, out)
    assert out[0, 0] == 0.0 and scaled[0, 0] == 1 and level[0, 0] == 0.0
