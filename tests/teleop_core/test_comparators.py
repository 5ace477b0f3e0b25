"""The wave-filter comparator (Niemeyer and Slotine): a first-order low-pass on each received
wave, |H| <= 1, so the filtered wave never delivers more energy than arrived."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import law
from teleop_core.modes import Mode
from teleop_core.sim import SimCase, simulate

DT = 0.005


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**31), st.floats(0.2, 20.0))
def test_the_filtered_wave_never_carries_more_energy_than_arrived(seed: int, hz: float) -> None:
    """The operator step in mode wave+filter, fed random received waves: its delivered wave
    ``v_o`` carries at most the energy that arrived, at every step."""
    rng = np.random.default_rng(seed)
    one = np.ones(1, dtype=bool)
    p = law.OperatorParams(
        b=np.full((1, 2), 7.5), matched=one, wave=one, smith=~one, guard=~one,
        tank_cap=np.zeros((1, 2)), filter_alpha=law.filter_gain([True], [hz], DT), tdpa=~one,
        model=np.ones((1, law.N_VEHICLE_PARAMS)), model_integrating=one, pedal=np.ones((1, 2)),
    )  # fmt: skip
    st_, out = law.operator_state(1, 4), law.operator_out(1)
    zero, rtt, adv = np.zeros((1, 2)), np.full(1, np.nan), np.ones(1, dtype=np.int64)
    e_in = e_out = np.zeros(2)
    for v in rng.normal(size=(2000, 1, 2)) * rng.uniform(0.1, 3.0):
        law.operator_step(st_, p, zero, v, zero, rtt, adv, DT, out)
        e_in = e_in + 0.5 * v[0] ** 2 * DT
        e_out = e_out + 0.5 * out.v_o[0] ** 2 * DT
        assert np.all(e_out <= e_in + 1e-12)
    assert np.all(e_out < 0.999 * e_in)  # and it did filter


def test_the_filter_mode_settles_and_stays_passive_under_jitter_and_loss() -> None:
    cases = [
        SimCase("f0", scenario="tracking", mode=Mode.WAVE_FILTER, duration_s=25.0, dt_s=0.002),
        SimCase(
            "f1",
            scenario="tracking",
            mode=Mode.WAVE_FILTER,
            delay_s=0.5,
            jitter_s=0.02,
            loss=0.1,
            duration_s=25.0,
            dt_s=0.002,
        ),
    ]
    for o in simulate(cases):
        assert o.vehicle.settled and o.vehicle.steady_state_error_pct < 2.0, o.case.name
        assert o.terminal_energy_min >= -1e-9, o.case.name
        assert o.port_dissipation_min is not None and o.port_dissipation_min >= -1e-9


def test_the_passivity_controller_keeps_the_raw_channel_passive_at_any_delay() -> None:
    """raw+tdpa: the observer at each port lets no more energy out than the other end put in,
    so the raw channel's terminal balance stays >= 0 where plain raw goes far below it."""
    kw = {"scenario": "tracking", "duration_s": 20.0, "dt_s": 0.002}
    cases = [
        SimCase("tdpa-0", mode=Mode.RAW_TDPA, **kw),  # type: ignore[arg-type]
        SimCase("tdpa-1", mode=Mode.RAW_TDPA, delay_s=1.0, **kw),  # type: ignore[arg-type]
        SimCase(
            "tdpa-j",
            mode=Mode.RAW_TDPA,
            delay_s=0.5,
            jitter_s=0.02,
            loss=0.1,
            **kw,  # type: ignore[arg-type]
        ),
        SimCase("raw-1", mode=Mode.RAW, delay_s=1.0, **kw),  # type: ignore[arg-type]
    ]
    tdpa0, tdpa1, tdpaj, raw1 = simulate(cases)
    assert tdpa0.vehicle.settled and tdpa0.vehicle.steady_state_error_pct < 2.0
    for o in (tdpa0, tdpa1, tdpaj):
        assert o.terminal_energy_min >= -1e-9, o.case.name
    assert raw1.terminal_energy_min < -1.0  # the same channel without the controller
