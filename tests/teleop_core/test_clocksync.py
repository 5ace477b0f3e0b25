import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop_core.clocksync import ClockSample, ClockSync

lat = st.floats(0.0, 0.5)


@given(st.floats(-1e6, 1e6), st.floats(0, 1e5), lat)
def test_symmetric_path_gives_the_exact_offset(theta: float, t: float, a: float) -> None:
    s = ClockSample(t, t + a + theta, t + 2 * a)
    assert s.offset_s == pytest.approx(theta, abs=1e-6)
    assert s.round_trip_s == pytest.approx(2 * a, abs=1e-9)


@given(st.floats(-1e3, 1e3), st.lists(st.tuples(lat, lat), min_size=1, max_size=40))
def test_error_is_at_most_half_the_round_trip(
    theta: float, trips: list[tuple[float, float]]
) -> None:
    sync = ClockSync(window=64, best=5)
    t = 10.0
    for a, c in trips:
        sync.add(t, t + a + theta, t + a + c)
        t += 1.0
    est = sync.estimate()
    assert est is not None
    worst = max(sorted(a + c for a, c in trips)[:5])
    assert abs(est.offset_s - theta) <= worst / 2 + 1e-9
    assert est.round_trip_s == pytest.approx(min(a + c for a, c in trips))
    assert est.to_local(est.to_remote(3.0)) == pytest.approx(3.0)


def test_short_round_trips_outvote_queued_ones() -> None:
    sync = ClockSync(window=32, best=3)
    theta = 42.0
    for i in range(30):
        t = float(i)
        if i % 5 == 0:
            sync.add(t, t + 0.0005 + theta, t + 0.001)  # quick, symmetric
        else:
            sync.add(t, t + 0.2 + theta, t + 0.201)  # queued forward: offset off by ~0.1 s
    est = sync.estimate()
    assert est is not None
    assert est.offset_s == pytest.approx(theta, abs=1e-9)


def test_window_slides_and_bad_samples_are_refused() -> None:
    sync = ClockSync(window=2, best=1)
    assert sync.estimate() is None
    sync.add(0.0, 5.0, 0.0)
    sync.add(1.0, 7.0, 1.1)
    sync.add(2.0, 9.0, 2.2)
    est = sync.estimate()
    assert est is not None
    assert est.samples == 2
    assert est.offset_s == pytest.approx(5.95)  # the rtt-0 sample (offset 5) slid out
    with pytest.raises(ValueError, match="t_recv"):
        sync.add(1.0, 0.0, 0.5)
    with pytest.raises(ValueError, match="finite"):
        sync.add(float("nan"), 0.0, 0.5)
    with pytest.raises(ValueError, match="best"):
        ClockSync(window=3, best=4)
