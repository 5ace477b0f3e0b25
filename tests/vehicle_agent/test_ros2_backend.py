"""The ROS 2 backend against an independent rmw_zenoh implementation: ``zenoh-ros2-sdk`` plays the
car's ROS 2 stack (``ros2_car.py``, its own process) behind a zenoh router on 127.0.0.1; a test
station drives a speed step through the agent, and the car's response agrees with the simulator
backend's."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from agent_helpers import free_endpoint
from station_peer import StationPeer
from zenoh_ros2_sdk.attachment import Attachment

from teleop_core.wire import Status
from vehicle_agent.agent import VehicleAgent
from vehicle_agent.backends import SimBackend, make_backend
from vehicle_agent.backends.ros2 import (
    Ros2Backend,
    Ros2Config,
    decode_attachment,
    encode_attachment,
    typestore,
)
from vehicle_agent.settings import VehicleSettings

HERE = Path(__file__).resolve().parent


@pytest.fixture
def router() -> Iterator[tuple[str, int]]:
    """A zenoh router on a free loopback port, as ``rmw_zenohd`` is on a car."""
    endpoint = free_endpoint()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    yield endpoint, int(endpoint.rsplit(":", 1)[1])
    session.close()  # type: ignore[no-untyped-call]


class RosCar:
    """``ros2_car.py`` as a subprocess, spoken to over its stdin and stdout."""

    def __init__(self, port: int, *extra: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, str(HERE / "ros2_car.py"), "--router-port", str(port), *extra],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            # git may not reach anything: every definition must come from tests' ros2_msgs/
            env={**os.environ, "GIT_ALLOW_PROTOCOL": "file", "GIT_TERMINAL_PROMPT": "0"},
        )
        line = self._line(20.0)
        assert line == "ready", f"ros2_car.py said {line!r}; stderr: {self._stderr()}"

    def _stderr(self) -> str:
        if self.proc.poll() is None:
            return "(still running)"
        assert self.proc.stderr is not None
        return self.proc.stderr.read()

    def _line(self, timeout_s: float) -> str:
        assert self.proc.stdout is not None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                return ""
            line = self.proc.stdout.readline()
            if line:
                return line.strip()
        return ""

    def ask(self, command: str) -> dict[str, Any]:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        reply = self._line(10.0)
        assert reply, f"no reply to {command!r}; stderr: {self._stderr()}"
        result: dict[str, Any] = json.loads(reply)
        return result

    def close(self) -> None:
        if self.proc.poll() is None:
            assert self.proc.stdin is not None
            self.proc.stdin.write("quit\n")
            self.proc.stdin.flush()
            try:
                self.proc.wait(5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        _, self.stderr = self.proc.communicate(timeout=5)


@pytest.fixture
def ros_car(router: tuple[str, int]) -> Iterator[Callable[..., RosCar]]:
    cars: list[RosCar] = []

    def start(*extra: str) -> RosCar:
        cars.append(RosCar(router[1], *extra))
        return cars[-1]

    yield start
    for c in cars:
        c.close()


def _speed(peer: StationPeer) -> float:
    fb = peer.latest_feedback()
    return fb.y_r[0] if fb is not None else 0.0


def _step_response(agent_settings: VehicleSettings, backend: Any) -> list[tuple[float, float]]:
    """Arm, command half speed for 3 s; the speed the station sees, against time since arming."""
    agent = VehicleAgent(agent_settings, backend)
    agent.start()
    peer = StationPeer(agent_settings.listen[0])
    try:
        peer.start()
        peer.wait_for(peer.latest_feedback, 5.0, "the first feedback")
        peer.set(x_o=(0.5, 0.0))
        t0 = time.monotonic()
        peer.arm()
        time.sleep(3.0)
        return [(t - t0, fb.y_r[0]) for t, fb in peer.feedback_since(t0)]
    finally:
        peer.close()
        agent.close()


def _at(trace: list[tuple[float, float]], t: float) -> float:
    return next(v for tt, v in trace if tt >= t)


@pytest.mark.parametrize("distro", ["jazzy", "humble"])
def test_a_speed_step_through_the_ros2_car_agrees_with_the_simulator(
    router: tuple[str, int], ros_car: Callable[..., RosCar], distro: str
) -> None:
    car = ros_car("--distro", distro, "--tau", "0.5", "--rate", "200")
    ros = VehicleSettings(
        listen=[free_endpoint()],
        seed=0,
        backend="ros2",
        ros_router=router[0],
        ros_distro=distro,  # type: ignore[arg-type]
    )
    backend = make_backend(ros)
    assert isinstance(backend, Ros2Backend)
    ros_trace = _step_response(ros, backend)
    state = car.ask("state")
    assert state["drive_count"] > 100, state
    assert state["command"] == [0.0, 0.0]  # close() sent the stop: zero speed, zero steering

    sim = VehicleSettings(listen=[free_endpoint()], seed=0)
    sim_trace = _step_response(sim, SimBackend(sim.vehicle_params()))

    final_sim = _at(sim_trace, 2.9)
    assert final_sim > 2.0
    for t in (0.5, 1.0, 1.5, 2.0, 2.9):
        v_ros, v_sim = _at(ros_trace, t), _at(sim_trace, t)
        # the ROS loop adds the odometry period and a zenoh hop to the measurement
        assert abs(v_ros - v_sim) < 0.1 * final_sim, (t, v_ros, v_sim)


def test_the_car_graph_sees_the_agents_topics_with_rmw_zenoh_names(
    router: tuple[str, int], ros_car: Callable[..., RosCar]
) -> None:
    car = ros_car()
    backend = Ros2Backend(Ros2Config(router=router[0], drive_topic="/drive"))
    try:
        deadline = time.monotonic() + 5.0
        while True:
            graph = car.ask("topics")
            pubs = graph["drive_publishers"]
            if any(p["node"].endswith("teleop_vehicle_agent") for p in pubs):
                break
            assert time.monotonic() < deadline, graph
            time.sleep(0.2)
        topics = graph["topics"]
        assert topics["/drive"] == ["ackermann_msgs/msg/AckermannDriveStamped"]
        assert topics["/odom"] == ["nav_msgs/msg/Odometry"]
        ours = next(p for p in pubs if p["node"].endswith("teleop_vehicle_agent"))
        assert ours["type_hash"] == backend.drive_hash
        assert ours["type_hash"].startswith("RIHS01_")
    finally:
        backend.close()


def test_attachment_reads_back_with_the_sdks_decoder() -> None:
    gid = bytes(range(16))
    data = encode_attachment(41, 1_700_000_000_123_456_789, gid)
    theirs = Attachment.from_bytes(data)
    assert (theirs.sequence_id, theirs.timestamp_ns, theirs.gid) == (
        41,
        1_700_000_000_123_456_789,
        gid,
    )
    assert decode_attachment(data) == (41, 1_700_000_000_123_456_789, gid)


def test_known_type_hashes() -> None:
    store = typestore()
    # published by ROS 2 Jazzy (ros2 interface show --... / rmw_zenoh tokens)
    assert store.hash_rihs01("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )


def test_stale_odometry_is_reported_in_the_status(
    router: tuple[str, int], ros_car: Callable[..., RosCar]
) -> None:
    car = ros_car("--rate", "50")
    settings = VehicleSettings(
        listen=[free_endpoint()], seed=0, backend="ros2", ros_router=router[0]
    )
    agent = VehicleAgent(settings, make_backend(settings))
    agent.start()
    peer = StationPeer(settings.listen[0])
    try:
        peer.start()

        def health() -> dict[str, Any] | None:
            st: Status | None = peer.latest_status()
            return st.backend_health if st is not None and st.backend_health else None

        peer.wait_for(lambda: (h := health()) and not h["odom_stale"] and h, 5.0, "fresh odometry")
        car.ask("pause")
        h = peer.wait_for(lambda: (h := health()) and h["odom_stale"] and h, 3.0, "stale odometry")
        assert h["odom_age_s"] > settings.ros_odom_timeout_s
        car.ask("resume")
        peer.wait_for(lambda: (h := health()) and not h["odom_stale"] and h, 3.0, "fresh again")
    finally:
        peer.close()
        agent.close()


def test_malformed_odometry_is_dropped_and_counted(router: tuple[str, int]) -> None:
    backend = Ros2Backend(Ros2Config(router=router[0]))
    session = zenoh.open(_peer_config(router[0]))
    try:
        time.sleep(0.5)  # the router propagates the subscription
        key = "0/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_x"
        for payload in (b"", b"\x00\x01\x00\x00garbage", bytes(400)):
            session.put(key, payload)
        deadline = time.monotonic() + 3.0
        while backend.odom_malformed + backend.odom_received < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert backend.odom_received + backend.odom_malformed == 3
        assert backend.odom_malformed >= 2
        m = backend.apply(0.0, 0.0, 0.005)  # still works
        assert m.steering_rad == 0.0
    finally:
        session.close()  # type: ignore[no-untyped-call]
        backend.close()


def _peer_config(connect: str) -> zenoh.Config:
    from teleop_runtime.zenoh_io import zenoh_config

    return zenoh_config("peer", listen=["tcp/127.0.0.1:0"], connect=[connect])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"router": "nonsense"}, "router"),
        ({"domain_id": 233}, "domain_id"),
        ({"drive_topic": "drive"}, "drive_topic"),
        ({"odom_topic": "/odom/"}, "odom_topic"),
        ({"odom_timeout_s": 0.0}, "odom_timeout_s"),
    ],
)
def test_bad_config_is_refused_naming_the_field(kwargs: dict[str, Any], name: str) -> None:
    with pytest.raises(ValueError, match=f"^{name}: "):
        Ros2Config(**kwargs)


def test_the_vehicle_agent_process_reaches_the_ros2_car_on_its_domain_and_topic(
    router: tuple[str, int], ros_car: Callable[..., RosCar]
) -> None:
    car = ros_car("--drive-topic", "/teleop", "--domain-id", "7")
    agent = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vehicle_agent.cli",
            "--backend",
            "ros2",
            "--listen",
            free_endpoint(),
            "--ros-router",
            router[0],
            "--ros-domain-id",
            "7",
            "--ros-drive-topic",
            "/teleop",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 15
        while car.ask("state")["drive_count"] < 50:
            assert agent.poll() is None, agent.communicate()[0]
            assert time.monotonic() < deadline, "the agent's drive commands never reached the car"
            time.sleep(0.1)
        agent.send_signal(signal.SIGTERM)
        output, _ = agent.communicate(timeout=10)
        assert agent.returncode == 0, output
        assert "stop command sent to the ros2 backend" in output
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.communicate(timeout=5)


def test_a_backend_started_before_the_router_connects_when_it_comes_up() -> None:
    """The car's boot order is not guaranteed: the agent may be up before rmw_zenohd."""
    endpoint = free_endpoint()
    backend = Ros2Backend(Ros2Config(router=endpoint))
    try:
        time.sleep(1.0)
        assert backend.odom_stale()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"router"')
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(conf):
            car = RosCar(int(endpoint.rsplit(":", 1)[1]))
            try:
                deadline = time.monotonic() + 15
                while backend.odom_stale():
                    assert time.monotonic() < deadline, backend.health()
                    backend.apply(0.0, 0.0, 0.005)
                    time.sleep(0.05)
            finally:
                car.close()
    finally:
        backend.close()
