"""The closed-loop simulator: operator model, operator port, Smith predictor, delayed channel,
vehicle-side predictor, vehicle port, servo and vehicle, for many cases stepping together.

One tick of period ``dt`` runs, for every case at once:

1. operator: newest vehicle sample the back link releases -> ``v_o`` (Smith-corrected with the
   measured round trip, energy-guarded) -> operator model -> ``x_o`` -> port -> ``y_o, u_o`` ->
   forward link;
2. vehicle: newest operator sample the forward link releases -> vehicle-side predictor over the
   measured forward delay -> energy guard -> port -> ``x_r, u_r`` -> back link -> vehicle step.

The operator acts on the ``y_o`` of the previous tick (it reacts to what it saw), and the back
direction takes at least one tick (the vehicle's sample of tick n is read at tick n + 1): causal
order, not emulated delay. Metrics are BENCH.md's (:mod:`teleop_core.metrics`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core import SPEED, STEERING
from teleop_core.law import (
    PRED_LINEAR,
    PRED_MJ,
    PRED_NONE,
    PRED_ZOH,
    OperatorParams,
    VehicleLawParams,
    operator_out,
    operator_state,
    operator_step,
    smith_settle,
    vehicle_out,
    vehicle_rows,
    vehicle_state,
    vehicle_step,
)
from teleop_core.link import JITTER_TAIL_SIGMAS, DelayLink
from teleop_core.metrics import ResponseMetrics, response_metrics
from teleop_core.modes import Encoder, Mode, Predictor, check_mode_encoder
from teleop_core.operators import ManeuverParams, PITracker, maneuver_command
from teleop_core.vehicle import VehicleBatch, VehicleParams, plant_step, yaw_rate
from teleop_core.waves import command_from_wave, wave_from_command

Array = NDArray[np.float64]

SCENARIOS = ("step", "tracking", "maneuver")
PLOT_PERIOD_S = 0.01


@dataclass(frozen=True)
class SimCase:
    """One closed-loop case; defaults are MATH.md's reference parameters."""

    name: str
    scenario: str = "step"
    mode: Mode = Mode.WAVE
    encoder: Encoder = Encoder.MATCHED
    delay_s: float = 0.0
    delay_back_s: float | None = None
    jitter_s: float = 0.0
    loss: float = 0.0
    energy_guard: bool = False
    duration_s: float = 30.0
    dt_s: float = 0.001
    b: float = 7.5
    b_steering: float = 5.0
    step: float = 0.5
    target_speed: float = 3.75
    kp: float = 0.15
    ki: float = 0.25
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    model: VehicleParams = field(default_factory=VehicleParams)
    maneuver: ManeuverParams = field(default_factory=ManeuverParams)
    predictor: Predictor = Predictor.MJ
    seed: int = 0

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"require scenario in {SCENARIOS}")
        for name in ("delay_s", "jitter_s", "loss"):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"require {name} >= 0 and finite")
        if self.delay_back_s is not None and (
            not np.isfinite(self.delay_back_s) or self.delay_back_s < 0
        ):
            raise ValueError("require delay_back_s >= 0 and finite")
        if self.loss >= 1:
            raise ValueError("require loss < 1")
        for name in ("duration_s", "dt_s", "b", "b_steering"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"require {name} > 0 and finite")
        if not -1.0 <= self.step <= 1.0:
            raise ValueError("require -1 <= step <= 1")
        check_mode_encoder(self.mode, self.encoder)

    @property
    def back_delay_s(self) -> float:
        return self.delay_s if self.delay_back_s is None else self.delay_back_s

    @property
    def target(self) -> float:
        """The speed the run should reach: ``target_speed`` (tracking) or ``v_max·step``."""
        return self.target_speed if self.scenario == "tracking" else self.vehicle.v_max * self.step


@dataclass
class Trace:
    """Signals of one case every ``period_s`` for plots: ``(n, 2)`` arrays unless noted."""

    period_s: float
    t: Array
    x_o: Array
    y_o: Array
    x_r: Array
    y_r: Array
    channel_energy: Array
    command_at_vehicle: Array
    """The command the vehicle acted on (prediction or held sample), command units."""


@dataclass
class CaseOutcome:
    """Metrics of one case (BENCH.md) and its trace."""

    case: SimCase
    vehicle: ResponseMetrics
    operator: ResponseMetrics
    channel_energy_min: float
    """Min of ``E_c`` of the channel itself: what the ports sent against what the link released
    to the receivers (holds through gaps included), before any predictor or guard."""
    terminal_energy_min: float
    """Min of the energy the ports really exchanged: the channel plus the predictors and the
    energy guard between it and the ports (``>= 0`` whenever the guard is on)."""
    port_dissipation_min: float | None
    prediction_rms: float | None
    prediction_max_abs: float | None
    trace: Trace


def _batch_params(cases: Sequence[SimCase], attr: str) -> VehicleBatch:
    return VehicleBatch.of([getattr(c, attr) for c in cases])


PREDICTOR_CODES = {Predictor.ZOH: PRED_ZOH, Predictor.LINEAR: PRED_LINEAR, Predictor.MJ: PRED_MJ}


def predictor_code(mode: Mode, predictor: Predictor) -> int:
    """The law's predictor code for a mode and the configured vehicle-side predictor."""
    return PREDICTOR_CODES[predictor] if mode.uses_vehicle_predictor else PRED_NONE


def smith_history_steps(round_trip_max_s: float, jitter_max_s: float, dt: float) -> int:
    """Smith history length (model steps) for the longest round trip, with the jitter tail."""
    return int(np.ceil((round_trip_max_s + 2 * JITTER_TAIL_SIGMAS * jitter_max_s + 4 * dt) / dt))


def predictor_horizon_s(delay_s: ArrayLike, jitter_s: ArrayLike, dt: float) -> Array:
    """The vehicle-side predictor's horizon cap: the configured forward delay with the jitter
    tail and two loop periods (a sample can be acted on up to a period late at each end)."""
    d = np.asarray(delay_s, dtype=np.float64)
    return d + JITTER_TAIL_SIGMAS * np.asarray(jitter_s, dtype=np.float64) + 2.0 * dt


class ClosedLoop:
    """All ``cases`` (one shared ``dt``) as one batch: the link model plus the law's two steps
    (:mod:`teleop_core.law`) and the plant; :meth:`tick` advances them together."""

    def __init__(self, cases: Sequence[SimCase]) -> None:
        if not cases:
            raise ValueError("require at least one case")
        dts = {c.dt_s for c in cases}
        if len(dts) != 1:
            raise ValueError("require one dt_s per batch")
        self.cases = list(cases)
        self.dt = dt = dts.pop()
        B = self.batch = len(cases)
        col = np.array
        self.b = col([[c.b, c.b_steering] for c in cases], dtype=np.float64)
        matched = col([c.encoder is Encoder.MATCHED for c in cases])
        wave = col([c.mode.uses_waves for c in cases])
        integrating = wave & matched
        self.matched2 = matched[:, None]
        self.wave2 = wave[:, None]
        self.scenario = col([c.scenario for c in cases])
        self.step_cmd = col([c.step for c in cases], dtype=np.float64)
        self.tracking = self.scenario == "tracking"
        self.n_steps = col([round(c.duration_s / dt) for c in cases])

        seeds = [np.random.SeedSequence(c.seed).spawn(3) for c in cases]
        fwd_rngs = [np.random.default_rng(s[0]) for s in seeds]
        back_rngs = [np.random.default_rng(s[1]) for s in seeds]
        jitter = col([c.jitter_s for c in cases], dtype=np.float64)
        loss = col([c.loss for c in cases], dtype=np.float64)
        d_f = col([c.delay_s for c in cases], dtype=np.float64)
        d_b = col([c.back_delay_s for c in cases], dtype=np.float64)
        self.fwd = DelayLink(B, 4, dt, float(d_f.max()), fwd_rngs, jitter, loss)
        self.back = DelayLink(B, 5, dt, float(d_b.max()), back_rngs, jitter, loss, min_steps=1)
        self.fwd.set_delay(d_f)
        self.back.set_delay(d_b)

        self.plant = VehicleBatch.of([c.vehicle for c in cases])
        self.plant_rows = vehicle_rows(self.plant)
        self.speed = np.zeros(B)
        self.steer = np.zeros(B)
        self.pi = PITracker(
            col([c.kp for c in cases]),
            col([c.ki for c in cases]),
            col([c.target_speed for c in cases]),
            B,
        )
        self.maneuver = np.zeros((B, int(self.n_steps.max())))
        for i, c in enumerate(cases):
            if c.scenario == "maneuver":
                m = maneuver_command(
                    c.duration_s, dt, c.maneuver, np.random.default_rng(seeds[i][2])
                )
                self.maneuver[i, : m.size] = m

        guard = col([c.energy_guard for c in cases]) & wave
        self.op_params = OperatorParams(
            b=self.b,
            matched=matched,
            wave=wave,
            smith=col([c.mode.uses_smith for c in cases]),
            guard=guard,
            model=vehicle_rows(VehicleBatch.of([c.model for c in cases])),
            model_integrating=integrating,
        )
        history = smith_history_steps(float((d_f + d_b).max()), float(jitter.max()), dt)
        self.op = operator_state(B, history)
        smith_settle(self.op, self.op_params, np.zeros((B, 2)))
        self.op_out = operator_out(B)
        self.veh_params = VehicleLawParams(
            b=self.b,
            matched=matched,
            wave=wave,
            guard=guard,
            predictor=col([predictor_code(c.mode, c.predictor) for c in cases], dtype=np.int64),
            horizon_cap_s=predictor_horizon_s(d_f, jitter, dt),
            scale=wave_from_command(1.0, self.b, self.matched2),
            servo=self.plant_rows,
            integrating=integrating,
        )
        self.veh = vehicle_state(B)
        self.veh_out = vehicle_out(B)
        self._advance = np.ones(B, dtype=np.int64)
        self._rtt = np.zeros(B)

        self.energy_min = np.zeros((B, 2))
        self.terminal_min = np.zeros((B, 2))
        self.dissipation_min = np.zeros((B, 2))
        self.channel_energy = np.zeros((B, 2))
        self.n = 0
        self.y_o = np.zeros((B, 2))
        self.x_o = np.zeros((B, 2))
        self.x_r = np.zeros((B, 2))
        self.y_r = np.zeros((B, 2))
        self.v_r = np.zeros((B, 2))

    def operator_command(self) -> Array:
        x = np.zeros((self.batch, 2))
        pi = self.pi.command(self.y_o[:, SPEED], self.dt)
        x[:, SPEED] = np.where(self.tracking, pi, self.step_cmd)
        x[:, STEERING] = self.maneuver[:, min(self.n, self.maneuver.shape[1] - 1)]
        return x

    def set_delay(self, delay_s: ArrayLike, delay_back_s: ArrayLike) -> None:
        """Change every case's one-way delays (s) from this tick on: the links, and the vehicle
        predictor's horizon cap, as a live configuration change does."""
        self.fwd.set_delay(delay_s)
        self.back.set_delay(delay_back_s)
        self.veh_params.horizon_cap_s[:] = predictor_horizon_s(
            self.fwd.delay_s, self.fwd.jitter_s, self.dt
        )

    def tick(self, x_o: Array | None = None) -> None:
        """One step; ``x_o`` ``(B, 2)``, if given, replaces the operator model's command."""
        n, dt = self.n, self.dt
        now = n * dt
        # operator side: stamps are times in seconds (n·dt), as the live loops' clocks give them
        self.back.receive(n)
        held = self.back.held
        u_r_recv, e_r_recv, kf_tag = held[:, 0:2], held[:, 2:4], held[:, 4]
        x_o = self.operator_command() if x_o is None else x_o
        np.subtract(now, kf_tag * dt, out=self._rtt)
        self._rtt[self.back.latest < 0] = np.nan
        o = self.op_out
        operator_step(
            self.op, self.op_params, x_o, u_r_recv, e_r_recv, self._rtt, self._advance, dt, o
        )
        self.fwd.send(n, np.concatenate([o.u_o, o.energy], axis=1))

        # vehicle side
        new = self.fwd.receive(n)
        v_recv, e_o_recv = self.fwd.held[:, 0:2], self.fwd.held[:, 2:4]
        stamp = self.fwd.latest.astype(np.float64) * dt
        y_r = np.stack(
            [self.speed, yaw_rate(self.speed, self.steer, self.plant.wheelbase_m)], axis=-1
        )
        v = self.veh_out
        vehicle_step(self.veh, self.veh_params, new, stamp, v_recv, e_o_recv, y_r, now, dt, v)
        kf = self.fwd.latest.astype(np.float64)[:, None]
        self.back.send(n, np.concatenate([v.u_r, v.energy, kf], axis=1))
        sp = self.veh.setpoint
        self.speed, self.steer = plant_step(
            self.speed, self.steer, sp[:, 0], sp[:, 1] * self.plant.max_steer_rad, self.plant, dt
        )

        # observers: each end's balance, combined (the passivity observer)
        op, veh = self.op, self.veh
        out_channel = np.where(self.wave2, veh.received - veh.sent, veh.raw_power)
        out_terminal = np.where(self.wave2, veh.delivered_total - veh.sent, veh.raw_power)
        self.channel_energy = op.in_channel - out_channel
        np.minimum(self.energy_min, self.channel_energy, out=self.energy_min)
        np.minimum(self.terminal_min, op.in_terminal - out_terminal, out=self.terminal_min)
        np.minimum(
            self.dissipation_min,
            np.minimum(op.dissipation, veh.dissipation),
            out=self.dissipation_min,
        )
        self.x_o, self.y_o, self.x_r, self.y_r = x_o, o.y_o.copy(), v.x_r.copy(), y_r
        self.v_r = v.v_pred.copy()
        self.n += 1

    def predicted_command(self) -> Array:
        """The command the vehicle's predictor gives, in command units (prediction or held
        sample, before the energy guard)."""
        wave = command_from_wave(self.v_r, self.b, self.matched2)
        return np.where(self.wave2, wave, self.v_r)


def simulate(
    cases: Sequence[SimCase], progress: Callable[[int], None] | None = None
) -> list[CaseOutcome]:
    """Run ``cases`` (grouped by ``dt_s``, each group one batch) and return their outcomes in order.

    ``progress`` is called with the number of steps done since its previous call.
    """
    out: dict[int, CaseOutcome] = {}
    groups: dict[float, list[int]] = {}
    for i, c in enumerate(cases):
        groups.setdefault(c.dt_s, []).append(i)
    for idxs in groups.values():
        for i, o in zip(idxs, _simulate_batch([cases[i] for i in idxs], progress), strict=True):
            out[i] = o
    return [out[i] for i in range(len(cases))]


def _simulate_batch(
    cases: Sequence[SimCase], progress: Callable[[int], None] | None
) -> list[CaseOutcome]:
    loop = ClosedLoop(cases)
    dt, B = loop.dt, loop.batch
    total = int(loop.n_steps.max())
    every = max(1, round(PLOT_PERIOD_S / dt))
    y_o_full = np.zeros((total, B))
    y_r_full = np.zeros((total, B))
    n_plot = (total + every - 1) // every
    keys = ("x_o", "y_o", "x_r", "y_r", "ec", "cmd")
    rec = {k: np.zeros((n_plot, B, 2), dtype=np.float32) for k in keys}
    err_sq = np.zeros(B)
    err_max = np.zeros(B)
    report = max(1, total // 200)
    for n in range(total):
        loop.tick()
        y_o_full[n] = loop.y_o[:, SPEED]
        y_r_full[n] = loop.y_r[:, SPEED]
        active = n < loop.n_steps
        cmd = loop.predicted_command()
        err = np.abs(cmd[:, STEERING] - loop.x_o[:, STEERING])
        err_sq += np.where(active, err * err, 0.0)
        err_max = np.where(active, np.maximum(err_max, err), err_max)
        if n % every == 0:
            j = n // every
            rec["x_o"][j], rec["y_o"][j], rec["x_r"][j], rec["y_r"][j] = (
                loop.x_o,
                loop.y_o,
                loop.x_r,
                loop.y_r,
            )
            rec["ec"][j] = loop.channel_energy
            rec["cmd"][j] = cmd
        if progress is not None and (n + 1) % report == 0:
            progress(report)
    if progress is not None and total % report:
        progress(total % report)

    outcomes = []
    for i, c in enumerate(cases):
        n_i = int(loop.n_steps[i])
        m_plot = (n_i + every - 1) // every
        vehicle = response_metrics(y_r_full[:n_i, i], dt, c.target)
        operator = response_metrics(y_o_full[:n_i, i], dt, c.target)
        wave = c.mode.uses_waves
        maneuver = c.scenario == "maneuver"
        trace = Trace(
            every * dt,
            np.arange(m_plot, dtype=np.float64) * (every * dt),
            *(rec[k][:m_plot, i].astype(np.float64) for k in keys),
        )
        outcomes.append(
            CaseOutcome(
                case=c,
                vehicle=vehicle,
                operator=operator,
                channel_energy_min=float(loop.energy_min[i].min()),
                terminal_energy_min=float(loop.terminal_min[i].min()),
                port_dissipation_min=float(loop.dissipation_min[i].min()) if wave else None,
                prediction_rms=float(np.sqrt(err_sq[i] / n_i)) if maneuver else None,
                prediction_max_abs=float(err_max[i]) if maneuver else None,
                trace=trace,
            )
        )
    return outcomes
