import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.livelink import LiveLink


def _link(**kw: float) -> LiveLink[str]:
    return LiveLink(np.random.default_rng(0), **kw)


def test_zero_delay_releases_at_once_whatever_the_stamp() -> None:
    link = _link()
    link.push(1, sent_s=1e9, payload="a", now_s=0.0)
    r = link.release(0.0)
    assert r is not None
    assert (r.seq, r.payload, r.due_s) == (1, "a", -math.inf)
    assert link.release(0.0) is None


def test_a_released_sample_says_when_it_arrived() -> None:
    """``arrived_s`` (the receiver's phase lock goes by it) is the time given at the push,
    else the push's own time."""
    link = _link(delay_s=0.01)
    link.push(1, 0.0, "a", now_s=0.004, arrived_s=0.0015)
    r = link.release(0.01)
    assert r is not None and (r.seq, r.arrived_s) == (1, 0.0015)
    link.push(2, 0.005, "b", now_s=0.006)
    r = link.release(0.02)
    assert r is not None and (r.seq, r.arrived_s) == (2, 0.006)


@given(
    st.floats(1e-3, 2.0),
    st.floats(0.0, 0.5),
    st.lists(st.floats(0, 1e-2), min_size=1, max_size=50),
)
def test_delay_counts_from_the_sender_stamp(
    delay: float, base: float, latency: list[float]
) -> None:
    """Released exactly ``delay`` after the sender's stamp, however long transport took."""
    link = _link(delay_s=delay)
    for i, lat in enumerate(latency):
        sent = base + i * 0.005
        link.push(i, sent, f"s{i}", now_s=sent + min(lat, delay))
        assert link.release(sent + delay - 1e-9) is None or i > 0
        r = link.release(sent + delay)
        assert r is not None
        assert r.seq == i
        assert r.due_s == pytest.approx(sent + delay)


def test_lead_releases_on_the_nearest_tick() -> None:
    link = _link(delay_s=0.5)
    link.push(1, 0.0, "a", now_s=0.0)
    assert link.release(0.4975, lead_s=0.002) is None
    assert link.release(0.4985, lead_s=0.002) is not None


def test_newest_by_sequence_with_stale_and_duplicate_counts() -> None:
    link = _link(delay_s=0.1)
    link.push(1, 0.0, "a", 0.0)
    link.push(1, 0.0, "a", 0.0)  # duplicate in flight
    link.push(2, 0.01, "b", 0.01)
    link.push(3, 0.02, "c", 0.02)
    r = link.release(0.2)
    assert r is not None
    assert r.seq == 3
    assert link.counters.superseded == 2
    link.push(2, 0.01, "b", 0.3)  # older than released: stale
    link.push(3, 0.02, "c", 0.3)  # released already: duplicate
    assert link.counters.duplicate == 2
    assert link.counters.stale == 1
    assert link.release(1.0) is None
    link.reset()
    link.push(1, 1.0, "new session", 1.0)
    r = link.release(2.0)
    assert r is not None
    assert r.payload == "new session"


@settings(deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_jitter_reorders_but_release_stays_monotonic(seed: int) -> None:
    link: LiveLink[int] = LiveLink(np.random.default_rng(seed), delay_s=0.05, jitter_s=0.02)
    released = []
    for k in range(400):
        now = k * 0.005
        link.push(k, now, k, now)
        r = link.release(now)
        if r is not None:
            released.append(r.seq)
            assert r.due_s <= now
            assert now - r.sent_s >= 0
    assert released == sorted(released)
    assert len(set(released)) == len(released)
    c = link.counters
    assert c.released + c.superseded + c.stale + link.in_flight == 400


def test_loss_rate_matches_configuration() -> None:
    link: LiveLink[int] = LiveLink(np.random.default_rng(1), loss=0.2)
    for k in range(10000):
        link.push(k, 0.0, k, 0.0)
        link.release(0.0)
    assert link.counters.lost / 10000 == pytest.approx(0.2, abs=0.015)


def test_configuration_is_validated() -> None:
    link = _link()
    for bad in ({"delay_s": -1.0}, {"delay_s": math.nan}, {"delay_s": 0.0, "loss": 1.0}):
        with pytest.raises(ValueError, match="require"):
            link.configure(**bad)
    with pytest.raises(ValueError, match="lead_s"):
        link.release(0.0, lead_s=-1.0)


def test_same_seed_replays_exactly() -> None:
    def run() -> list[int]:
        link: LiveLink[int] = LiveLink(np.random.default_rng(5), 0.02, 0.01, 0.1)
        out = []
        for k in range(300):
            link.push(k, k * 0.005, k, k * 0.005)
            r = link.release(k * 0.005)
            out.append(-1 if r is None else r.seq)
        return out

    assert run() == run()


def test_a_delay_step_ramps_without_a_gap() -> None:
    """A step of the configured delay never stops the releases (the vehicle's watchdog would
    trip and the car jerk); the delay follows at the slew rate and then equals the new value."""
    period = 0.005
    link: LiveLink[int] = LiveLink(np.random.default_rng(0), slew=0.5)
    released: list[tuple[float, float]] = []
    for k in range(1200):
        now = k * period
        if k == 200:
            link.configure(1.0)
        link.push(k, now, k, now)
        r = link.release(now, lead_s=period / 2)
        if r is not None:
            released.append((now, now - r.sent_s))
    times = np.array([t for t, _ in released])
    delays = np.array([d for _, d in released])
    assert np.diff(times).max() <= 2 * period + 1e-9
    assert np.all(np.diff(delays) <= 0.5 * 2 * period + period)  # ramps, never jumps
    assert abs(delays[-1] - 1.0) < period
    assert link.effective_delay_s == 1.0
