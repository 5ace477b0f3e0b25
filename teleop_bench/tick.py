"""``teleop-bench tick [--ticks N] [--rate HZ] [--json F]``: what one live tick costs, in process.

The station's operator controller and the car's controller (sim backend) tick against each other
in this process, with no zenoh and no REST server: each command and feedback goes through its
real encoder, decoder and link emulator (zero delay), the station's input is the scripted
maneuver operator, and the car is armed. Five phases of ``--ticks`` ticks each:

1. **warm**: tick after tick, no pause, so the interpreter's and the law's working set stays in
   the CPU's caches;
2. **paced**: a sleep of one period (``--rate``) before each tick, as the live loops do: what a
   tick costs when the caches were shared with the rest of the machine while it slept;
3. **law**: warm again, with the law's compiled step timed on its own, and the cost of a compiled
   function with the same arguments and an empty body (``law.entry_for`` of it): the floor of a
   call from the interpreter at batch 1, spent unboxing the state's arrays;
4. **law alone, paced**: only the two ends' compiled steps, each after a period's sleep, then
   each after a period's busy wait instead: what a tick would cost if its whole path from the
   received bytes to the published ones were one compiled call (a lower bound: the decode, the
   link emulation and the pack are not in it), and whether what the pause costs is the sleep
   itself or the time the machine has to evict the step's code and data;
5. **by part, paced**: the paced phase again with each part of each end's tick (the inbox, the
   link emulator, the law, the message, the hand-off, what follows it) timed by a wrapper of
   its own: where a paced tick's time goes (each wrapper adds its call's cost).

Figures (``--json``, microseconds, p50/p90): per end, ``handoff`` (tick start -> the encoded
bytes handed to the publisher: the live probes' ``*_handoff``), ``tick`` (the whole tick), for
``warm`` and ``paced``; ``law`` and ``call_floor`` per end; ``law_paced``: per end, the step
``after_sleep_us`` and ``after_spin_us``; ``pieces_paced``: per end, the phase's ``tick_us`` and
per part its ``calls`` and time. ``teleop-bench live`` measures the
same hand-off between two processes; this one separates what the code costs from what the
machine adds (docs/performance.md).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable, Sequence
from typing import Any

import numba
import numpy as np

import station.operator as operator_module
from station.config import ConfigStore, LiveConfig
from station.inputs.manager import InputManager
from station.inputs.script import ScriptedInput, ScriptSpec
from station.operator import OperatorController
from teleop_bench.live import machine
from teleop_bench.output import add_rate_and_json, json_path_ok, write_json
from teleop_core.jit import NO_RUNTIME
from teleop_core.law import entry_for
from teleop_core.vehicle import VehicleParams
from teleop_core.wire import VehicleFeedback, encode
from vehicle_agent.agent import controller_config
from vehicle_agent.backends.sim import SimBackend
from vehicle_agent.control import VehicleController
from vehicle_agent.settings import VehicleSettings

VEHICLE_ID = "car0"
WARMUP_TICKS = 500
"""Ticks before the first phase: the law compiled or loaded, the predictors past their start."""


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--ticks must be an integer, got {text!r}") from None
    if not 100 <= v <= 1_000_000:
        raise argparse.ArgumentTypeError(f"--ticks must be in [100, 1000000], got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="teleop-bench tick", description=__doc__.split("\n\n")[0].split(": ", 1)[1]
    )
    p.add_argument("--ticks", type=_count, default=4000, help="ticks per phase (default 4000)")
    add_rate_and_json(p, "loop rate, Hz: the paced phase's sleep and dt")
    return p


class Pair:
    """A station's operator controller and a car's controller, ticking against each other.

    The operator's input is the scripted maneuver (``ticks`` of it), or ``inputs``; its live
    configuration ``config`` (default: the station's)."""

    def __init__(
        self,
        period_s: float,
        ticks: int,
        inputs: InputManager | None = None,
        config: LiveConfig | None = None,
    ) -> None:
        self.period_s = period_s
        if inputs is None:
            spec = ScriptSpec(scenario="maneuver", duration_s=(ticks + 10) * period_s, step=0.5)
            inputs = InputManager()
            inputs.switch(ScriptedInput(spec, period_s), wait_for_neutral=False)
        self.inputs = inputs
        self.commands: list[bytes] = []
        self.feedback: list[bytes] = []
        self.op = OperatorController(
            VEHICLE_ID,
            period_s,
            ConfigStore(config or LiveConfig()),
            self.inputs,
            self._publish,
            VehicleParams(),
            np.random.default_rng(0),
        )
        cfg = controller_config(VehicleSettings(vehicle_id=VEHICLE_ID, rate=1.0 / period_s))
        self.car = VehicleController(cfg, SimBackend(cfg.params), np.random.default_rng(1))
        self.n = 0
        self._start = 0.0
        self.handoff: dict[str, list[float]] = {"station": [], "vehicle": []}
        self.tick: dict[str, list[float]] = {"station": [], "vehicle": []}
        self.op.arm(0.0)

    def _publish(self, data: bytes) -> None:
        self.handoff["station"].append(time.perf_counter() - self._start)
        self.commands.append(data)

    def _send(self, fb: VehicleFeedback) -> None:
        data = encode(fb)  # the agent encodes in its send, before its probe
        self.handoff["vehicle"].append(time.perf_counter() - self._start)
        self.feedback.append(data)

    def step(self) -> None:
        """One tick of each end at the next multiple of the period, each taking in what the
        other sent on the tick before."""
        now = self.n * self.period_s
        self.n += 1
        for data in self.commands:
            self.car.submit_command(data, now)
        self.commands.clear()
        self._start = t = time.perf_counter()
        self.car.tick(now, self._send)
        self.tick["vehicle"].append(time.perf_counter() - t)
        for data in self.feedback:
            self.op.submit_feedback(data)
        self.feedback.clear()
        self._start = t = time.perf_counter()
        self.op.tick(now)
        self.tick["station"].append(time.perf_counter() - t)

    def reset_samples(self) -> None:
        for d in (self.handoff, self.tick):
            for v in d.values():
                v.clear()


def _us(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e6
    return {"p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90))}


def _timed(obj: Any, attr: str, into: list[float]) -> Callable[[], None]:
    """Time every call of ``obj.attr`` into ``into``; returns the undo."""
    f = getattr(obj, attr)

    def timed(*args: Any, **kwargs: Any) -> Any:
        t = time.perf_counter()
        out = f(*args, **kwargs)
        into.append(time.perf_counter() - t)
        return out

    setattr(obj, attr, timed)
    return lambda: setattr(obj, attr, f)


def call_floor(args: tuple[Any, ...], calls: int = 5000) -> list[float]:
    """Per-call times of a compiled function taking ``args`` and doing nothing, through its
    entry point, compiled as the law is (no numba runtime): what calling the law from the
    interpreter costs before any of its work."""
    names = ", ".join(f"a{i}" for i in range(len(args)))
    scope: dict[str, Any] = {}
    exec(f"def empty({names}):\n    return None\n", scope)
    empty = entry_for(numba.njit(nogil=True, **NO_RUNTIME)(scope["empty"]), *args)
    out = []
    for _ in range(calls):
        t = time.perf_counter()
        empty(*args)
        out.append(time.perf_counter() - t)
    return out


def _pieces(pair: Pair) -> dict[str, list[tuple[Any, str, str]]]:
    """Per end, the parts of its tick that :func:`pieces_paced` times: ``(object, attribute,
    name)``, in the order the tick calls them; the car's up to its send (which encodes and
    hands over), then what it does after the hand-off."""
    car, op = pair.car, pair.op
    return {
        "vehicle": [
            (car, "_drain", "drain (decoded commands into the link emulator)"),
            (car, "_hand_over", "hand-over check"),
            (car.link, "release", "link release"),
            (car, "_act_on", "act on the command (watchdog, arming)"),
            (car.safety, "check", "safety check"),
            (car, "_params", "law parameters"),
            (car, "_step", "law step"),
            (car, "_feedback", "build the feedback"),
            (pair, "_send", "encode and hand over"),
            (car, "_actuate", "after: servo limits"),
            (car.backend, "apply", "after: backend"),
        ],
        "station": [
            (op, "_drain", "drain (decoded feedback into the link emulator)"),
            (op.back, "release", "link release"),
            (op.inputs, "read", "read the input"),
            (op, "_step", "law step"),
            (operator_module, "encode", "encode the command"),
            (op, "_snapshot", "after: snapshot"),
        ],
    }


def pieces_paced(pair: Pair, ticks: int, period_s: float) -> dict[str, dict[str, Any]]:
    """Each end's tick, paced as in the paced phase, with every part :func:`_pieces` names
    timed on its own (a wrapper around it: each adds its own call's cost to the tick). Per
    end: ``tick_us`` of these ticks and ``pieces``, per part its ``calls`` and time."""
    parts = _pieces(pair)
    times: dict[str, dict[str, list[float]]] = {
        end: {name: [] for _, _, name in p} for end, p in parts.items()
    }
    undo = [
        _timed(obj, attr, times[end][name]) for end, p in parts.items() for obj, attr, name in p
    ]
    pair.reset_samples()
    try:
        for _ in range(ticks):
            time.sleep(period_s)
            pair.step()
    finally:
        for u in reversed(undo):
            u()
    return {
        end: {
            "tick_us": _us(pair.tick[end]),
            "pieces": {
                name: {"calls": len(v), **(_us(v) if v else {})} for name, v in times[end].items()
            },
        }
        for end in parts
    }


def measure(ticks: int, rate_hz: float) -> dict[str, Any]:
    period = 1.0 / rate_hz
    pair = Pair(period, WARMUP_TICKS + 3 * ticks)
    for _ in range(WARMUP_TICKS):
        pair.step()
    fig: dict[str, Any] = {"ticks": ticks, "rate_hz": rate_hz, "machine": machine()}
    for phase, pause in (("warm", 0.0), ("paced", period)):
        pair.reset_samples()
        t0 = time.perf_counter()
        for _ in range(ticks):
            if pause:
                time.sleep(pause)
            pair.step()
        fig[phase] = {
            end: {"handoff_us": _us(pair.handoff[end]), "tick_us": _us(pair.tick[end])}
            for end in ("station", "vehicle")
        }
        fig[phase]["wall_s"] = time.perf_counter() - t0
    law: dict[str, list[float]] = {"station": [], "vehicle": []}
    pair.car._params()  # the car's step stays bound to these parameters through the phase
    undo = (_timed(pair.op, "_step", law["station"]), _timed(pair.car, "_step", law["vehicle"]))
    for _ in range(ticks):
        pair.step()
    for u in undo:
        u()
    vehicle_args = (*pair.car._law_args, 0.0, period, pair.car._law_out, 0, 1)
    fig["law"] = {
        "station": {
            "step_us": _us(law["station"]),
            "call_floor_us": _us(call_floor(pair.op._law_args)),
        },
        "vehicle": {"step_us": _us(law["vehicle"]), "call_floor_us": _us(call_floor(vehicle_args))},
    }
    fig["driven"] = {"speed_mps": pair.car.measurement.speed_mps, "armed": pair.car.safety.armed}
    steps = {
        "station": (pair.op._step, pair.op._law_args),
        "vehicle": (
            pair.car._step,
            (*pair.car._law_args, pair.n * period, period, pair.car._law_out, 0, 1),
        ),
    }
    fig["law_paced"] = {
        end: {"after_sleep_us": _us(v[0]), "after_spin_us": _us(v[1])}
        for end, v in law_alone_paced(steps, ticks, period).items()
    }
    fig["pieces_paced"] = pieces_paced(pair, ticks, period)
    return fig


def _spin(seconds: float) -> None:
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def law_alone_paced(
    steps: dict[str, tuple[Callable[..., None], tuple[Any, ...]]], ticks: int, period_s: float
) -> dict[str, tuple[list[float], list[float]]]:
    """Each end's compiled step called on its own (``steps``: the entry and its arguments),
    ``ticks`` times after a sleep of ``period_s`` and as often after a busy wait as long;
    per end, the two lists of call times, s. The steps run on the ends' own state with the
    last tick's inputs: the figures are the law's, not a tick's."""
    out: dict[str, tuple[list[float], list[float]]] = {end: ([], []) for end in steps}
    for pause, k in ((time.sleep, 0), (_spin, 1)):
        for _ in range(ticks):
            pause(period_s)
            for end, (step, args) in steps.items():
                t = time.perf_counter()
                step(*args)
                out[end][k].append(time.perf_counter() - t)
    return out


def report(fig: dict[str, Any]) -> list[str]:
    lines = [
        f"teleop-bench tick: {fig['ticks']} ticks a phase at {fig['rate_hz']:g} Hz, in process"
    ]
    for end in ("station", "vehicle"):
        w, p, law = fig["warm"][end], fig["paced"][end], fig["law"][end]
        lines.append(
            f"  {end:8s} hand-off p50 {w['handoff_us']['p50']:6.1f} us warm, "
            f"{p['handoff_us']['p50']:6.1f} us paced; tick p50 {w['tick_us']['p50']:6.1f} / "
            f"{p['tick_us']['p50']:6.1f} us; law step p50 {law['step_us']['p50']:5.1f} us, "
            f"of which the call {law['call_floor_us']['p50']:4.1f} us"
        )
    for end in ("station", "vehicle"):
        lp = fig["law_paced"][end]
        lines.append(
            f"  {end:8s} law step alone p50 {lp['after_sleep_us']['p50']:5.1f} us after a "
            f"period's sleep, {lp['after_spin_us']['p50']:5.1f} us after a period's busy wait"
        )
    for end in ("station", "vehicle"):
        pp = fig["pieces_paced"][end]
        parts = ", ".join(
            f"{name} {v['p50']:.1f}" for name, v in pp["pieces"].items() if v["calls"]
        )
        lines.append(
            f"  {end:8s} paced, by part (p50, us; tick {pp['tick_us']['p50']:.1f}): {parts}"
        )
    return lines


def main(argv: Sequence[str]) -> int:
    args = build_parser().parse_args(argv)
    if not json_path_ok("teleop-bench tick", args.json):
        return 2
    fig = measure(args.ticks, args.rate)
    for line in report(fig):
        print(line)
    write_json(args.json, fig)
    return 0
