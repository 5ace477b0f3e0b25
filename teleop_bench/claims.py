"""BENCH.md's "what the paper claims", evaluated on a run's outcomes.

Each claim picks its cases by their parameters (not their names), so it applies to any case file
that contains them; a claim whose cases are absent is reported as not applicable.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from teleop_core import params
from teleop_core.metrics import ResponseMetrics
from teleop_core.modes import (
    PREDICTOR_DEFAULT,
    STEERING_PREDICTOR_DEFAULT,
    Encoder,
    Mode,
    Predictor,
)
from teleop_core.sim import CaseOutcome, SimCase

ENERGY_TOL = 1e-9
SSE_MAX_PCT = 2.0
SAME_SETTLING_REL = 0.05
STEP_OVERSHOOT_MAX_PCT = 10.0


@dataclass(frozen=True)
class Claim:
    id: str
    text: str
    passed: bool | None
    """None when the run has none of the cases the claim is about."""
    details: str

    def as_dict(self) -> dict[str, object]:
        return {"id": self.id, "text": self.text, "passed": self.passed, "details": self.details}


def is_nominal(c: SimCase) -> bool:
    """Reference conditions: matched encoder, constant symmetric delay, perfect model, no guard."""
    return (
        c.encoder is Encoder.MATCHED
        and c.jitter_s == 0
        and c.loss == 0
        and c.energy_guard is None
        and c.back_delay_s == c.delay_s
        and c.model == c.vehicle
    )


def constant_delay(c: SimCase) -> bool:
    return c.jitter_s == 0 and c.loss == 0


class _Table:
    def __init__(self, outcomes: Sequence[CaseOutcome]) -> None:
        self.outcomes = outcomes

    def find(
        self, scenario: str, mode: Mode, predictor: Predictor | None = None
    ) -> dict[float, CaseOutcome]:
        """Nominal cases of ``scenario`` and ``mode``, by delay; with ``predictor``, those whose
        moving channel has it (the steering channel's in maneuvers, else the speed channel's)."""
        found: dict[float, CaseOutcome] = {}
        for o in self.outcomes:
            c = o.case
            moving = c.steering_predictor if c.scenario == "maneuver" else c.predictor
            wanted = predictor is None or moving is predictor
            if c.scenario == scenario and c.mode is mode and is_nominal(c) and wanted:
                found.setdefault(c.delay_s, o)
        return dict(sorted(found.items()))


def _ts(m: ResponseMetrics) -> str:
    return "unsettled" if m.settling_time_s is None else f"{m.settling_time_s:.2f} s"


def _claim(id_: str, text: str, checks: Iterable[tuple[bool, str]]) -> Claim:
    items = list(checks)
    if not items:
        return Claim(id_, text, None, "no matching cases in this run")
    failed = [d for ok, d in items if not ok]
    details = "; ".join(failed) if failed else "; ".join(d for _, d in items)
    return Claim(id_, text, not failed, ("FAILED: " if failed else "") + details)


def claim_raw(t: _Table) -> Claim:
    rows = t.find("tracking", Mode.RAW)
    checks = []
    for d, o in rows.items():
        if d == 0:
            checks.append((o.vehicle.settled, f"0 s: vehicle {_ts(o.vehicle)}"))
        elif d >= 0.5:
            checks.append((not o.vehicle.settled, f"{d:g} s: vehicle {_ts(o.vehicle)}"))
    return _claim(
        "1", "raw, tracking: settles at zero delay; at 0.5 s and beyond it does not settle", checks
    )


def claim_wave(t: _Table) -> Claim:
    rows = t.find("tracking", Mode.WAVE)
    checks = []
    prev: CaseOutcome | None = None
    for d, o in rows.items():
        v = o.vehicle
        if d <= 1.0:
            checks.append(
                (v.settled, f"{d:g} s: vehicle {_ts(v)}, overshoot {v.overshoot_pct:.0f}%")
            )
            if (
                prev is not None
                and prev.vehicle.settling_time_s is not None
                and v.settling_time_s is not None
            ):
                slower = v.settling_time_s > prev.vehicle.settling_time_s
                more = v.overshoot_pct >= prev.vehicle.overshoot_pct
                checks.append(
                    (
                        slower and more,
                        f"{d:g} s slower and overshooting more than {prev.case.delay_s:g} s",
                    )
                )
            prev = o
        elif d >= 2.0:
            checks.append((not v.settled, f"{d:g} s: vehicle {_ts(v)}"))
    return _claim(
        "2",
        "wave, tracking: settles at every delay up to 1 s, slower and with growing overshoot; "
        "at 2 s it no longer settles",
        checks,
    )


def claim_predictors(t: _Table) -> Claim:
    checks = []
    for scenario in ("tracking", "step"):
        for mode in (Mode.WAVE_PREDICTORS, Mode.WAVE_SMITH):
            rows = t.find(scenario, mode)
            base = rows.get(0.0)
            if (
                base is None
                or base.operator.settling_time_s is None
                or base.vehicle.settling_time_s is None
            ):
                if rows:
                    checks.append((False, f"{scenario} {mode}: no settled zero-delay case"))
                continue
            op0, veh0 = base.operator.settling_time_s, base.vehicle.settling_time_s
            for d, o in rows.items():
                if d == 0:
                    continue
                op, veh = o.operator.settling_time_s, o.vehicle.settling_time_s
                ok_op = op is not None and abs(op - op0) <= SAME_SETTLING_REL * op0
                want = veh0 + d
                ok_veh = veh is not None and abs(veh - want) <= SAME_SETTLING_REL * want
                checks.append(
                    (ok_op, f"{scenario} {mode} {d:g} s: operator {_ts(o.operator)} vs {op0:.2f} s")
                )
                checks.append(
                    (ok_veh, f"{scenario} {mode} {d:g} s: vehicle {_ts(o.vehicle)} vs {want:.2f} s")
                )
    return _claim(
        "3",
        "wave+predictors and wave+smith, perfect model: operator settling time the same at "
        "every delay (within 5%); vehicle settling = delay-free + delay_s",
        checks,
    )


def claim_passive(outcomes: Sequence[CaseOutcome]) -> Claim:
    checks = []
    for o in outcomes:
        c = o.case
        if not c.mode.uses_waves or c.scenario == "maneuver":
            continue
        tag = c.name
        if c.encoder is Encoder.MATCHED and o.vehicle.settled and o.operator.settled:
            sse = max(o.vehicle.steady_state_error_pct, o.operator.steady_state_error_pct)
            checks.append((sse < SSE_MAX_PCT, f"{tag}: steady-state error {sse:.2f}%"))
        if constant_delay(c):
            checks.append(
                (o.channel_energy_min >= -ENERGY_TOL, f"{tag}: min E_c {o.channel_energy_min:.2e}")
            )
        dmin = o.port_dissipation_min
        checks.append(
            (dmin is not None and dmin >= -ENERGY_TOL, f"{tag}: min port dissipation {dmin:.2e}")
        )
    failed = [d for ok, d in checks if not ok]
    n = len(checks)
    summary = f"{n - len(failed)} of {n} checks hold"
    return Claim(
        "4",
        "every wave mode: steady-state error under 2% (matched encoder, once settled), "
        "channel_energy_min >= -1e-9 at constant delay, port dissipation never negative",
        None if not checks else not failed,
        summary + ("; FAILED: " + "; ".join(failed) if failed else ""),
    )


def claim_step(t: _Table) -> Claim:
    checks = []
    for mode in Mode:
        for d, o in t.find("step", mode).items():
            for side, m in (("vehicle", o.vehicle), ("operator", o.operator)):
                ok = m.settled and m.overshoot_pct < STEP_OVERSHOOT_MAX_PCT
                if not ok:
                    checks.append(
                        (
                            False,
                            f"{mode} {d:g} s {side}: {_ts(m)}, overshoot {m.overshoot_pct:.1f}%",
                        )
                    )
    n_ok = sum(len(t.find("step", m)) for m in Mode)
    if n_ok and not checks:
        checks.append(
            (True, f"{n_ok} step cases settle with under {STEP_OVERSHOOT_MAX_PCT:g}% overshoot")
        )
    wave = t.find("step", Mode.WAVE)
    for mode in (Mode.WAVE_PREDICTORS, Mode.WAVE_SMITH):
        for d, o in t.find("step", mode).items():
            w = wave.get(d)
            if d == 0 or w is None:
                continue
            a, b = o.operator.settling_time_s, w.operator.settling_time_s
            ok = a is not None and (b is None or a < b)
            checks.append(
                (ok, f"{mode} {d:g} s: operator {_ts(o.operator)} vs wave {_ts(w.operator)}")
            )
    return _claim(
        "5",
        "step: no mode oscillates; at every nonzero delay the predictors make the operator "
        "side settle faster than wave",
        checks,
    )


def claim_mj(t: _Table) -> Claim:
    mj = t.find("maneuver", Mode.WAVE_MJ, Predictor.MJ)
    zoh = t.find("maneuver", Mode.WAVE_MJ, Predictor.ZOH)
    checks = []
    for d, o in mj.items():
        z = zoh.get(d)
        if z is None or o.prediction_rms is None or z.prediction_rms is None:
            continue
        checks.append(
            (
                o.prediction_rms < z.prediction_rms,
                f"{d:g} s: mj rms {o.prediction_rms:.3f} vs hold {z.prediction_rms:.3f}",
            )
        )
    return _claim(
        "6",
        "maneuver (beyond the paper's figures): the minimum-jerk predictor tracks the "
        "operator's current command better than holding the last value",
        checks,
    )


def claim_robust(outcomes: Sequence[CaseOutcome]) -> Claim:
    checks = []
    for o in outcomes:
        c = o.case
        if is_nominal(c) or c.scenario != "tracking" or not c.mode.uses_waves:
            continue
        v = o.vehicle
        checks.append(
            (
                v.settled and v.steady_state_error_pct < SSE_MAX_PCT,
                f"{c.name}: vehicle {_ts(v)}, error {v.steady_state_error_pct:.2f}%",
            )
        )
        if c.guarded and c.mode.uses_waves:
            checks.append(
                (
                    o.terminal_energy_min >= -o.initial_energy - ENERGY_TOL,
                    f"{c.name}: min terminal energy {o.terminal_energy_min:.2e} with the "
                    f"{c.passivity if c.tank_capacity().any() else 'budget'} guard "
                    f"(E0 = {o.initial_energy:.3g})",
                )
            )
    return _claim(
        "7",
        "beyond the paper: with model mismatch of ±30%, jitter, loss and asymmetric "
        "delay every wave mode still settles without steady-state error; with the energy "
        "guard on, the ports never receive more energy than was sent",
        checks,
    )


SETTLING_COST_MAX = 0.10
"""The passivity layer may cost at most this fraction of the unguarded settling time."""


def claim_termination(outcomes: Sequence[CaseOutcome]) -> Claim:
    """The vehicle termination is passive: the energy into it never goes negative wherever the
    plant's lag is within the servo's bound ``k_p / k_i`` (matched encoder), and the wave
    energy its port took from the channel never goes negative in any wave case."""
    checks = []
    for o in outcomes:
        c = o.case
        if o.port_energy_min is not None:
            checks.append(
                (o.port_energy_min >= -ENERGY_TOL, f"{c.name}: port {o.port_energy_min:.1e}")
            )
        if not (c.mode.uses_waves and c.encoder is Encoder.MATCHED):
            continue
        if c.vehicle.time_constant_s > c.vehicle.lag_bound_s():
            continue
        checks.append(
            (o.vehicle_energy_min >= -ENERGY_TOL, f"{c.name}: {o.vehicle_energy_min:.1e}")
        )
    bad = [d for ok, d in checks if not ok]
    return Claim(
        "8",
        "beyond the paper: the vehicle termination (PI servo and car) is passive in every wave "
        "case whose plant lag is within the servo's bound: vehicle_energy_min >= -1e-9; and "
        "as the channel sees it in every wave case: port_energy_min >= -1e-9",
        (not bad) if checks else None,
        ("FAILED: " + "; ".join(bad)) if bad else f"{len(checks)} of {len(checks)} checks hold",
    )


def claim_passive_predictors(outcomes: Sequence[CaseOutcome]) -> Claim:
    """Every predictor case with the default passivity layer: terminal energy >= -E0 and the
    vehicle settles within 10% of the same case with the layer off; the budget guard shown."""
    by_name = {o.case.name: o for o in outcomes}
    checks = []
    for o in outcomes:
        c = o.case
        if not c.name.endswith("-tank") or c.energy_guard is not None:
            continue
        off = by_name.get(c.name.removesuffix("-tank") + "-off")
        if off is None:
            continue
        e_ok = o.terminal_energy_min >= -o.initial_energy - ENERGY_TOL
        t, t0 = o.vehicle.settling_time_s, off.vehicle.settling_time_s
        fast = t is not None and t0 is not None and t <= t0 * (1 + SETTLING_COST_MAX)
        budget = by_name.get(c.name.removesuffix("-tank") + "-budget")
        extra = f", budget guard {_ts(budget.vehicle)}" if budget is not None else ""
        checks.append(
            (
                e_ok and fast,
                f"{c.name.removeprefix('passivity-').removesuffix('-tank')}: "
                f"{_ts(o.vehicle)} vs {_ts(off.vehicle)} off{extra}; terminal "
                f"{o.terminal_energy_min:.3f} >= -E0 = {-o.initial_energy:.3f}",
            )
        )
    return _claim(
        "9",
        "beyond the paper: every predictor case with the default passivity layer (energy tank) "
        "has terminal energy >= -E0 and settles within 10% of the same case unguarded (jitter, "
        "loss, model mismatch, 0.25 to 2 s); the budget guard does not",
        checks,
    )


def claim_b8(outcomes: Sequence[CaseOutcome]) -> Claim:
    """The paper's ``b = 8`` case against its own derivation of ``b`` from the pedal's gain."""
    checks = []
    for o in outcomes:
        c = o.case
        if c.scenario != "step" or c.mode is not Mode.WAVE or c.delay_s != 0 or c.b != 8.0:
            continue
        want = c.b * c.step if c.pedal_coupled else c.vehicle.v_max * c.step
        how = "the paper's coupling x_o = p" if c.pedal_coupled else "x_o = p v_max / b"
        checks.append(
            (
                abs(o.vehicle.final - want) < 0.01 * want,
                f"{c.name} ({how}): final {o.vehicle.final:.3f} m/s, expected {want:.3f}",
            )
        )
    return _claim(
        "10",
        "the paper's b = 8 ('taking delay into account') is inconsistent with its own "
        "derivation of b from the pedal's gain: under eq. 8 with x_o = p, half input gives "
        "b/2 = 4 m/s, not the 3.5 m/s it reports; with b decoupled from the pedal "
        "(x_o = p v_max / b) half input gives v_max/2 whatever b is",
        checks,
    )


def claim_step_structural(t: _Table) -> Claim:
    """Eq. 8's forward wave depends only on ``x_o``: in a step, nothing the Smith predictor does
    reaches the car, and the minimum-jerk predictor holds (no movement to fit)."""
    wave = t.find("step", Mode.WAVE)
    pred = t.find("step", Mode.WAVE_PREDICTORS, Predictor.MJ)
    checks = []
    for d, o in wave.items():
        p = pred.get(d)
        if p is None:
            continue
        same = _same_settling(o.vehicle, p.vehicle)
        checks.append((same, f"{d:g} s: vehicle {_ts(o.vehicle)} (wave) vs {_ts(p.vehicle)}"))
    return _claim(
        "11",
        "structural under eq. 8 (contradicts the paper's Fig. 13/14): in the step scenario the "
        "vehicle's settling is the same for wave and wave+predictors at every delay, since the "
        "matched port's u_o depends on x_o alone; the predictors speed up only the operator side",
        checks,
    )


def _same_settling(a: ResponseMetrics, b: ResponseMetrics) -> bool:
    if a.settling_time_s is None or b.settling_time_s is None:
        return a.settling_time_s == b.settling_time_s
    return abs(a.settling_time_s - b.settling_time_s) <= 1e-9


def claim_varying_delay(outcomes: Sequence[CaseOutcome]) -> Claim:
    """Ramps and a trace of the delay: what they do to the channel's energy, and the layer."""
    checks = []
    for o in outcomes:
        c = o.case
        if c.delay_schedule is None or not c.mode.uses_waves:
            continue
        v = o.vehicle
        ok = v.settled and v.steady_state_error_pct < SSE_MAX_PCT
        ok = ok and o.channel_energy_min >= -ENERGY_TOL
        if c.guarded:
            ok = ok and o.terminal_energy_min >= -o.initial_energy - ENERGY_TOL
        checks.append(
            (
                ok,
                f"{c.name}: vehicle {_ts(v)}, min E_c {o.channel_energy_min:.1e}, "
                f"terminal {o.terminal_energy_min:.3f}"
                + (f" >= -E0 = {-o.initial_energy:.3f}" if c.guarded else ""),
            )
        )
    return _claim(
        "12",
        "beyond the paper: under a time-varying delay (ramps 1 -> 0.1 s and 0.1 -> 1 s over 3 s, a "
        "cellular-like trace) every wave mode settles without steady-state error, the channel "
        "stores no less than nothing (a shrinking delay skips samples, dissipating; a growing one "
        "holds them, generating less than the channel holds in flight), and with the passivity "
        "layer terminal energy >= -E0",
        checks,
    )


PASSIVE_MODES = (Mode.WAVE, Mode.WAVE_FILTER, Mode.RAW_TDPA, Mode.WAVE_PREDICTORS)
"""The modes whose loop is passive as run: plain waves, the two comparators, and the
predictors with the default passivity layer (up to its E0)."""


def claim_comparators(outcomes: Sequence[CaseOutcome]) -> Claim:
    """The comparators settle at zero delay and stay passive; per delay, the fastest passive
    mode (tracking, vehicle settling)."""
    checks = []
    best: dict[float, list[tuple[float, str]]] = {}
    for o in outcomes:
        c = o.case
        if c.scenario != "tracking" or c.jitter_s or c.loss or c.model != c.vehicle:
            continue
        if c.mode not in PASSIVE_MODES or c.delay_schedule is not None or c.pedal_coupled:
            continue
        if c.energy_guard is False or c.back_delay_s != c.delay_s:
            continue
        if c.mode in (Mode.WAVE_FILTER, Mode.RAW_TDPA):
            passive = o.terminal_energy_min >= -ENERGY_TOL
            settles = c.delay_s > 0 or o.vehicle.settled
            checks.append(
                (
                    passive and settles,
                    f"{c.name}: vehicle {_ts(o.vehicle)}, terminal {o.terminal_energy_min:.1e}",
                )
            )
        if c.b != params.B_SPEED.default or c.encoder is not Encoder.MATCHED:
            continue  # the ranking compares the modes at the default settings (not a b sweep)
        t = o.vehicle.settling_time_s
        best.setdefault(c.delay_s, []).append((math.inf if t is None else t, str(c.mode)))
    ranking = "; ".join(
        f"{d:g} s: "
        + " < ".join(
            f"{m} {t:.2f} s" if t < math.inf else f"{m} unsettled" for t, m in sorted(set(v))
        )
        for d, v in sorted(best.items())
    )
    claim = _claim(
        "13",
        "comparators from the literature (Niemeyer and Slotine's wave filtering; Ryu and "
        "Hannaford's passivity observer and controller on the raw channel): each settles at zero "
        "delay and stays passive; the ranking of the passive modes by vehicle settling, per delay",
        checks,
    )
    return Claim(claim.id, claim.text, claim.passed, claim.details + "; ranking: " + ranking)


COURSE_DELAY_S = 1.0
COURSE_LAP_REL = 0.15
DEFAULT_MODE = Mode.WAVE_PREDICTORS
"""The project's default predictor mode (the station's and the live bench's)."""


def _course(outcomes: Sequence[CaseOutcome]) -> dict[tuple[str, Mode, float], CaseOutcome]:
    found: dict[tuple[str, Mode, float], CaseOutcome] = {}
    for o in outcomes:
        c = o.case
        defaults = (c.predictor, c.steering_predictor) == (
            PREDICTOR_DEFAULT,
            STEERING_PREDICTOR_DEFAULT,
        )
        if c.scenario == "course" and o.course is not None and is_nominal(c) and defaults:
            found.setdefault((c.track, c.mode, c.delay_s), o)
    return found


def _lap(o: CaseOutcome) -> str:
    assert o.course is not None
    m = o.course.metrics
    lap = f"lap {m['lap_time_s']:.2f} s" if m["completed"] else "not completed"
    return f"{lap}, off track {m['off_track_s']:.2f} s, lateral max {m['lateral_max_m']:.2f} m"


def _lap_ok(o: CaseOutcome, zero: CaseOutcome) -> bool:
    assert o.course is not None and zero.course is not None
    m, m0 = o.course.metrics, zero.course.metrics
    return (
        bool(m["completed"])
        and m["off_track_s"] == 0
        and bool(m0["completed"])
        and float(m["lap_time_s"]) <= (1 + COURSE_LAP_REL) * float(m0["lap_time_s"])
    )


def claim_course_goal(outcomes: Sequence[CaseOutcome], mode: Mode = DEFAULT_MODE) -> Claim:
    """The course goal (docs/course.md): at 1 s each way the driver model completes the lap in
    ``mode`` without leaving the track, within 15% of the zero-delay lap, on every track."""
    found = _course(outcomes)
    checks = []
    for track in sorted({k[0] for k in found}):
        o, zero = found.get((track, mode, COURSE_DELAY_S)), found.get((track, mode, 0.0))
        if o is None or zero is None:
            continue
        assert zero.course is not None
        checks.append(
            (
                _lap_ok(o, zero),
                f"{track}: {_lap(o)} (zero delay {zero.course.metrics['lap_time_s']:.2f} s)",
            )
        )
    return _claim(
        "14" if mode is DEFAULT_MODE else "15",
        f"course: in {mode} at {COURSE_DELAY_S:g} s each way the driver model completes the "
        f"lap without leaving the track, within {COURSE_LAP_REL:.0%} of its zero-delay lap "
        "time, on every track",
        checks,
    )


def claim_course_contrast(outcomes: Sequence[CaseOutcome]) -> Claim:
    """Raw and plain waves at 1 s: off the track, lost or much slower (the contrast)."""
    found = _course(outcomes)
    checks = []
    for (track, mode, d), o in sorted(found.items()):
        if mode in (Mode.RAW, Mode.WAVE) and d == COURSE_DELAY_S:
            zero = found.get((track, mode, 0.0))
            if zero is not None:
                checks.append((not _lap_ok(o, zero), f"{track} {mode}: {_lap(o)}"))
    return _claim(
        "16",
        f"course contrast: raw and plain waves at {COURSE_DELAY_S:g} s leave the track, are "
        f"lost or are more than {COURSE_LAP_REL:.0%} slower",
        checks,
    )


def course_claims(outcomes: Sequence[CaseOutcome]) -> list[Claim]:
    """The course claims, when the run has course cases: the goal in the default mode, the
    same in wave+smith (the Smith predictor alone), and the contrast."""
    if not _course(outcomes):
        return []
    return [
        claim_course_goal(outcomes),
        claim_course_goal(outcomes, Mode.WAVE_SMITH),
        claim_course_contrast(outcomes),
    ]


def evaluate(outcomes: Sequence[CaseOutcome]) -> list[Claim]:
    """All claims, in BENCH.md's order (then the project's own; the course claims only when
    the run has course cases)."""
    t = _Table(outcomes)
    return [
        claim_raw(t),
        claim_wave(t),
        claim_predictors(t),
        claim_passive(outcomes),
        claim_step(t),
        claim_mj(t),
        claim_robust(outcomes),
        claim_termination(outcomes),
        claim_passive_predictors(outcomes),
        claim_b8(outcomes),
        claim_step_structural(t),
        claim_varying_delay(outcomes),
        claim_comparators(outcomes),
        *course_claims(outcomes),
    ]
