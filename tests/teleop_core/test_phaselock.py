"""The phase lock (teleop_core.phaselock) on a simulated pair of free-running loops."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.livelink import LiveLink
from teleop_core.phaselock import PhaseLock

T = 0.005


def _errors(phase_s: float, delay_s: float, seconds: float, lock: bool) -> np.ndarray:
    """Sender ticks at j·T, receiver at phase + k·T (+ the lock's shifts); each sample reaches
    the emulator 0.3 ms after it is sent and is released on the receiver tick nearest its due
    time. Returns ``tick - due`` of every released sample."""
    link: LiveLink[int] = LiveLink(np.random.default_rng(0), delay_s=delay_s)
    pll = PhaseLock(T)
    offset = phase_s
    out = []
    j = 0
    for k in range(round(seconds / T)):
        now = offset + k * T
        while j * T + 0.0003 <= now:
            link.push(j, j * T, j, j * T + 0.0003)
            j += 1
        rel = link.release(now, lead_s=T / 2)
        if rel is not None:
            out.append(now - rel.due_s)
            if lock:
                step = pll.update(now - rel.due_s)
                assert abs(step) <= pll.max_step_s
                offset += step
    return np.array(out)


@pytest.mark.parametrize("phase_ms", [0.3, 1.2, 2.5, 3.7, 4.9])
def test_the_receiver_locks_onto_the_due_times(phase_ms: float) -> None:
    free = _errors(phase_ms / 1000, 0.5, 3.0, lock=False)
    locked = _errors(phase_ms / 1000, 0.5, 3.0, lock=True)
    # free-running, every sample is off by the same amount (either sign at exactly T/2): the
    # loops' phase, folded into half a period
    want = abs((phase_ms / 1000 + T / 2) % T - T / 2)
    assert np.abs(np.abs(free[-100:]) - want).max() < 1e-9
    # locked: within 50 µs after 1.5 s, and it stays there
    assert np.abs(locked[300:]).max() < 5e-5


def test_at_the_wrap_the_circular_mean_still_moves() -> None:
    """Errors that alternate between +T/2 and -T/2 average to zero in a plain mean (the worst
    phase); the circular mean reads them as half a period and moves away."""
    pll = PhaseLock(T)
    shifts = [pll.update(T / 2 * (1 if i % 2 else -1) * (1 - 1e-6)) for i in range(200)]
    assert abs(sum(shifts)) > 1e-3


@settings(max_examples=50, deadline=None)
@given(st.floats(-T / 2 * 0.99, T / 2 * 0.99))
def test_a_constant_error_is_removed_without_overshoot(error: float) -> None:
    pll = PhaseLock(T)
    total = 0.0
    for _ in range(2000):
        total += pll.update(error + total)
        assert abs(total) <= abs(error) + 1e-12  # never past the target
    assert abs(total + error) < 1e-6


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"period_s": 0.0}, "period_s"),
        ({"period_s": T, "gain": 0.0}, "gain"),
        ({"period_s": T, "max_step_s": T}, "max_step_s"),
    ],
)
def test_bad_arguments_are_refused(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PhaseLock(**kwargs)
    with pytest.raises(ValueError, match="finite"):
        PhaseLock(T).update(math.nan)
