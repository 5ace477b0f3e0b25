"""One control law: the batched simulator and the live adapters compute the same thing.

The same recorded inputs (the operator's command, and what the links released at every tick)
run (a) through the batched simulator, several cases with different parameters in one batch,
and (b) through the live controllers' own tick at batch 1, in process on a fake clock. The link
emulators of the live controllers are replaced by a replay of what the simulator's link model
released (the network is the only part swapped); the vehicle's backend replays the simulator's
plant (the hardware boundary). Every output must be bit-identical at every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pytest

from station.config import ConfigStore, Impedances, LiveConfig
from station.inputs.base import OperatorInput
from station.operator import OperatorController, live_tank
from teleop_core.livelink import LinkCounters, Released
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.sim import ClosedLoop, SimCase
from teleop_core.vehicle import VehicleParams
from teleop_core.wire import (
    CommandFlags,
    FeedbackFlags,
    LinkConfig,
    OperatorCommand,
    VehicleFeedback,
    decode_command,
)
from vehicle_agent.backends.base import Measurement
from vehicle_agent.control import ControllerConfig, Limits, VehicleController

DT = 0.005
STEPS = 900
CHANGE_AT = 500
"""Tick at which every case's delay changes (shrinks: the links' rings are sized for the
largest)."""

CASES = [
    SimCase("raw", mode=Mode.RAW, delay_s=0.1, jitter_s=0.01, loss=0.05, b=6.0),
    SimCase("wave", mode=Mode.WAVE, delay_s=0.2, jitter_s=0.02, loss=0.1, energy_guard=True),
    SimCase("wave-refl", mode=Mode.WAVE, encoder=Encoder.REFLECTING, delay_s=0.15, b=9.0),
    SimCase(
        "smith",
        mode=Mode.WAVE_SMITH,
        delay_s=0.25,
        jitter_s=0.01,
        b_steering=4.0,
        model=VehicleParams(time_constant_s=0.4),
    ),
    SimCase(
        "mj",
        mode=Mode.WAVE_MJ,
        steering_predictor=Predictor.MJ,
        delay_s=0.3,
        jitter_s=0.02,
        loss=0.05,
        energy_guard=True,
        b=9.0,
    ),
    SimCase("mj-refl", mode=Mode.WAVE_MJ, encoder=Encoder.REFLECTING, delay_s=0.2),
    SimCase(
        "linear",
        mode=Mode.WAVE_MJ,
        predictor=Predictor.LINEAR,
        steering_predictor=Predictor.LINEAR,
        delay_s=0.2,
        loss=0.1,
    ),
    SimCase(
        "mixed",
        mode=Mode.WAVE_MJ,
        predictor=Predictor.ZOH,
        steering_predictor=Predictor.MJ,
        delay_s=0.25,
        jitter_s=0.01,
    ),
    SimCase("zoh", mode=Mode.WAVE_MJ, predictor=Predictor.ZOH, delay_s=0.2, jitter_s=0.01),
    SimCase(
        "predictors",
        mode=Mode.WAVE_PREDICTORS,
        delay_s=0.3,
        jitter_s=0.02,
        loss=0.05,
        energy_guard=True,
        vehicle=VehicleParams(time_constant_s=0.6),
    ),
]
CASES = [replace(c, dt_s=DT) for c in CASES]
NEW_DELAY = {c.name: 0.5 * c.delay_s for c in CASES}


def operator_input(n: int) -> np.ndarray:
    """The recorded command: neutral for 0.1 s, then a throttle ramp and two minimum-jerk-like
    steering movements, the same for every case."""
    t = n * DT
    if t < 0.1:
        return np.zeros(2)
    thr = min(0.6, 0.8 * (t - 0.1))
    steer = 0.5 * math.sin(2.0 * (t - 0.1)) ** 3
    return np.array([thr, steer])


@dataclass
class Recorded:
    """What the simulator did at every tick, per case."""

    back: list[list[tuple[int, np.ndarray] | None]] = field(default_factory=list)
    fwd: list[list[tuple[int, np.ndarray] | None]] = field(default_factory=list)
    y_r: list[np.ndarray] = field(default_factory=list)
    u_o: list[np.ndarray] = field(default_factory=list)
    e_o: list[np.ndarray] = field(default_factory=list)
    y_o: list[np.ndarray] = field(default_factory=list)
    v_o: list[np.ndarray] = field(default_factory=list)
    x_r: list[np.ndarray] = field(default_factory=list)
    u_r: list[np.ndarray] = field(default_factory=list)
    v_r: list[np.ndarray] = field(default_factory=list)
    e_r: list[np.ndarray] = field(default_factory=list)
    setpoint: list[np.ndarray] = field(default_factory=list)


def run_bench() -> Recorded:
    loop = ClosedLoop(CASES)
    rec = Recorded()
    x_o = np.zeros((len(CASES), 2))
    last_b = loop.back.latest.copy()
    for n in range(STEPS):
        if n == CHANGE_AT:
            d = np.array([NEW_DELAY[c.name] for c in CASES])
            loop.set_delay(d, d)
        x_o[:] = operator_input(n)
        last_f = loop.fwd.latest.copy()
        loop.tick(x_o)
        rec.y_r.append(loop.y_r.copy())  # the measurement the vehicle step used
        new_b = loop.back.latest != last_b
        new_f = loop.fwd.latest != last_f
        rec.back.append(
            [(int(loop.back.latest[i]), loop.back.held[i].copy()) if new_b[i] else None
             for i in range(len(CASES))]
        )  # fmt: skip
        rec.fwd.append(
            [(int(loop.fwd.latest[i]), loop.fwd.held[i].copy()) if new_f[i] else None
             for i in range(len(CASES))]
        )  # fmt: skip
        last_b = loop.back.latest.copy()
        o, v = loop.op_out, loop.veh_out
        for name, arr in (
            ("u_o", o.u_o),
            ("e_o", o.energy),
            ("y_o", o.y_o),
            ("v_o", o.v_o),
            ("x_r", v.x_r),
            ("u_r", v.u_r),
            ("v_r", v.v_r),
            ("e_r", v.energy),
            ("setpoint", loop.veh.setpoint),
        ):
            getattr(rec, name).append(arr.copy())
    return rec


class ReplayLink:
    """Stands in for a live link emulator: releases, at each tick, what the simulator's link
    model released then (``script[tick]``), whatever was pushed."""

    def __init__(self, releases: list[Released[Any] | None]) -> None:
        self.releases = releases
        self.tick = 0
        self.counters = LinkCounters()
        self.faults = None

    def push(self, *args: Any, **kwargs: Any) -> None:
        pass

    def configure(self, *args: Any) -> None:
        pass

    def reset(self) -> None:
        pass

    def release(self, now_s: float, lead_s: float = 0.0) -> Released[Any] | None:
        rel = self.releases[self.tick]
        self.tick += 1
        return rel


class RecordedInput:
    name = "recorded"
    disarm_on_disconnect = False

    def __init__(self) -> None:
        self.n = 0

    def read(self, now_s: float) -> OperatorInput:
        x = operator_input(self.n)
        self.n += 1
        return OperatorInput(float(x[0]), float(x[1]), True)

    def feedback(self, torque: float) -> None:
        pass

    def close(self) -> None:
        pass


class Inputs:
    """The operator controller's input manager, with the recorded source."""

    def __init__(self) -> None:
        self.source = RecordedInput()

    def read(self, now_s: float) -> OperatorInput:
        return self.source.read(now_s)

    def feedback(self, torque: float) -> None:
        pass


def live_config(c: SimCase, delay: float) -> LiveConfig:
    return LiveConfig(
        delay_s=delay,
        jitter_s=c.jitter_s,
        loss=c.loss,
        mode=c.mode,
        encoder=c.encoder,
        predictor=c.predictor,
        steering_predictor=c.steering_predictor,
        b=Impedances(speed=c.b, steering=c.b_steering),
        energy_guard=c.guarded,
    )


def run_operator(i: int, rec: Recorded) -> dict[str, list[np.ndarray]]:
    c = CASES[i]
    store = ConfigStore(live_config(c, c.delay_s))
    sent: list[bytes] = []
    ctl = OperatorController(
        "car0",
        DT,
        store,
        Inputs(),  # type: ignore[arg-type]
        sent.append,
        c.model,
        np.random.default_rng(0),
        session=7,
    )
    ctl.arm(0.0)  # the bench's operator drives from the start; a station drives once armed
    releases: list[Released[Any] | None] = []
    for n in range(STEPS):
        item = rec.back[n][i]
        if item is None:
            releases.append(None)
            continue
        seq, held = item
        kf = int(held[4])
        fb = VehicleFeedback(
            vehicle_id="car0",
            session=7,
            seq=seq,
            stamp_s=seq * DT,
            u_r=(float(held[0]), float(held[1])),
            y_r=(0.0, 0.0),
            energy=(float(held[2]), float(held[3])),
            ack_seq=max(kf, 0),
            ack_stamp_s=kf * DT if kf >= 0 else math.nan,
            forward_delay_s=(seq - kf) * DT if kf >= 0 else math.nan,
            mode=c.mode,
            encoder=c.encoder,
            config_version=1,
            flags=FeedbackFlags.HAS_ACK if kf >= 0 else FeedbackFlags.NONE,
        )
        releases.append(Released(seq, seq * DT, fb, -math.inf, seq * DT))
    ctl.back = ReplayLink(releases)  # type: ignore[assignment]
    out: dict[str, list[np.ndarray]] = {"u_o": [], "e_o": [], "y_o": [], "v_o": []}
    for n in range(STEPS):
        if n == CHANGE_AT:
            store.patch({"delay_s": NEW_DELAY[c.name]})
        snap = ctl.tick(n * DT)
        cmd = decode_command(sent[-1], "car0")
        out["u_o"].append(np.array(cmd.u_o))
        out["e_o"].append(np.array(cmd.energy))
        out["y_o"].append(np.array(snap.y_o))
        out["v_o"].append(np.array(snap.v_o))
    return out


class ReplayBackend:
    """The hardware boundary: the car's measurement is the simulator's plant, tick by tick."""

    name = "replay"

    def __init__(self, y_r: list[np.ndarray], i: int) -> None:
        self.y_r, self.i, self.n = y_r, i, 0

    def apply(self, speed: float, steer: float, dt: float) -> Measurement:
        self.n += 1
        y = self.y_r[min(self.n, len(self.y_r) - 1)][self.i]
        return Measurement(float(y[0]), float(y[1]), 0.0)

    def stop(self) -> None:
        pass

    def close(self) -> None:
        pass


def tank(c: SimCase, delay: float) -> tuple[float, float]:
    """The vehicle's tank capacity as the station would send it for a delay (both ways)."""
    if not c.guarded:
        return (0.0, 0.0)
    cap = live_tank(live_config(c, delay), c.model.v_max)
    return (float(cap[0]), float(cap[1]))


def run_vehicle(i: int, rec: Recorded) -> dict[str, list[np.ndarray]]:
    c = CASES[i]
    wide = Limits(1e3, -10.0, 10.0, 1e9, 1e3)
    cfg = ControllerConfig(
        "car0", DT, watchdog_s=100.0, limits=wide, params=c.vehicle, phase_lock=False
    )
    link = LinkConfig(
        "car0",
        version=1,
        delay_s=c.delay_s,
        jitter_s=c.jitter_s,
        loss=c.loss,
        mode=c.mode,
        encoder=c.encoder,
        b=(c.b, c.b_steering),
        energy_guard=c.guarded,
        predictor=c.predictor,
        steering_predictor=c.steering_predictor,
        tank=tank(c, c.delay_s),
    )
    ctl = VehicleController(cfg, ReplayBackend(rec.y_r, i), np.random.default_rng(0), link)  # type: ignore[arg-type]
    releases: list[Released[Any] | None] = []
    for n in range(STEPS):
        item = rec.fwd[n][i]
        if item is None:
            releases.append(None)
            continue
        seq, held = item
        cmd = OperatorCommand(
            vehicle_id="car0",
            session=7,
            seq=seq,
            stamp_s=seq * DT,
            clock_offset_s=0.0,
            u_o=(float(held[0]), float(held[1])),
            energy=(float(held[2]), float(held[3])),
            mode=c.mode,
            encoder=c.encoder,
            b=(c.b, c.b_steering),
            flags=CommandFlags.ARM | CommandFlags.ARM_PULSE,
        )
        releases.append(Released(seq, seq * DT, cmd, -math.inf, seq * DT))
    ctl.link = ReplayLink(releases)  # type: ignore[assignment]
    ctl.session = 7
    out: dict[str, list[np.ndarray]] = {k: [] for k in ("x_r", "u_r", "v_r", "e_r", "setpoint")}
    for n in range(STEPS):
        if n == CHANGE_AT:
            d = NEW_DELAY[c.name]
            ctl.submit_config(LinkConfig(**{**link.__dict__, "version": 2, "delay_s": d}).to_json())
        res = ctl.tick(n * DT)
        fb = res.feedback
        out["x_r"].append(np.array(fb.x_r))
        out["u_r"].append(np.array(fb.u_r))
        out["v_r"].append(np.array(fb.v_r))
        out["e_r"].append(np.array(fb.energy))
        out["setpoint"].append(ctl.law.setpoint[0].copy())
    return out


@pytest.fixture(scope="module")
def bench() -> Recorded:
    return run_bench()


def test_the_bench_exercises_what_it_claims(bench: Recorded) -> None:
    """Losses, jitter reordering and the delay change actually happen, and the car moves."""
    for i, c in enumerate(CASES):
        got = [r for r in (step[i] for step in bench.fwd) if r is not None]
        seqs = [s for s, _ in got]
        if c.loss > 0 or c.jitter_s > 0:
            assert len(seqs) < STEPS * 0.99 or max(np.diff(seqs)) > 1, c.name
        assert max(abs(y[i, 0]) for y in bench.y_r) > 0.5, c.name


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c.name for c in CASES])
def test_operator_step_is_the_same_live_and_in_the_bench(bench: Recorded, i: int) -> None:
    live = run_operator(i, bench)
    for name in ("u_o", "e_o", "y_o", "v_o"):
        want = np.array([a[i] for a in getattr(bench, name)])
        got = np.array(live[name])
        bad = np.flatnonzero(np.any(want != got, axis=1))
        assert bad.size == 0, (
            f"{name} differs first at tick {bad[:1]}: {want[bad[:1]]} {got[bad[:1]]}"
        )


@pytest.mark.parametrize("i", range(len(CASES)), ids=[c.name for c in CASES])
def test_vehicle_step_is_the_same_live_and_in_the_bench(bench: Recorded, i: int) -> None:
    live = run_vehicle(i, bench)
    for name in ("x_r", "u_r", "v_r", "e_r", "setpoint"):
        want = np.array([a[i] for a in getattr(bench, name)])
        got = np.array(live[name])
        bad = np.flatnonzero(np.any(want != got, axis=1))
        assert bad.size == 0, (
            f"{name} differs first at tick {bad[:1]}: {want[bad[:1]]} {got[bad[:1]]}"
        )
