"""Random case files, in and out of bounds: each case is either refused with a
:class:`CaseError` that names it, or runs to its end and reports finite figures. Never a crash,
never a NaN in a report."""

from __future__ import annotations

import json
from typing import Any

from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from teleop_bench.cases import CaseError, parse_cases
from teleop_bench.claims import evaluate
from teleop_bench.report import CaseResult, report_markdown, results_document
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.sim import simulate


def _number(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Mostly within ``[lo, hi]``, sometimes on or beyond its ends."""
    return st.floats(lo, hi) | st.sampled_from([0.0, -1.0, lo, hi, 2 * hi + 1, 1e-9])


VEHICLE = st.fixed_dictionaries(
    {},
    optional={
        "v_max": _number(0.5, 20.0),
        "time_constant_s": _number(0.01, 3.0),
        "servo_gain": _number(0.5, 50.0),
        "wheelbase_m": _number(0.1, 2.0),
        "max_steer_rad": _number(0.05, 1.2),
        "steer_time_constant_s": _number(0.01, 1.0),
        "steer_gain": _number(0.5, 30.0),
        "servo_kp": _number(0.0, 60.0),
        "steer_kp": _number(0.0, 10.0),
        "max_accel_mps2": st.none() | _number(0.5, 50.0),
    },
)

CASE = st.fixed_dictionaries(
    {"name": st.just("fuzz"), "duration_s": st.sampled_from([0.3, 1.0, 2.5])},
    optional={
        "scenario": st.sampled_from(["step", "tracking", "maneuver", "course"]),
        "mode": st.sampled_from([m.value for m in Mode]),
        "encoder": st.sampled_from([e.value for e in Encoder]),
        "delay_s": _number(0.0, 2.0),
        "delay_back_s": st.none() | _number(0.0, 2.0),
        "jitter_s": _number(0.0, 0.1),
        "loss": _number(0.0, 0.5),
        "energy_guard": st.none() | st.booleans(),
        "passivity": st.sampled_from(["tank", "budget"]),
        "tank": st.none() | _number(0.0, 50.0),
        "dt_s": st.sampled_from([0.0005, 0.001, 0.005, 0.02, 0.1]),
        "b": _number(0.1, 50.0),
        "b_steering": _number(0.1, 50.0),
        "step": _number(-1.0, 1.0),
        "target_speed": _number(-7.5, 7.5),
        "pedal_coupled": st.booleans(),
        "operator": st.fixed_dictionaries(
            {}, optional={"kp": _number(0.0, 2.0), "ki": _number(0.0, 2.0)}
        ),
        "vehicle": VEHICLE,
        "model": VEHICLE,
        "predictor": st.sampled_from([p.value for p in Predictor]),
        "steering_predictor": st.none() | st.sampled_from([p.value for p in Predictor]),
        "delay_ramp": st.none()
        | st.fixed_dictionaries(
            {"from_s": _number(0.0, 2.0), "to_s": _number(0.0, 2.0)},
            optional={"start_s": _number(0.0, 2.0), "over_s": _number(0.0, 2.0)},
        ),
        "seed": st.integers(0, 2**31),
        "track": st.sampled_from(["oval", "figure_eight", "circuit"]),
    },
)


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(CASE)
def test_a_case_is_refused_by_name_or_runs_to_finite_figures(case: dict[str, Any]) -> None:
    try:
        specs = parse_cases({"cases": [case]}, "fuzz.json")
    except CaseError as exc:
        refusal = str(exc)
    else:
        refusal = None
    if refusal is not None:
        assert refusal.startswith("fuzz.json: case 0 ('fuzz'): "), refusal
        event("refused")
        return
    event("ran")
    outcomes = simulate([s.to_core() for s in specs])
    results = [CaseResult(specs[0], outcomes[0], 0.0)]
    claims = evaluate(outcomes)
    doc = results_document(results, claims, 0.0)
    json.dumps(doc, allow_nan=False)  # as write_results: raises on any NaN or infinity
    report_markdown(results, claims, 0.0, [], "teleop-bench fuzz.json")
