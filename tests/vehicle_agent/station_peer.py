"""A minimal station for the tests: a real zenoh peer that publishes operator commands at a fixed
rate from a thread and records the vehicle's feedback and status.

Also runnable as a script (the "command source" the kill test kills):
``python station_peer.py --connect tcp/127.0.0.1:PORT --vehicle-id car0 --x 0.5 --arm``.
"""

from __future__ import annotations

import argparse
import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np
import zenoh

from teleop_core.keys import vehicle_keys
from teleop_core.law import operator_port
from teleop_core.modes import Encoder, Mode
from teleop_core.wire import (
    CommandFlags,
    LinkConfig,
    OperatorCommand,
    Status,
    VehicleFeedback,
    WireError,
    decode_feedback,
    encode,
)
from teleop_runtime.zenoh_io import declare_control_publisher, zenoh_config

T = TypeVar("T")


@dataclass(frozen=True)
class Intent:
    """What the test operator does: command ``x_o`` (normalized), mode, ``b``, flags."""

    x_o: tuple[float, float] = (0.0, 0.0)
    mode: Mode = Mode.WAVE
    encoder: Encoder = Encoder.MATCHED
    b: tuple[float, float] = (7.5, 5.0)
    arm: bool = False
    estop: bool = False
    sending: bool = True


class StationPeer:
    """Commands at ``rate_hz`` (stamped with ``clock() + stamp_shift_s``, announcing
    ``clock_offset_s``); feedback as ``(t_recv, VehicleFeedback)`` and status as
    ``(t_recv, Status)``."""

    def __init__(
        self,
        connect: str,
        vehicle_id: str = "car0",
        rate_hz: float = 200.0,
        stamp_shift_s: float = 0.0,
    ) -> None:
        self.keys = vehicle_keys(vehicle_id)
        self.vehicle_id = vehicle_id
        self.period_s = 1.0 / rate_hz
        self.stamp_shift_s = stamp_shift_s
        self.session = zenoh.open(zenoh_config("peer", connect=[connect]))
        self.cmd_pub = declare_control_publisher(self.session, self.keys.command)
        self.config_pub = self.session.declare_publisher(
            self.keys.config, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.raw_pub = self.session.declare_publisher(
            self.keys.command, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.feedback: list[tuple[float, VehicleFeedback]] = []
        self.status: list[tuple[float, Status]] = []
        self.bad_feedback = 0
        self._lock = threading.Lock()
        self._subs = [
            self.session.declare_subscriber(self.keys.feedback, self._on_feedback),
            self.session.declare_subscriber(self.keys.status, self._on_status),
        ]
        self.intent = Intent()
        self.session_id = random.randrange(1, 1 << 32)
        self.seq = 0
        self._pulse_until = -math.inf
        # load the law's compiled port now: the first command must not wait for it, or a short
        # arm pulse can end before anything is sent
        operator_port(0.0, 0.0, 1.0, True)
        self._energy = np.zeros((1, 2))
        """The wave energy sent so far, stamped on every command (as the station does)."""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # recording -------------------------------------------------------------------------------

    def _on_feedback(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        try:
            fb = decode_feedback(sample.payload.to_bytes(), self.vehicle_id)
        except WireError:
            self.bad_feedback += 1
            return
        with self._lock:
            self.feedback.append((t, fb))

    def _on_status(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        st = Status.from_json(sample.payload.to_bytes(), self.vehicle_id)
        with self._lock:
            self.status.append((t, st))

    def latest_feedback(self) -> VehicleFeedback | None:
        with self._lock:
            return self.feedback[-1][1] if self.feedback else None

    def latest_status(self) -> Status | None:
        with self._lock:
            return self.status[-1][1] if self.status else None

    def feedback_since(self, t0: float) -> list[tuple[float, VehicleFeedback]]:
        with self._lock:
            return [(t, f) for t, f in self.feedback if t >= t0]

    def wait_for(self, probe: Callable[[], T | None], timeout_s: float, what: str) -> T:
        """Poll ``probe`` until it returns something truthy; fail the test after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            v = probe()
            if v:
                return v
            time.sleep(0.005)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")

    # sending ---------------------------------------------------------------------------------

    def command(self, now: float | None = None, **flags_override: bool) -> OperatorCommand:
        """The next command for the current intent (advances seq and the energy counter)."""
        now = time.monotonic() if now is None else now
        it = self.intent
        x = np.array([it.x_o])
        if it.mode.uses_waves:
            matched = it.encoder is Encoder.MATCHED
            u = np.array([[operator_port(x[0, c], 0.0, it.b[c], matched)[1] for c in range(2)]])
        else:
            u = x
        self._energy += 0.5 * u * u * self.period_s
        energy = self._energy.copy()
        flags = CommandFlags.NONE
        if it.arm:
            flags |= CommandFlags.ARM
        if it.estop:
            flags |= CommandFlags.ESTOP
        if it.arm and now < self._pulse_until:
            flags |= CommandFlags.ARM_PULSE
        self.seq += 1
        return OperatorCommand(
            vehicle_id=self.vehicle_id,
            session=self.session_id,
            seq=self.seq,
            stamp_s=now + self.stamp_shift_s,
            clock_offset_s=-self.stamp_shift_s,
            u_o=(float(u[0, 0]), float(u[0, 1])),
            energy=(float(energy[0, 0]), float(energy[0, 1])),
            mode=it.mode,
            encoder=it.encoder,
            b=it.b,
            flags=flags,
        )

    def publish(self, cmd: OperatorCommand) -> None:
        self.cmd_pub.put(encode(cmd))

    def publish_raw(self, data: bytes) -> None:
        """Arbitrary bytes on the command key, never dropped by congestion control."""
        self.raw_pub.put(data)

    def configure(self, **fields: object) -> LinkConfig:
        cfg = LinkConfig(vehicle_id=self.vehicle_id, **fields)  # type: ignore[arg-type]
        self.config_pub.put(cfg.to_json())
        return cfg

    def set(self, **changes: object) -> None:
        self.intent = replace(self.intent, **changes)  # type: ignore[arg-type]

    def arm(self, pulse_s: float = 0.1) -> None:
        """Arm switch on and an arm pulse on the next ``pulse_s`` of commands."""
        self._pulse_until = time.monotonic() + pulse_s
        self.set(arm=True)

    def start(self) -> StationPeer:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = time.monotonic()
        k = 0
        while not self._stop.is_set():
            wait = t0 + k * self.period_s - time.monotonic()
            if wait > 0 and self._stop.wait(wait):
                return
            if self.intent.sending:
                self.publish(self.command())
            k += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        for s in self._subs:
            s.undeclare()
        self.session.close()


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--connect", required=True)
    p.add_argument("--vehicle-id", default="car0")
    p.add_argument("--x", type=float, default=0.0)
    p.add_argument("--arm", action="store_true", help="arm switch on with an arm pulse")
    p.add_argument("--arm-level", action="store_true", help="arm switch on, no pulse")
    a = p.parse_args()
    peer = StationPeer(a.connect, a.vehicle_id).start()
    peer.set(x_o=(a.x, 0.0), arm=a.arm_level)
    if a.arm:
        peer.arm()
    print("sending", flush=True)
    while True:
        time.sleep(1.0)


if __name__ == "__main__":
    main()
