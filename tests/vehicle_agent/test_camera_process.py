"""The camera's own process (vehicle_agent.camera_process): the shared records are only ever
read whole, the process runs under SCHED_IDLE and lives and dies with the agent, and a camera
that fails shows in the car's status while driving goes on."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import psutil
import pytest
import zenoh
from agent_helpers import Process, agent_args

from teleop_core.keys import vehicle_keys
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.wire import Status, WireError
from teleop_runtime.zenoh_io import zenoh_config
from vehicle_agent.camera_process import POSE_FMT, SharedBlock, SharedRecord

WRITER = """
import os, sys, time
from vehicle_agent.camera_process import SharedBlock
block = SharedBlock.attach(int(sys.argv[1]))
end = time.monotonic() + float(sys.argv[2])
k = 0.0
while time.monotonic() < end:
    k += 1.0
    block.pose.write(k, k, k, k)
print(int(k))
"""


def test_a_torn_record_is_not_read() -> None:
    buf = bytearray(128)
    rec = SharedRecord(buf, 0, POSE_FMT)
    assert rec.read() is None  # nothing written yet
    rec.write(1.0, 2.0, 3.0, 4.0)
    first = bytes(buf[: rec.size])
    rec.write(5.0, 6.0, 7.0, 8.0)
    assert rec.read() == (2, (5.0, 6.0, 7.0, 8.0))
    second = bytes(buf[: rec.size])
    half = rec.size // 2
    buf[: rec.size] = second[:half] + first[half:]  # a read while the other side wrote
    assert rec.read(tries=3) is None


def test_the_shared_pose_is_read_whole_while_another_process_writes() -> None:
    block = SharedBlock.create()
    try:
        writer = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(block.fd), "1.5"],
            pass_fds=(block.fd,),
            stdout=subprocess.PIPE,
            text=True,
        )
        reads, last_seq = 0, 0
        while writer.poll() is None:
            got = block.pose.read()
            if got is None:
                continue
            seq, values = got
            assert len(set(values)) == 1 and values[0] == seq, f"a mixed record {got}"
            assert seq >= last_seq
            last_seq = seq
            reads += 1
        written = int(writer.communicate(timeout=5)[0])
        assert written > 1000 and reads > 1000 and last_seq == written
    finally:
        block.close()


def test_status_carries_the_camera_state() -> None:
    status = Status(
        vehicle_id="car0",
        stamp_s=0.0,
        speed=0.0,
        yaw_rate=0.0,
        steering=0.0,
        armed=False,
        estop=False,
        watchdog_tripped=False,
        link_ok=False,
        delay_forward_s=None,
        mode=Mode.WAVE,
        encoder=Encoder.MATCHED,
        predictor=Predictor.MJ,
        energy_guard=True,
        b=(1.0, 1.0),
        seq=0,
        backend="sim",
        camera="failed",
    )
    assert Status.from_json(status.to_json()).camera == "failed"
    assert Status.from_json(replace(status, camera=None).to_json()).camera is None
    bad = status.to_json().replace(b'"camera": "failed"', b'"camera": "on fire"')
    with pytest.raises(WireError, match="camera"):
        Status.from_json(bad)


def _camera_child(agent: psutil.Process, timeout_s: float = 30.0) -> psutil.Process:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for child in agent.children():
            if "vehicle_agent.camera_process" in " ".join(child.cmdline()):
                return child
        time.sleep(0.1)
    raise AssertionError("no camera process under the agent")


def _gone(p: psutil.Process, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if p.status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)
    return False


def test_the_camera_process_starts_and_stops_with_the_agent(endpoint: str) -> None:
    agent = Process(agent_args(endpoint, "--camera", "sim"))
    try:
        child = _camera_child(psutil.Process(agent.proc.pid))
        with zenoh.open(zenoh_config("peer", [], [endpoint])) as session:
            Statuses(session).wait_for("running")  # up, with the camera open
        assert os.sched_getscheduler(child.pid) == os.SCHED_IDLE
        agent.proc.send_signal(signal.SIGTERM)
        assert agent.proc.wait(15) == 0
        assert _gone(child, 5), "the camera process outlived the agent"
    finally:
        agent.stop()
    agent = Process(agent_args(endpoint, "--camera", "sim", "--camera-priority", "normal"))
    try:
        child = _camera_child(psutil.Process(agent.proc.pid))
        with zenoh.open(zenoh_config("peer", [], [endpoint])) as session:
            Statuses(session).wait_for("running")  # the camera is open: its policy is set
        assert os.sched_getscheduler(child.pid) == os.SCHED_OTHER
        agent.proc.send_signal(signal.SIGKILL)  # no clean-up at all: the kernel tells the child
        assert _gone(child, 10), "the camera process outlived a killed agent"
    finally:
        agent.stop()


class Statuses:
    """The car's statuses as they arrive."""

    def __init__(self, session: zenoh.Session) -> None:
        self.seen: list[Status] = []
        self.sub = session.declare_subscriber(
            vehicle_keys("car0").status,
            lambda s: self.seen.append(Status.from_json(s.payload.to_bytes())),
        )

    def wait_for(self, camera: str, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.seen and self.seen[-1].camera == camera:
                return
            time.sleep(0.05)
        raise AssertionError(f"no status with camera {camera}: {self.seen[-1:]}")


def test_a_failed_camera_shows_in_the_status_and_driving_goes_on(endpoint: str) -> None:
    agent = Process(agent_args(endpoint, "--camera", "sim"))
    try:
        child = _camera_child(psutil.Process(agent.proc.pid))
        with zenoh.open(zenoh_config("peer", [], [endpoint])) as session:
            statuses = Statuses(session)
            statuses.wait_for("running")
            child.send_signal(signal.SIGKILL)
            statuses.wait_for("failed", 10.0)
            n = len(statuses.seen)
            time.sleep(0.5)
            assert len(statuses.seen) > n and agent.proc.poll() is None  # the car goes on
    finally:
        agent.stop()
