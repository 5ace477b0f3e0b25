"""``results.json`` and ``report.md`` in the shape BENCH.md documents."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from teleop_bench.cases import CaseSpec
from teleop_bench.claims import Claim
from teleop_core.metrics import ResponseMetrics
from teleop_core.sim import CaseOutcome


@dataclass(frozen=True)
class CaseResult:
    """One case's outcome with the validated spec it came from and its share of wall time."""

    spec: CaseSpec
    outcome: CaseOutcome
    wall_s: float


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else x


def _metrics(m: ResponseMetrics) -> dict[str, Any]:
    return {k: (_num(v) if isinstance(v, float) else v) for k, v in m.as_dict().items()}


def case_record(r: CaseResult) -> dict[str, Any]:
    o = r.outcome
    return {
        "name": r.spec.name,
        "case": r.spec.model_dump(mode="json"),
        "vehicle": _metrics(o.vehicle),
        "operator": _metrics(o.operator),
        "channel_energy_min": o.channel_energy_min,
        "terminal_energy_min": o.terminal_energy_min,
        "port_dissipation_min": o.port_dissipation_min,
        "vehicle_energy_min": o.vehicle_energy_min,
        "port_energy_min": o.port_energy_min,
        "operator_energy_min": o.operator_energy_min,
        "initial_energy": o.initial_energy,
        "prediction_rms": o.prediction_rms,
        "prediction_max_abs": o.prediction_max_abs,
        "course": None if o.course is None else course_record(o),
        "wall_s": r.wall_s,
    }


def course_record(o: CaseOutcome) -> dict[str, Any]:
    """A course case's lap metrics (NaN lap time as null) and its track's lap length."""
    assert o.course is not None
    m = {k: (_num(v) if isinstance(v, float) else v) for k, v in o.course.metrics.items()}
    return {**m, "lap_length_m": o.course.lap_length_m}


def course_table(results: Sequence[CaseResult]) -> str:
    """The course cases, one row each (empty when there are none)."""
    rows = [r for r in results if r.outcome.course is not None]
    if not rows:
        return ""
    lines = [
        "| track | mode | delay s | lap s | completed | lateral RMS m | lateral max m "
        "| off track s | heading RMS rad |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        c, course = r.outcome.case, r.outcome.course
        assert course is not None
        m = course.metrics
        lines.append(
            f"| {c.track} | {c.mode} | {c.delay_s:g} | {_f(float(m['lap_time_s']))} | "
            f"{'yes' if m['completed'] else 'no'} | {_f(float(m['lateral_rms_m']))} | "
            f"{_f(float(m['lateral_max_m']))} | {_f(float(m['off_track_s']))} | "
            f"{_f(float(m['heading_rms_rad']))} |"
        )
    return "\n".join(lines) + "\n"


def results_document(
    results: Sequence[CaseResult], claims: Sequence[Claim], sim_wall_s: float
) -> dict[str, Any]:
    return {
        "cases": [case_record(r) for r in results],
        "sim_wall_s": sim_wall_s,
        "claims": [c.as_dict() for c in claims],
    }


def write_results(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "—" if x is None or not math.isfinite(x) else format(x, fmt)


def table(results: Sequence[CaseResult]) -> str:
    """The comparison as a Markdown table, one row per case."""
    head = (
        "| case | mode | delay s | vehicle settling s | vehicle overshoot % | vehicle error % "
        "| operator settling s | operator overshoot % | min E_c | min port dissipation "
        "| prediction rms |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    rows = []
    for r in results:
        o, c = r.outcome, r.outcome.case
        delay = f"{c.delay_s:g}" if c.delay_back_s is None else f"{c.delay_s:g}/{c.delay_back_s:g}"
        rows.append(
            f"| {c.name} | {c.mode} | {delay} | {_f(o.vehicle.settling_time_s)} | "
            f"{_f(o.vehicle.overshoot_pct, '.1f')} | {_f(o.vehicle.steady_state_error_pct)} | "
            f"{_f(o.operator.settling_time_s)} | {_f(o.operator.overshoot_pct, '.1f')} | "
            f"{_f(o.channel_energy_min, '.1e')} | {_f(o.port_dissipation_min, '.1e')} | "
            f"{_f(o.prediction_rms, '.3f')} |"
        )
    return head + "\n".join(rows) + "\n"


SUMMARY_DELAYS = (0.0, 0.25, 0.5, 1.0, 2.0)
SUMMARY_MODES = (("raw (power variables)", "raw"), ("wave (eq. 8)", "wave"),
                 ("wave + Smith + MJ", "wave+predictors"))  # fmt: skip


def summary_table(results: Sequence[CaseResult]) -> str:
    """The README's table: vehicle settling of the paper's tracking cases per mode and delay."""
    found: dict[tuple[str, float], CaseOutcome] = {}
    for r in results:
        c = r.outcome.case
        nominal = c.jitter_s == 0 and c.loss == 0 and c.energy_guard is None
        if c.scenario == "tracking" and nominal and c.model == c.vehicle and not c.pedal_coupled:
            found.setdefault((str(c.mode), c.delay_s), r.outcome)
    head = "| tracking 3.75 m/s, vehicle settling time | " + " | ".join(
        f"{d:g} s" for d in SUMMARY_DELAYS
    )
    lines = [head + " |", "|---" * (len(SUMMARY_DELAYS) + 1) + "|"]
    for label, mode in SUMMARY_MODES:
        cells = []
        for d in SUMMARY_DELAYS:
            o = found.get((mode, d))
            t = None if o is None else o.vehicle.settling_time_s
            cells.append("—" if o is None else ("not settled" if t is None else f"{t:.2f} s"))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def claims_section(claims: Sequence[Claim]) -> str:
    lines = ["| # | claim | holds | details |", "|---|---|---|---|"]
    for c in claims:
        mark = {True: "yes", False: "**no**", None: "n/a"}[c.passed]
        lines.append(f"| {c.id} | {c.text} | {mark} | {c.details} |")
    return "\n".join(lines) + "\n"


def report_markdown(
    results: Sequence[CaseResult],
    claims: Sequence[Claim],
    sim_wall_s: float,
    plots: Sequence[str],
    command: str,
) -> str:
    n = len(results)
    parts = [
        "# teleop-bench report\n",
        f"Produced by `{command}`: {n} cases, simulation wall time {sim_wall_s:.1f} s "
        f"({sim_wall_s / max(n, 1):.2f} s per case).\n",
        "Settling times are from t = 0 (the step) to the last exit from the 2% band; "
        "'—' means not settled in the run. `min E_c` is the channel's own stored energy "
        "(MATH.md); `terminal_energy_min` in results.json adds the predictors and the guard.\n",
        "## Summary\n",
        summary_table(results),
        "## The paper's claims\n",
        claims_section(claims),
    ]
    course = course_table(results)
    if course:
        parts += ["## Course laps\n", course]
    parts += [
        "## All cases\n",
        table(results),
    ]
    if plots:
        parts.append("## Plots\n")
        parts.extend(f"![{p}]({p})\n" for p in plots)
    return "\n".join(parts)
