"""The law over random cases: every mode, both encoders, both passivity layers, random delays,
jitter, loss, impedances and operators, stepped together in one batch as the bench steps them.

Whatever the case, every signal stays a finite number (a NaN or an infinity in any integrator of
the law would stay there and reach the car), the vehicle's termination and, in the wave modes,
the operator's port stay passive, and with the passivity layer on the ports never exchange
more energy than the channel was given plus what a tank starts with."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from teleop_core.modes import Encoder, Mode, check_mode_encoder, check_scenario_encoder
from teleop_core.sim import CaseOutcome, SimCase, Trace, simulate

ENERGY_TOL = 1e-9
DURATION_S = 3.0


@st.composite
def cases(draw: st.DrawFn, index: int) -> SimCase:
    mode = draw(st.sampled_from(list(Mode)))
    scenario = draw(st.sampled_from(["step", "tracking", "maneuver"]))
    encoder = draw(st.sampled_from(list(Encoder)))
    try:  # a combination SimCase refuses takes the matched encoder
        check_mode_encoder(mode, encoder)
        check_scenario_encoder(scenario, mode, encoder)
    except ValueError:
        encoder = Encoder.MATCHED
    delay = draw(st.floats(0.0, 1.5))
    return SimCase(
        name=f"soak-{index}",
        scenario=scenario,
        mode=mode,
        encoder=encoder,
        delay_s=delay,
        delay_back_s=draw(st.none() | st.floats(0.0, 1.5)),
        jitter_s=draw(st.sampled_from([0.0, 0.002, 0.03])),
        loss=draw(st.sampled_from([0.0, 0.05, 0.3])),
        energy_guard=draw(st.sampled_from([None, True, False])),
        passivity=draw(st.sampled_from(["tank", "budget"])),
        b=draw(st.floats(0.5, 30.0)),
        b_steering=draw(st.floats(0.5, 30.0)),
        step=draw(st.floats(-1.0, 1.0).filter(lambda s: s != 0.0)),
        duration_s=DURATION_S,
        seed=draw(st.integers(0, 2**31)),
    )


@st.composite
def batches(draw: st.DrawFn) -> list[SimCase]:
    n = draw(st.integers(3, 6))
    return [draw(cases(i)) for i in range(n)]


def _signals(trace: Trace) -> dict[str, np.ndarray]:
    return {
        f.name: np.asarray(getattr(trace, f.name))
        for f in fields(trace)
        if isinstance(getattr(trace, f.name), np.ndarray)
    }


def _tolerance(trace: Trace) -> float:
    """``ENERGY_TOL`` times the largest power either port carried (at least 1 W): a balance is a
    sum of products of that size, so its rounding grows with them. A reflecting port that the
    tracking operator drives at zero delay rings at half the sampling rate, its ``y_o`` growing
    to about 3.6e4 in 3 s (``b = 6``); its balance, lossless by algebra, then rounds to -5e-9."""
    power = max(
        float(np.abs(trace.x_o * trace.y_o).max()), float(np.abs(trace.x_r * trace.y_r).max())
    )
    return ENERGY_TOL * max(1.0, power)


def _problems(o: CaseOutcome) -> list[str]:
    c = o.case
    tol = _tolerance(o.trace)
    out = [
        f"{name} not finite at {int(np.argmax(~np.isfinite(v).reshape(len(v), -1).all(axis=1)))}"
        for name, v in _signals(o.trace).items()
        if not np.isfinite(v).all()
    ]
    energies = {
        "channel_energy_min": o.channel_energy_min,
        "terminal_energy_min": o.terminal_energy_min,
        "vehicle_energy_min": o.vehicle_energy_min,
        "initial_energy": o.initial_energy,
    }
    out += [f"{k} = {v}" for k, v in energies.items() if not math.isfinite(v)]
    if c.mode.uses_waves and o.vehicle_energy_min < -tol:
        out.append(f"the termination generated energy: {o.vehicle_energy_min:.3e}")
    if c.mode.uses_waves and o.operator_energy_min is not None and o.operator_energy_min < -tol:
        out.append(f"the operator port generated energy: {o.operator_energy_min:.3e}")
    if c.guarded and c.mode.uses_waves and o.terminal_energy_min < -o.initial_energy - tol:
        out.append(
            f"terminal energy {o.terminal_energy_min:.3e} below -E0 = {-o.initial_energy:.3e}"
        )
    return out


@settings(
    max_examples=200,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(batches())
def test_every_case_stays_finite_and_passive(batch: list[SimCase]) -> None:
    outcomes = simulate(batch)
    problems = {o.case.name: p for o in outcomes if (p := _problems(o))}
    assert not problems, {
        name: (problems[name], next(c for c in batch if c.name == name)) for name in problems
    }
