"""Pure parts behind the reliability guarantees (no processes): the fault model, its wire
message, clock-offset invariance of the vehicle's decisions (test 5), the clock step detection,
and braking after a stalled loop (a bug test 2 found)."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from teleop_core.clocksync import ClockSync
from teleop_core.faults import Fault, FaultConfig, FaultKind, FaultModel
from teleop_core.livelink import LiveLink
from teleop_core.modes import Encoder, Mode
from teleop_core.wire import CommandFlags, OperatorCommand, WireError, encode
from vehicle_agent.backends import SimBackend
from vehicle_agent.control import ControllerConfig, Limits, VehicleController

DT = 0.005


def test_gilbert_elliott_loss_matches_its_stationary_rate_and_burst_length() -> None:
    m = FaultModel(np.random.default_rng(1))
    m.set([Fault(1, FaultKind.BURST_LOSS, p_enter=0.02, p_exit=0.25)])
    lost = np.array([not m.apply(0.0) for _ in range(200_000)])
    assert lost.mean() == pytest.approx(0.02 / 0.27, rel=0.05)
    edges = np.flatnonzero(np.diff(lost.astype(int)))
    runs = np.diff(edges)[::2] if lost[edges[0] + 1] else np.diff(edges)[1::2]
    assert runs.mean() == pytest.approx(1 / 0.25, rel=0.1)


def test_duplicates_are_dropped_by_the_receiver_and_counted_exactly() -> None:
    link: LiveLink[int] = LiveLink(np.random.default_rng(0), delay_s=0.05, jitter_s=0.01)
    link.faults = FaultModel(np.random.default_rng(2))
    link.faults.set([Fault(1, FaultKind.DUPLICATE, probability=0.1)])
    released = []
    for i in range(5000):
        t = i * DT
        link.push(i, t, i, t)
        r = link.release(t, DT / 2)
        if r is not None:
            released.append(r.seq)
    assert link.counters.duplicate == link.faults.counters.duplicate > 400
    assert all(b > a for a, b in itertools.pairwise(released))


def test_a_delay_step_steps_and_an_outage_drops_everything() -> None:
    link: LiveLink[int] = LiveLink(np.random.default_rng(0), delay_s=0.1)
    link.faults = FaultModel(np.random.default_rng(0))
    link.push(0, 0.0, 0, 0.0)
    link.faults.set([Fault(1, FaultKind.DELAY_STEP, delay_s=0.2, until_s=1.0)])
    link.push(1, DT, 1, DT)
    assert link.release(0.1 + DT) is not None and link.latest_seq == 0
    assert link.release(0.3) is None
    assert link.release(0.31) is not None and link.latest_seq == 1  # no ramp: due at 0.305
    link.faults.set([Fault(2, FaultKind.OUTAGE, until_s=2.0)])
    assert not link.push(2, 1.5, 2, 1.5)
    assert link.counters.faulted == 1
    assert link.push(3, 2.0, 3, 2.0)  # expired at its until_s


def test_fault_config_round_trips_and_is_strict() -> None:
    fc = FaultConfig(
        "car0", 3, ((Fault(5, FaultKind.REORDER, probability=0.2, delay_s=0.05), 1.5),)
    )
    back = FaultConfig.from_json(fc.to_json(), "car0")
    assert back == fc
    obj = json.loads(fc.to_json())
    for broken in (
        {**obj, "extra": 1},
        {**obj, "faults": [{**obj["faults"][0], "kind": "meteor"}]},
        {**obj, "faults": [{**obj["faults"][0], "probability": 2.0}]},
        {**obj, "faults": [{**obj["faults"][0], "remaining_s": -1}]},
        {**obj, "faults": [obj["faults"][0], obj["faults"][0]]},
        {**obj, "faults": [{k: v for k, v in obj["faults"][0].items() if k != "delay_s"}]},
    ):
        with pytest.raises(WireError):
            FaultConfig.from_json(json.dumps(broken), "car0")
    with pytest.raises(WireError, match="vehicle"):
        FaultConfig.from_json(fc.to_json(), "car1")


def _controller() -> VehicleController:
    lim = Limits(7.5, -0.4189, 0.4189, 10.0, 5.0)
    return VehicleController(
        ControllerConfig("car0", DT, 0.3, lim), SimBackend(), np.random.default_rng(0)
    )


def _command(seq: int, stamp: float, offset: float, flags: CommandFlags) -> bytes:
    return encode(
        OperatorCommand(
            "car0", 7, seq, stamp, offset, (0.2, 0.0), (1e6, 1e6), Mode.RAW, Encoder.MATCHED,
            (7.5, 5.0), flags,
        )
    )  # fmt: skip


@pytest.mark.parametrize("offset", [2.0, -2.0])
def test_5_a_clock_offset_changes_no_decision_of_the_vehicle(offset: float) -> None:
    """5 (pure part). The vehicle's clock shifted by ``offset`` and the station's estimate equal
    to it: the same commands, jittered, give the same releases, drops, arm decisions and
    setpoints as with no offset, tick for tick."""
    runs = []
    for skew in (0.0, offset):
        c = _controller()
        c.link.configure(0.1, 0.03, 0.05)
        if skew:
            c.faults.set([Fault(1, FaultKind.CLOCK_OFFSET, offset_s=skew)])
            c._faults_heard_s = math.inf  # no station to renew the lease here
        out = []
        for i in range(1200):
            now = 50.0 + i * DT
            flags = CommandFlags.ARM | (CommandFlags.ARM_PULSE if i < 20 else CommandFlags.NONE)
            if i % 97 != 50:  # some gaps
                c.submit_command(_command(i, now, skew, flags), now)
            r = c.tick(now)
            c.finish_tick()
            out.append((r.speed_setpoint_mps, r.feedback.ack_seq, r.feedback.flags))
            assert r.feedback.stamp_s == pytest.approx(now + skew)
        runs.append((out, c.drop_counts()))
    assert runs[0] == runs[1]


def test_clock_step_restarts_the_estimate() -> None:
    sync = ClockSync(step_tolerance_s=0.005)
    for i in range(64):
        sync.add(i, i + 0.0005, i + 0.001)
    sync.add(70.0, 72.0005, 70.001)  # the remote clock stepped by 2 s
    est = sync.estimate()
    assert est is not None and est.offset_s == pytest.approx(2.0) and sync.steps == 1


def test_braking_follows_real_time_after_a_stalled_loop() -> None:
    """Regression: the brake ramp used the loop's dt clamped to 5 periods, so a loop starved of
    CPU braked slower than ``decel`` in real time (test 2 on a loaded machine: 1.2 s to stop
    instead of 0.9)."""
    c = _controller()
    now = 10.0
    for i in range(300):
        flags = CommandFlags.ARM | (CommandFlags.ARM_PULSE if i < 20 else CommandFlags.NONE)
        c.submit_command(_command(i, now, 0.0, flags), now)
        c.tick(now)
        now += DT
    v0 = c.applied[0]
    assert v0 > 1.0
    start = now
    while c.applied[0] > 0:  # no more commands; the loop now runs only every 50 ms
        now += 0.05
        c.tick(now)
    assert now - start <= 0.3 + v0 / 5.0 + 0.05 + 1e-9
