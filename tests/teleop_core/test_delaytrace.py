"""Time-varying delays: the ramp, the synthetic cellular trace, trace files, and the simulator
applying a schedule to what is sent from each step on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from teleop_core.delaytrace import CellularModel, cellular_trace, ramp, read_trace, write_trace
from teleop_core.modes import Mode
from teleop_core.sim import ClosedLoop, SimCase


def test_ramp_holds_then_moves_linearly_then_holds() -> None:
    r = ramp(1.0, 0.2, start_s=1.0, over_s=2.0, rate_hz=10.0)
    assert r[0] == 1.0 and r[10] == 1.0
    assert r[20] == pytest.approx(0.6)
    assert r[-1] == pytest.approx(0.2)


def test_the_cellular_trace_is_seeded_bounded_and_has_spikes() -> None:
    a, b = cellular_trace(60.0, 10.0, 3), cellular_trace(60.0, 10.0, 3)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, cellular_trace(60.0, 10.0, 4))
    m = CellularModel()
    assert np.all((a >= 0) & (a <= 5.0))
    assert abs(np.median(a) - m.base_s) < 2 * m.jitter_s  # mostly the good state
    assert a.max() > m.base_s + 0.5 * m.bad_extra_s  # and some handover spikes


def test_trace_files_round_trip_and_bad_lines_are_named(tmp_path: Path) -> None:
    d = cellular_trace(5.0, 10.0, 1)
    path = tmp_path / "t.csv"
    write_trace(path, d, 10.0, "test")
    assert np.allclose(read_trace(path), d, atol=5e-5)
    path.write_text("0.1\n# a comment\n\nfast\n")
    with pytest.raises(ValueError, match=r"t.csv:4: not a number"):
        read_trace(path)
    path.write_text("0.1\n-0.2\n")
    with pytest.raises(ValueError, match=r"t.csv:2: require a delay"):
        read_trace(path)


def test_the_simulator_follows_the_schedule() -> None:
    """A 0.3 s delay for 2 s, then 0.05 s: the held sample's age follows it (the age of the
    newest sample received at the vehicle is the delay then in force)."""
    sched = (0.3,) * 20 + (0.05,) * 20
    c = SimCase(
        "s", mode=Mode.WAVE, duration_s=4.0, dt_s=0.001, delay_schedule=sched,
        delay_schedule_rate_hz=10.0,
    )  # fmt: skip
    loop = ClosedLoop([c])
    ages = []
    for n in range(4000):
        loop.tick()
        ages.append((n - loop.fwd.latest[0]) * 0.001)
    assert ages[1500] == pytest.approx(0.3, abs=1e-9)
    assert ages[3500] == pytest.approx(0.05, abs=1e-9)
