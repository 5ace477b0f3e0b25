"""The agent with real zenoh peers on 127.0.0.1: an in-process agent, a test station peer."""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable

import pytest
import zenoh
from agent_helpers import wait_alive
from station_peer import StationPeer

from teleop_core.clocksync import ClockSync
from teleop_core.keys import vehicle_keys
from teleop_core.livelink import LiveLink
from teleop_core.modes import Mode
from teleop_core.wire import WIRE_VERSION, OperatorCommand, TimeReply, decode_time_reply, encode
from vehicle_agent.agent import VehicleAgent

StartAgent = Callable[..., VehicleAgent]
Station = Callable[..., StationPeer]


def _speed(peer: StationPeer) -> float:
    fb = peer.latest_feedback()
    return fb.y_r[0] if fb is not None else 0.0


def test_commands_drive_the_simulated_car(start_agent: StartAgent, station: Station) -> None:
    start_agent()
    peer = station()
    fb = peer.latest_feedback()
    assert fb is not None
    assert not fb.armed
    assert not fb.has_ack or fb.ack_seq <= peer.seq
    peer.set(x_o=(0.5, 0.2))
    peer.arm()
    peer.wait_for(lambda: _speed(peer) > 3.0, 6.0, "speed above 3 m/s at half throttle")
    fb = peer.latest_feedback()
    assert fb is not None
    assert fb.armed
    assert fb.has_ack
    assert 0 <= peer.seq - fb.ack_seq < 20  # acting on what was just sent
    assert fb.y_r[1] > 0  # steering left: positive yaw rate
    st = peer.wait_for(lambda: (s := peer.latest_status()) and s.armed and s, 1.0, "status")
    assert st.backend == "sim"
    assert st.speed > 2.5
    assert st.link_ok
    assert st.mode == Mode.WAVE
    # the simulated car drives on its track (the oval by default) and reports where it is
    assert st.track == "oval" and st.pose is not None and st.progress_m is not None
    assert st.progress_m > 0.5 and math.hypot(st.pose[0], st.pose[1] + 6.0) > 0.5
    assert st.off_track is not None


@pytest.mark.parametrize("delay_s", [0.0, 0.5, 1.0])
def test_measured_forward_delay_matches_the_configured_one(
    start_agent: StartAgent, station: Station, delay_s: float
) -> None:
    """The forward delay the loop computes for each command, at the tick it first acts on it,
    is that command's true age, with the station's clock 50 s off the vehicle's and announced in
    the commands; and the emulator holds each command for the configured delay, never less.

    Agent and peer share this process's monotonic clock, so the true age is the feedback's tick
    stamp minus the command's stamp shifted back by 50 s. At zero delay that age is zenoh's
    transit plus the wait for the next tick, which a loaded machine stretches by milliseconds;
    above zero the emulator releases each command on schedule, so the age is the delay."""
    start_agent(rate=1000.0)
    peer = station(stamp_shift_s=-50.0)
    peer.set(mode=Mode.WAVE)
    peer.configure(version=7, delay_s=delay_s, mode="wave")
    peer.wait_for(
        lambda: (f := peer.latest_feedback()) and f.config_version == 7, 2.0, "config applied"
    )
    # a delay change ramps at the emulator's slew (LiveLink): measure once it is complete
    time.sleep(delay_s / LiveLink.DEFAULT_SLEW)
    t0 = time.monotonic()
    time.sleep(delay_s + 0.6)
    measured: dict[int, float] = {}
    true_age: dict[int, float] = {}
    for _, fb in peer.feedback_since(t0):
        if fb.has_ack and fb.ack_stamp_s + 50.0 > t0 + 0.05 and fb.ack_seq not in measured:
            measured[fb.ack_seq] = fb.forward_delay_s
            true_age[fb.ack_seq] = fb.stamp_s - (fb.ack_stamp_s + 50.0)
    assert len(measured) > 50
    # the loop's figure is the command's age: the clock offset is learnt, not assumed
    errors = [measured[s] - true_age[s] for s in measured]
    assert abs(statistics.median(errors)) <= 0.001, f"median error {statistics.median(errors)} s"
    ages = sorted(true_age.values())
    assert ages[0] >= delay_s - 0.0015, f"a command released {delay_s - ages[0]:.4f} s early"
    if delay_s > 0:
        median_age = statistics.median(ages)
        assert abs(median_age - delay_s) <= 0.002, f"median age {median_age:.4f} s"
    # the tail is scheduling latency of a loaded test machine, not the emulator
    assert ages[len(ages) * 9 // 10] <= delay_s + 0.010


def test_at_zero_delay_the_loop_locks_onto_the_commands_arrival(
    start_agent: StartAgent, station: Station
) -> None:
    """The phase lock goes by each command's arrival as zenoh's callback stamped it: at zero
    delay its estimate of ``tick - (arrival + margin)`` settles at zero (the loop ticks just
    after commands arrive). Fed the tick's own time instead, it would stay near ``-margin``;
    before the zero-delay lock there was no estimate at all."""
    # a margin wider than the default 0.3 ms: the two hypotheses (0 and -margin) stay apart by
    # more than the arrival jitter of a loaded machine
    agent = start_agent(phase_lock_margin_s=0.002)
    station()
    margin = agent.settings.phase_lock_margin_s
    time.sleep(1.5)  # a shift of at most 20 us per tick covers any phase within 0.7 s
    estimates = []
    for _ in range(40):
        estimates.append(agent.controller.phase.phase_s)
        time.sleep(0.025)
    assert None not in estimates
    assert abs(statistics.median(e for e in estimates if e is not None)) < margin / 3


def test_estop_latches_until_an_explicit_arm(start_agent: StartAgent, station: Station) -> None:
    start_agent(time_constant_s=0.05)
    peer = station()
    peer.set(x_o=(0.5, 0.0))
    peer.arm()
    peer.wait_for(lambda: _speed(peer) > 2.0, 5.0, "driving")
    t_estop = time.monotonic()
    peer.set(estop=True)
    peer.wait_for(lambda: (f := peer.latest_feedback()) and f.estop and not f.armed, 0.5, "estop")
    peer.wait_for(lambda: _speed(peer) < 0.05, 2.0, "stopped")
    assert time.monotonic() - t_estop < 0.1 + 3.75 / 5.0 + 0.3
    peer.set(estop=False)  # e-stop released, arm switch still on, commands flowing
    t = time.monotonic()
    while time.monotonic() - t < 0.5:
        fb = peer.latest_feedback()
        assert fb is not None
        assert fb.estop
        assert not fb.armed
        assert fb.y_r[0] < 0.05
        time.sleep(0.02)
    peer.arm()
    peer.wait_for(lambda: (f := peer.latest_feedback()) and f.armed and not f.estop, 1.0, "rearm")
    peer.wait_for(lambda: _speed(peer) > 1.0, 5.0, "driving again")  # as the first drive


def test_malformed_payloads_are_counted_and_ignored(
    start_agent: StartAgent, station: Station
) -> None:
    start_agent()
    peer = station()
    peer.set(x_o=(0.4, 0.0))
    peer.arm()
    peer.wait_for(lambda: _speed(peer) > 1.0, 5.0, "driving")
    good = peer.command()
    wrong_version = bytearray(encode(good))
    wrong_version[2] += 1
    foreign = encode(OperatorCommand(**{**good.__dict__, "vehicle_id": "car7"}))
    for _ in range(5):
        truncated = b"TW" + bytes([WIRE_VERSION]) + b"\x01\x04car0"  # a header, no body
        for data in (b"", b"\x00" * 3, truncated, bytes(wrong_version), foreign):
            peer.publish_raw(data)
    peer.config_pub.put(b"{oops")

    def counted() -> bool:
        st = peer.latest_status()
        return st is not None and (st.dropped["malformed"], st.dropped["version"],
                                   st.dropped["vehicle"]) == (16, 5, 5)  # fmt: skip

    peer.wait_for(counted, 3.0, "drop counters in status")
    st = peer.latest_status()
    assert st is not None
    assert st.armed
    assert st.link_ok
    seq0 = peer.latest_feedback().seq  # type: ignore[union-attr]
    peer.wait_for(lambda: peer.latest_feedback().seq > seq0 + 20, 2.0, "loop alive")  # type: ignore[union-attr]
    assert _speed(peer) > 1.0


def test_time_queryable_and_liveliness(
    start_agent: StartAgent, observer: Callable[[], zenoh.Session]
) -> None:
    start_agent(vehicle_id="car3")
    session = observer()
    wait_alive(session, "car3", 5.0)
    keys = vehicle_keys("car3")
    sync = ClockSync(window=16, best=3)
    replies: list[TimeReply] = []
    for _ in range(10):
        t_send = time.monotonic()
        for r in session.get(keys.time, timeout=2.0):
            if r.ok is not None:
                t_recv = time.monotonic()
                reply = decode_time_reply(r.ok.payload.to_bytes(), "car3")
                replies.append(reply)
                sync.add(t_send, reply.stamp_s, t_recv)
    assert len(replies) == 10
    est = sync.estimate()
    assert est is not None
    # one machine, one monotonic clock: the true offset is 0
    assert abs(est.offset_s) <= est.round_trip_s / 2 + 1e-6
    tokens = list(session.liveliness().get(keys.alive, timeout=2.0))
    assert [str(r.ok.key_expr) for r in tokens if r.ok is not None] == [keys.alive]
