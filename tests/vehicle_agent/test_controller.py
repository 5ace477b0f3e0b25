"""The per-tick logic with the clock passed in: no zenoh, no threads, exact times."""

from __future__ import annotations

import gc
import math
import sys
from dataclasses import replace

import numpy as np
import pytest

from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.waves import wave_from_command
from teleop_core.wire import CommandFlags, LinkConfig, OperatorCommand, encode
from vehicle_agent.backends import SimBackend
from vehicle_agent.control import ControllerConfig, Limits, TickResult, VehicleController

DT = 0.005
ARMED = CommandFlags.ARM
PULSE = CommandFlags.ARM | CommandFlags.ARM_PULSE


class Bench:
    """A controller, a sim backend and a fake station stepping together at ``DT``."""

    def __init__(self, watchdog_s: float = 0.3, **limits: float) -> None:
        lim = {"max_speed_mps": 7.5, "steer_min_rad": -0.4189, "steer_max_rad": 0.4189,
               "max_accel_mps2": 10.0, "decel_mps2": 5.0}  # fmt: skip
        lim.update(limits)
        cfg = ControllerConfig("car0", DT, watchdog_s, Limits(**lim))
        self.backend = SimBackend()
        self.c = VehicleController(cfg, self.backend, np.random.default_rng(0))
        self.now = 100.0
        self.seq = 0
        self.session = 11
        self.mode, self.encoder, self.b = Mode.WAVE, Encoder.MATCHED, (7.5, 5.0)
        self.results: list[TickResult] = []

    def cmd(self, x: tuple[float, float], flags: CommandFlags = ARMED, **kw: object) -> bytes:
        self.seq += 1
        wave = self.mode.uses_waves
        matched = self.encoder is Encoder.MATCHED
        u = wave_from_command(np.array(x), np.array(self.b), matched) if wave else np.array(x)
        fields: dict[str, object] = dict(
            vehicle_id="car0", session=self.session, seq=self.seq, stamp_s=self.now,
            clock_offset_s=0.0, u_o=(float(u[0]), float(u[1])), energy=(1e6, 1e6),
            mode=self.mode, encoder=self.encoder, b=self.b, flags=flags,
        )  # fmt: skip
        fields.update(kw)
        return encode(OperatorCommand(**fields))  # type: ignore[arg-type]

    def run(self, seconds: float, x: tuple[float, float] | None = None,
            flags: CommandFlags = ARMED) -> list[TickResult]:  # fmt: skip
        out = []
        for _ in range(round(seconds / DT)):
            if x is not None:
                self.c.submit_command(self.cmd(x, flags), self.now)
            r = self.c.tick(self.now)
            self.c.finish_tick()
            out.append(r)
            self.now += DT
        self.results += out
        return out


def test_arm_pulse_arms_and_the_car_reaches_b_times_x() -> None:
    bench = Bench()
    bench.run(0.5, (0.5, 0.0), ARMED)
    assert not bench.c.safety.armed, "arm level alone must not arm"
    assert bench.backend.speed[0] == 0.0
    bench.run(0.05, (0.5, 0.0), PULSE)
    assert bench.c.safety.armed
    bench.run(8.0, (0.5, 0.0))
    assert bench.c.measurement.speed_mps == pytest.approx(3.75, abs=0.05)  # y_r = b x_o


def test_watchdog_brakes_at_decel_centres_steering_and_latches() -> None:
    bench = Bench()
    bench.run(0.05, (0.5, 0.3), PULSE)
    bench.run(4.0, (0.5, 0.3))
    v0 = bench.c.applied[0]
    assert v0 > 3.0
    assert bench.c.applied[1] != 0.0
    last_cmd = bench.now - DT
    ticks = bench.run(0.3 - 2 * DT)  # silence, still within watchdog_s
    assert bench.c.safety.armed
    assert ticks[-1].speed_setpoint_mps > v0 - 0.05
    ticks = bench.run(3.0)
    tripped = next(i for i, t in enumerate(ticks) if not t.feedback.armed)
    assert bench.c.safety.watchdog_tripped
    t_trip = bench.now - 3.0 + tripped * DT
    assert t_trip - last_cmd == pytest.approx(0.3, abs=2 * DT)
    sp = np.array([t.speed_setpoint_mps for t in ticks[tripped:]])
    rate = -np.diff(sp) / DT
    assert np.all(rate[sp[1:] > 0] == pytest.approx(5.0))  # decel, exactly
    assert all(t.steering_rad == 0.0 for t in ticks[tripped:])
    assert sp[-1] == 0.0
    # commands come back, with the arm switch on: still latched
    bench.run(1.0, (0.5, 0.0), ARMED)
    assert bench.c.safety.watchdog_tripped
    assert not bench.c.safety.armed
    assert bench.c.applied[0] == 0.0


def test_the_status_reports_a_forward_delay_only_while_commands_arrive() -> None:
    """The fleet table shows the status' forward delay as the link's: once the owner goes quiet
    the acting command only ages, and a growing age is no delay."""
    bench = Bench()
    assert all(r.status is None or r.status.delay_forward_s is None for r in bench.run(0.5))
    with_cmds = [r.status for r in bench.run(1.0, (0.2, 0.0)) if r.status is not None]
    assert with_cmds and all(s.link_ok for s in with_cmds)
    assert all(s.delay_forward_s is not None and s.delay_forward_s < 2 * DT for s in with_cmds)
    quiet = [r.status for r in bench.run(2.0) if r.status is not None]
    assert quiet[-1].delay_forward_s is None and not quiet[-1].link_ok
    # while within watchdog_s it is still the newest command's age, and bounded by it
    assert all(s.delay_forward_s is None or s.delay_forward_s <= 0.3 + DT for s in quiet)


def test_only_a_pulse_sent_after_the_latch_clears_it() -> None:
    bench = Bench()
    bench.run(0.05, (0.0, 0.0), PULSE)
    bench.c.submit_command(bench.cmd((0.0, 0.0), CommandFlags.ARM | CommandFlags.ESTOP), bench.now)
    bench.run(0.01)
    assert bench.c.safety.estop
    old_pulse = bench.cmd((0.0, 0.0), PULSE, stamp_s=bench.now - 1.0)
    bench.c.submit_command(old_pulse, bench.now)
    bench.run(0.01)
    assert bench.c.safety.estop, "a pulse stamped before the latch must not clear it"
    bench.run(0.05, (0.0, 0.0), PULSE)
    assert not bench.c.safety.estop
    assert bench.c.safety.armed


def test_a_law_output_that_is_not_finite_latches_the_estop_and_never_leaves_the_car() -> None:
    """Whatever makes the law compute a NaN (here planted in its servo integral while driving):
    the car latches its e-stop and brakes at decel, its feedback stays finite (a station would
    drop a NaN as malformed and lose sight of the car), the law starts again from rest, and the
    operator's next arm drives a clean law."""
    bench = Bench()
    bench.run(0.05, (0.5, 0.2), PULSE)
    bench.run(2.0, (0.5, 0.2))
    v0 = min(bench.c.applied[0], bench.c.measurement.speed_mps)  # where the brake ramp starts
    assert v0 > 2.0 and bench.c.law_faults == 0
    bench.c.law.integral[0, 0] = math.nan
    ticks = bench.run(1.0, (0.5, 0.2))
    assert bench.c.law_faults == 1 and "nan" in (bench.c.law_fault or "")
    assert bench.c.safety.estop and not bench.c.safety.armed
    for t in ticks:
        fb = t.feedback
        assert all(map(math.isfinite, (*fb.x_r, *fb.u_r, *fb.y_r, *fb.energy))), fb
        assert math.isfinite(t.speed_setpoint_mps) and math.isfinite(t.steering_rad)
    sp = np.array([t.speed_setpoint_mps for t in ticks])
    assert sp[0] == pytest.approx(v0 - 5.0 * DT, abs=1e-9)  # the brake ramp from the first tick
    assert sp[-1] == 0.0 and ticks[-1].steering_rad == 0.0
    assert not any(np.isnan(a).any() for a in bench.c.law)  # (times start at -inf)
    bench.run(0.05, (0.5, 0.2), PULSE)
    bench.run(2.0, (0.5, 0.2))
    assert bench.c.safety.armed and bench.c.applied[0] > 2.0 and bench.c.law_faults == 1


def test_estop_acts_on_arrival_not_after_the_emulated_delay() -> None:
    bench = Bench()
    bench.c.submit_config(LinkConfig("car0", version=1, delay_s=1.0).to_json())
    bench.run(1.2, (0.5, 0.0), PULSE)
    bench.run(3.0, (0.5, 0.0))
    assert bench.c.safety.armed
    bench.c.submit_command(bench.cmd((0.5, 0.0), CommandFlags.ARM | CommandFlags.ESTOP), bench.now)
    t = bench.run(DT)[0]
    assert not t.feedback.armed
    assert t.feedback.estop
    assert t.feedback.forward_delay_s == pytest.approx(1.0, abs=DT)


def test_stale_and_duplicate_commands_are_ignored() -> None:
    bench = Bench()
    c = bench.c
    first = bench.cmd((0.1, 0.0), PULSE)
    newer = bench.cmd((0.2, 0.0), PULSE)
    c.submit_command(newer, bench.now)
    bench.run(DT)
    c.submit_command(first, bench.now)
    c.submit_command(newer, bench.now)
    r = bench.run(DT)[0]
    assert r.feedback.ack_seq == 2
    d = c.drop_counts()
    assert d["stale"] == 1
    assert d["duplicate"] == 1


def test_malformed_foreign_and_wrong_version_are_counted() -> None:
    bench = Bench()
    c = bench.c
    good = bench.cmd((0.1, 0.0), PULSE)
    wrong_version = bytearray(good)
    wrong_version[2] += 1
    for data in (b"", b"garbage", bytes(wrong_version), bench.cmd((0, 0), vehicle_id="car9")):
        c.submit_command(data, bench.now)
    c.submit_config(b"{not json")
    c.submit_command(good, bench.now)
    bench.run(DT)
    d = c.drop_counts()
    assert (d["malformed"], d["version"], d["vehicle"]) == (3, 1, 1)
    assert c.received == 1
    assert c.safety.armed


def test_clock_offset_maps_stamps_to_the_vehicle_clock() -> None:
    bench = Bench()
    bench.c.submit_config(LinkConfig("car0", version=1, delay_s=0.25).to_json())
    for _ in range(100):
        # station clock 1000 s behind the vehicle, and it knows it
        bench.c.submit_command(bench.cmd((0.1, 0.0), stamp_s=bench.now - 1000.0,
                                         clock_offset_s=1000.0), bench.now)  # fmt: skip
        r = bench.run(DT)[0]
    assert r.feedback.forward_delay_s == pytest.approx(0.25, abs=DT / 2 + 1e-9)
    assert r.feedback.ack_stamp_s == pytest.approx(bench.now - DT - 0.25 - 1000.0, abs=DT)


def test_new_session_takes_over_only_after_silence() -> None:
    bench = Bench()
    bench.run(0.05, (0.1, 0.0), PULSE)
    bench.session = 22
    bench.seq = 0
    bench.run(0.05, (0.1, 0.0))
    assert bench.c.drop_counts()["session"] == 10
    assert bench.c.session == 11
    bench.run(0.4)  # old station silent longer than watchdog_s: tripped
    assert bench.c.safety.watchdog_tripped
    r = bench.run(0.05, (0.1, 0.0))[-1]
    assert bench.c.session == 22
    assert r.feedback.session == 22
    assert bench.c.safety.watchdog_tripped, "a new station must not clear the latch"


def _max_step(values: list[float]) -> float:
    return float(np.max(np.abs(np.diff(values))))


@pytest.mark.parametrize(
    ("to_mode", "to_encoder", "to_b"),
    [
        (Mode.RAW, Encoder.MATCHED, (7.5, 5.0)),
        (Mode.WAVE, Encoder.REFLECTING, (7.5, 5.0)),
        (Mode.WAVE, Encoder.MATCHED, (3.0, 1.0)),
    ],
)
def test_mode_and_b_changes_keep_the_actuator_command_continuous(
    to_mode: Mode, to_encoder: Encoder, to_b: tuple[float, float]
) -> None:
    bench = Bench()
    bench.run(0.05, (0.5, 0.6), PULSE)
    before = bench.run(3.0, (0.5, 0.6))
    steady_steer_step = _max_step([t.steering_rad for t in before[-50:]])
    bench.mode, bench.encoder, bench.b = to_mode, to_encoder, to_b
    after = bench.run(1.0, (0.2, -0.3))
    steer = [t.steering_rad for t in before[-5:] + after]
    # steering has no rate limit: only the bumpless transfer keeps it continuous (what is left
    # is the servo's proportional kick on the new command, k_p,s = 0.8; without the transfer
    # the switch jumps by more than 0.1 rad: the next test)
    assert _max_step(steer) < 0.04
    assert _max_step(steer) > steady_steer_step
    assert after[-1].feedback.mode == to_mode


def test_proportional_switch_would_jump_without_bumpless_transfer() -> None:
    """The previous test can fail: without the transfer offset the same switch jumps."""
    bench = Bench()
    bench.run(0.05, (0.5, 0.6), PULSE)
    before = bench.run(3.0, (0.5, 0.6))
    bench.c.servo.transfer = lambda: None  # type: ignore[method-assign]
    bench.mode = Mode.RAW
    after = bench.run(0.2, (0.2, -0.3))
    steer = [t.steering_rad for t in before[-5:] + after]
    assert _max_step(steer) > 0.1


def test_limits_hold_whatever_the_command() -> None:
    bench = Bench(max_speed_mps=2.0, steer_min_rad=-0.1, steer_max_rad=0.2, max_accel_mps2=4.0)
    bench.mode = Mode.RAW
    bench.run(0.05, (1.0, 1.0), PULSE)
    ticks = bench.run(3.0, (1.0, 1.0))
    sp = [t.speed_setpoint_mps for t in ticks]
    assert max(sp) == pytest.approx(2.0)
    assert max(np.diff(sp)) <= 4.0 * DT + 1e-12
    assert max(t.steering_rad for t in ticks) == pytest.approx(0.2)
    ticks = bench.run(1.0, (-1.0, -1.0))
    assert min(t.steering_rad for t in ticks) == pytest.approx(-0.1)


def test_the_rate_limit_is_the_laws_on_early_and_late_ticks() -> None:
    """The agent's speed rate limit is the law's, per tick of the nominal period: a tick that
    comes early (the phase lock, scheduling) applies the setpoint the law computed, and the
    guard's account of it holds. Over the real elapsed time it would clip that setpoint."""
    bench = Bench(max_accel_mps2=4.0)
    bench.mode = Mode.RAW
    bench.run(0.05, (0.0, 0.0), PULSE)
    sp = []
    for k in range(100):
        bench.c.submit_command(bench.cmd((1.0, 0.0)), bench.now)
        sp.append(bench.c.tick(bench.now).speed_setpoint_mps)
        bench.now += DT * (0.8 if k % 2 else 1.2)
    steps = np.diff(sp)
    assert steps == pytest.approx(np.full(len(steps), 4.0 * DT), abs=1e-12)


def test_limits_are_validated() -> None:
    with pytest.raises(ValueError, match="max_speed"):
        Limits(math.nan, -0.1, 0.1, 1.0, 1.0)
    with pytest.raises(ValueError, match="steer_min"):
        Limits(1.0, 0.1, 0.2, 1.0, 1.0)


def test_predictor_follows_the_mode() -> None:
    bench = Bench()
    bench.c.submit_config(LinkConfig("car0", version=1, delay_s=0.2).to_json())
    bench.mode = Mode.WAVE_MJ
    bench.run(0.5, (0.1, 0.0), PULSE)
    assert bench.c.predictor is Predictor.MJ
    bench.c.submit_config(LinkConfig("car0", version=2, delay_s=0.2, predictor="linear").to_json())
    bench.run(0.5, (0.1, 0.0))
    assert bench.c.predictor is Predictor.LINEAR
    bench.mode = Mode.WAVE
    bench.run(0.5, (0.1, 0.0))
    assert bench.c.predictor is None


def test_each_channel_has_its_own_predictor() -> None:
    """The same rest-to-rest movement on both channels: the speed channel's minimum-jerk
    predictor runs ahead of the newest sample received, the steering channel holds it."""
    bench = Bench()
    bench.mode = Mode.WAVE_MJ
    cfg = LinkConfig("car0", version=1, delay_s=0.3, predictor="mj", steering_predictor="zoh")
    bench.c.submit_config(cfg.to_json())
    bench.run(0.5, (0.0, 0.0), PULSE)
    for k in range(round(0.9 / DT)):  # 1 s from 0 to 0.4, watched 0.6 s into it
        g = min(k * DT / 1.0, 1.0)
        x = 0.4 * g * g * g * (10 - 15 * g + 6 * g * g)
        bench.c.submit_command(bench.cmd((x, x)), bench.now)
        bench.c.tick(bench.now)
        bench.c.finish_tick()
        bench.now += DT
    predicted, newest = bench.c._law_out.v_pred[0], bench.c.law.latest_x[0]
    assert predicted[0] > newest[0] + 0.05
    assert predicted[1] == newest[1] and newest[1] > 0.1
    status = bench.c.status(bench.now, 0)
    assert (status.predictor, status.steering_predictor) == (Predictor.MJ, Predictor.ZOH)


def test_feedback_carries_the_vehicle_end_of_the_energy_balance() -> None:
    bench = Bench()
    bench.run(0.05, (0.5, 0.3), PULSE)
    fb = bench.run(3.0, (0.5, 0.3))[-1].feedback
    assert min(fb.dissipation) >= 0.0  # eq. 8's vehicle port only dissipates
    assert fb.dissipation[0] > 0.0
    assert fb.energy_delivered == pytest.approx(fb.energy_received)  # no predictor in "wave"
    assert fb.energy_received[0] > 0.0
    assert fb.v_r[0] == pytest.approx(0.5 * math.sqrt(7.5 / 2))
    x_r = fb.x_r[0]
    assert x_r == pytest.approx(-fb.y_r[0] / 15.0 + fb.v_r[0] / math.sqrt(15.0), abs=0.05)


@pytest.mark.parametrize("lock", [True, False])
def test_the_loop_phase_locks_so_the_forward_delay_is_exact(lock: bool) -> None:
    """Commands stamped 2.1 ms out of phase with the vehicle's ticks, 0.5 s emulated delay: the
    controller asks its loop to shift until each command is acted on at its due time (the
    agent applies the shift; here the bench does); with the lock off it stays 2.1 ms off."""
    bench = Bench()
    bench.c.cfg = replace(bench.c.cfg, phase_lock=lock)
    bench.c.submit_config(LinkConfig("car0", version=1, delay_s=0.5).to_json())
    offset, delays, shifts = 0.0, [], []
    for k in range(800):
        stamp = 100.0 + k * DT - 0.0021
        bench.c.submit_command(bench.cmd((0.1, 0.0), ARMED, stamp_s=stamp), 100.0 + k * DT)
        r = bench.c.tick(100.0 + k * DT + offset)
        bench.c.finish_tick()
        offset += r.phase_shift_s
        shifts.append(r.phase_shift_s)
        if r.feedback.has_ack:
            delays.append(r.feedback.forward_delay_s)
    late = np.array(delays[-200:])
    if lock:
        assert np.abs(late - 0.5).max() < 5e-5
        assert max(abs(s) for s in shifts) <= bench.c.phase.max_step_s
    else:
        assert np.abs(late - 0.5).min() == pytest.approx(0.0021, abs=1e-6)
        assert not any(shifts)


@pytest.mark.parametrize("lock", [True, False])
def test_at_zero_delay_the_loop_locks_to_tick_just_after_commands_arrive(lock: bool) -> None:
    """No emulated delay, commands arriving 2.1 ms after the vehicle's ticks: each waits 2.9 ms
    for the next tick. Locked, the loop moves its ticks to ``arrival_margin_s`` after the
    arrivals, so each command is acted on that soon after it arrives (and never lands while a
    tick runs); unlocked, nothing moves."""
    bench = Bench()
    bench.c.cfg = replace(bench.c.cfg, phase_lock=lock)
    margin = bench.c.cfg.arrival_margin_s
    offset, waits, shifts = 0.0, [], []
    arrivals = [100.0 + k * DT + 0.0021 for k in range(1000)]
    i = 0
    for k in range(999):
        now = 100.0 + (k + 1) * DT + offset
        acted = None
        while i < len(arrivals) and arrivals[i] <= now:
            bench.c.submit_command(
                bench.cmd((0.1, 0.0), ARMED, stamp_s=arrivals[i] - 3e-4), arrivals[i]
            )
            acted = arrivals[i]
            i += 1
        r = bench.c.tick(now)
        bench.c.finish_tick()
        offset += r.phase_shift_s
        shifts.append(r.phase_shift_s)
        if acted is not None:
            waits.append(now - acted)
    late = np.array(waits[-200:])
    if lock:
        assert np.abs(late - margin).max() < 5e-5
        assert max(abs(s) for s in shifts) <= bench.c.phase.max_step_s
    else:
        assert np.abs(late - (DT - 0.0021)).max() < 1e-9
        assert not any(shifts)


def test_the_feedback_is_sent_before_the_backend_runs() -> None:
    bench = Bench()
    order: list[str] = []
    apply = bench.backend.apply

    def logged_apply(speed: float, steer: float, dt: float):  # type: ignore[no-untyped-def]
        order.append("apply")
        return apply(speed, steer, dt)

    bench.backend.apply = logged_apply  # type: ignore[method-assign]
    sent: list[object] = []
    bench.c.submit_command(bench.cmd((0.3, 0.0), PULSE), bench.now)
    r = bench.c.tick(bench.now, lambda fb: (order.append("send"), sent.append(fb)))
    assert order == ["send", "apply"]
    assert sent == [r.feedback]


def test_status_messages_leave_no_memory_behind() -> None:
    """The vehicle builds a status message 10 times a second for as long as it runs: building
    one must not leave a block allocated. (It did: a resized tuple per message went to
    CPython's free list of 5-tuples, 2000 of them, for the first minutes of every run.)"""
    bench = Bench()
    bench.run(0.1, (0.3, 0.0), PULSE)
    gc.collect()  # a full collection also empties CPython's free lists...
    for i in range(200):  # ...which the same work then refills to their working size
        bench.c.status(bench.now, i).to_json()
    before = sys.getallocatedblocks()
    for i in range(2000):
        bench.c.status(bench.now, i).to_json()
    assert sys.getallocatedblocks() - before < 100
