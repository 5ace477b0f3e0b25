"""Shared parts of the reliability tests: a zenoh tap on the vehicle's raw traffic, a constant
operator input, and the numbers every test bounds against."""

from __future__ import annotations

import bisect
import itertools
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import zenoh

from station.inputs.base import OperatorInput
from teleop_core.keys import vehicle_keys
from teleop_core.wire import (
    OperatorCommand,
    VehicleFeedback,
    WireError,
    decode_command,
    decode_feedback,
)
from teleop_runtime.zenoh_io import zenoh_config
from tests.station.live import wait_until

TOKEN = "reliability-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
WATCHDOG_S = 0.3
DECEL = 5.0
TIME_CONSTANT_S = 0.05
"""The simulated speed loop's time constant: fast, so "stopped" comes soon after the brake ramp."""
STOPPED_MPS = 0.02
PLANT_SETTLE_S = 0.25
"""From the end of the brake ramp to below STOPPED_MPS with a first-order lag of
TIME_CONSTANT_S (ln(decel·τ / 0.02) · τ ≈ 0.13 s), plus two loop periods and scheduling slack on
a loaded 2-core machine."""
VEHICLE_ENV = {"VEHICLE_TIME_CONSTANT_S": str(TIME_CONSTANT_S)}


@dataclass(frozen=True)
class Tick:
    t: float
    fb: VehicleFeedback


def _time(record: tuple[float, bytes]) -> float:
    return record[0]


class Tap:
    """A zenoh session of the test's own on the vehicle's raw feedback and the station's raw
    commands (not through any emulator), with the receive time of each.

    It keeps what it received as ``(receive time, bytes)`` pairs and decodes them when asked:
    such pairs hold no object the garbage collector tracks, so a module's history (about 400
    records a second) adds nothing to a collection's walk, which would otherwise grow with it
    and stall a station running in the test process past the car's watchdog. What it keeps was
    decoded once on arrival: malformed payloads are left out."""

    def __init__(self, endpoint: str, vehicle_id: str = "car0") -> None:
        self.session = zenoh.open(zenoh_config("peer", connect=[endpoint]))
        k = vehicle_keys(vehicle_id)
        self.lock = threading.Lock()
        self._feedback: list[tuple[float, bytes]] = []
        self._commands: list[tuple[float, bytes]] = []
        self._subs = [
            self.session.declare_subscriber(k.feedback, self._on_feedback),
            self.session.declare_subscriber(k.command, self._on_command),
        ]

    def _on_feedback(self, s: zenoh.Sample) -> None:
        t, data = time.monotonic(), s.payload.to_bytes()
        try:
            decode_feedback(data)
        except WireError:
            return
        with self.lock:
            self._feedback.append((t, data))

    def _on_command(self, s: zenoh.Sample) -> None:
        t, data = time.monotonic(), s.payload.to_bytes()
        try:
            decode_command(data)
        except WireError:
            return
        with self.lock:
            self._commands.append((t, data))

    def _since(self, records: list[tuple[float, bytes]], t0: float) -> list[tuple[float, bytes]]:
        with self.lock:
            return records[bisect.bisect_left(records, t0, key=_time) :]

    def since(self, t0: float) -> list[Tick]:
        """The feedback received at ``t0`` or later, oldest first."""
        return [Tick(t, decode_feedback(data)) for t, data in self._since(self._feedback, t0)]

    def commands_since(self, t0: float) -> list[tuple[float, OperatorCommand]]:
        """The station's commands received at ``t0`` or later, oldest first."""
        return [(t, decode_command(data)) for t, data in self._since(self._commands, t0)]

    def latest(self) -> VehicleFeedback | None:
        with self.lock:
            last = self._feedback[-1][1] if self._feedback else None
        return None if last is None else decode_feedback(last)

    def speed(self) -> float:
        fb = self.latest()
        return 0.0 if fb is None else fb.y_r[0]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()  # type: ignore[no-untyped-call]


class Constant:
    """An input source that holds one command (the tests' operator)."""

    name = "constant"

    def __init__(self, throttle: float = 0.0, steering: float = 0.0) -> None:
        self.value = OperatorInput(throttle, steering, connected=True)

    def set(self, throttle: float, steering: float = 0.0) -> None:
        self.value = OperatorInput(throttle, steering, connected=True)

    def read(self, now_s: float) -> OperatorInput:
        return self.value

    def feedback(self, torque: float) -> None:
        """No force feedback."""

    def close(self) -> None:
        """Nothing to release."""


def trip_context(tap: Tap, t0: float) -> str:
    """Where a watchdog trip seen since ``t0`` came from, for the assertion's message: when the
    feedback first said tripped, and the longest silence since ``t0`` of the station's commands
    (the station stalled, or the link) and of the car's feedback (the car stalled), as the tap
    received them."""
    fb = tap.since(t0)
    cmd = [t for t, _ in tap.commands_since(t0)]
    first = next((x.t - t0 for x in fb if x.fb.watchdog_tripped), None)

    def longest(times: list[float]) -> str:
        if len(times) < 2:
            return "none received"
        gap, at = max((b - a, a) for a, b in itertools.pairwise(times))
        return f"{gap:.3f} s from +{at - t0:.2f} s"

    return (
        f"first tripped feedback at +{first:.2f} s" if first is not None else "no trip seen"
    ) + (
        f"; longest silence of the commands {longest(cmd)}, of the feedback "
        f"{longest([x.t for x in fb])}"
    )


def stop_time(ticks: list[Tick], t_fault: float) -> tuple[float, float, float]:
    """(time from the last command the vehicle acted on to standing still, the speed then, the
    last acted-on command's time), all on the vehicle clock (one machine: the test's clock).
    Only commands of the session driving when the fault came count (a new station may take over
    afterwards)."""
    before = [x for x in ticks if x.t <= t_fault + 0.05]
    assert before
    session = before[-1].fb.session
    last_ack = None
    t_last = v_last = None
    for x in ticks:
        if x.fb.session == session and (last_ack is None or x.fb.ack_seq != last_ack):
            last_ack, t_last, v_last = x.fb.ack_seq, x.fb.stamp_s, x.fb.y_r[0]
    assert t_last is not None and v_last is not None
    stopped = [x for x in ticks if x.fb.stamp_s > t_last and abs(x.fb.y_r[0]) < STOPPED_MPS]
    assert stopped, ("the car never stopped", t_last)
    return stopped[0].fb.stamp_s - t_last, v_last, t_last


def state(c: httpx.Client) -> dict[str, Any]:
    r: dict[str, Any] = c.get("/api/state").json()
    return r


def wait_speed(tap: Tap, above: float, timeout_s: float = 15.0) -> None:
    """The car getting going is not what is timed: generous for a busy machine."""
    wait_until(lambda: tap.speed() > above, timeout_s, f"speed above {above}", 0.01)


def cpu_steal() -> float:
    """CPU time the hypervisor took from this VM so far, s summed over all CPUs (``steal`` in
    ``/proc/stat``): a timing test prints it, so a failure on a busy host says so."""
    fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
    return int(fields[8]) / os.sysconf("SC_CLK_TCK")


def arm_through_neutral(c: Any, runtime: Any, src: Constant) -> None:
    """Arm as an operator does: an arm holds the car until the input has been neutral once, so
    the pedal is lifted around the arm and pressed again once the station has seen neutral."""
    held = src.value
    src.set(0.0)
    assert c.post("/api/arm").status_code == 200
    wait_until(lambda: not runtime.inputs.waiting_neutral, 5, "the input to read neutral")
    src.set(held.throttle, held.steering)
