"""Only its station drives the car: the processes refuse an unauthenticated link beyond loopback,
and ``teleop-certs`` pairs them over real zenoh TLS sessions on 127.0.0.1 with mutual
authentication and access control (a peer without a certificate, or with another car's,
gets nothing through)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import zenoh

from teleop_core.modes import Encoder, Mode
from teleop_core.wire import CommandFlags, OperatorCommand, Status, encode
from teleop_runtime.certs import generate, main
from teleop_runtime.linksec import link_refusal
from teleop_runtime.zenoh_io import zenoh_config
from tests.station.live import ROOT, Proc, arm_and_wait, free_port, live_station, wait_until

AGENT = [sys.executable, "-m", "vehicle_agent.cli", "--backend", "sim"]
STATION = [sys.executable, "-m", "station", "--no-viser", "--port", "0"]


def _run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, capture_output=True, text=True, timeout=60, cwd=ROOT)


# refusing ------------------------------------------------------------------------------


def test_a_non_loopback_endpoint_without_tls_exits_2_in_both_processes() -> None:
    agent = _run([*AGENT, "--listen", f"tcp/0.0.0.0:{free_port()}"])
    assert agent.returncode == 2, agent.stderr
    assert "tcp/0.0.0.0" in agent.stderr and "not loopback" in agent.stderr
    assert "--insecure-link" in agent.stderr and "teleop-certs" in agent.stderr
    station = _run([*STATION, "--connect", "tcp/192.0.2.7:7447"])
    assert station.returncode == 2, station.stderr
    assert "tcp/192.0.2.7:7447" in station.stderr and "--insecure-link" in station.stderr


def test_tls_without_client_certificates_is_refused_too(tmp_path: Path) -> None:
    conf = tmp_path / "server-only.json5"
    conf.write_text(
        json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": "/x/ca.pem"}}}})
    )
    r = _run([*AGENT, "--zenoh-config", str(conf), "--listen", "tls/0.0.0.0:7447"])
    assert r.returncode == 2 and "mutual authentication" in r.stderr, r.stderr


def test_link_refusal_reads_the_merged_config(tmp_path: Path) -> None:
    generate(tmp_path, ["car0"])
    loop = zenoh_config("peer", ["tcp/127.0.0.1:7447"], ["tcp/[::1]:7448"])
    assert link_refusal(loop) is None
    assert link_refusal(zenoh_config("peer")) is None  # a loopback listener, no connect
    assert "multicast" in (link_refusal(zenoh_config("peer", multicast_scouting=True)) or "")
    paired = zenoh_config("peer", config_file=tmp_path / "vehicle-car0.json5")
    assert link_refusal(paired) is None  # its own listener: tls/0.0.0.0:7447 with mTLS
    mixed = zenoh_config(
        "peer", ["tls/0.0.0.0:7447", "tcp/0.0.0.0:7448"], config_file=tmp_path / "station.json5"
    )
    assert "tcp/0.0.0.0:7448" in (link_refusal(mixed) or "")


def test_insecure_link_starts_and_says_so() -> None:
    port = free_port()
    agent = Proc([*AGENT, "--listen", f"tcp/0.0.0.0:{port}", "--insecure-link"])
    try:
        wait_until(lambda: "ready" in agent.output or agent.p.poll() is not None, 20, "agent")
        assert agent.p.poll() is None, agent.output
        assert agent.output.count("--insecure-link: the zenoh link is not authenticated") == 1
        statuses: list[Status] = []
        conf = zenoh_config("peer", connect=[f"tcp/127.0.0.1:{port}"])
        with zenoh.open(conf) as s:
            sub = s.declare_subscriber(
                "teleop/car0/status",
                lambda x: statuses.append(Status.from_json(x.payload.to_bytes())),
            )
            wait_until(lambda: statuses, 5, "a status")
            sub.undeclare()  # type: ignore[no-untyped-call]
        assert statuses[-1].insecure_link is True
    finally:
        agent.close()


def test_the_station_with_insecure_link_starts_and_says_so() -> None:
    port = free_port()
    station = Proc(
        [
            sys.executable,
            "-m",
            "station",
            "--no-viser",
            "--port",
            str(port),
            "--listen",
            f"tcp/0.0.0.0:{free_port()}",
            "--insecure-link",
        ]
    )
    try:
        wait_until(
            lambda: "teleop-station: dashboard" in station.output or station.p.poll() is not None,
            30,
            "the station",
        )
        assert station.p.poll() is None, station.output
        assert station.output.count("--insecure-link: the zenoh link is not authenticated") == 1
        state = httpx.get(f"http://127.0.0.1:{port}/api/state", timeout=5).json()
        assert state["insecure_link"] is True
    finally:
        station.close()


# pairing -------------------------------------------------------------------------------


def test_teleop_certs_refuses_to_overwrite_and_bad_ids(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main([str(tmp_path), "--vehicle-id", "car0"]) == 0
    assert (tmp_path / "ca-key.pem").stat().st_mode & 0o077 == 0
    before = (tmp_path / "station-key.pem").read_bytes()
    assert main([str(tmp_path), "--vehicle-id", "car0"]) == 2
    assert "not overwritten" in capsys.readouterr().err
    assert (tmp_path / "station-key.pem").read_bytes() == before
    assert main([str(tmp_path / "b"), "--vehicle-id", "car/0"]) == 2
    assert not (tmp_path / "b" / "ca.pem").exists()


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("pair")
    generate(out, ["car0", "car1"])
    return out


@pytest.fixture(scope="module")
def car0(pair: Path) -> Iterator[str]:
    """The car0 agent on TLS, with its ``teleop-certs`` config; yields its endpoint."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    conf = str(pair / "vehicle-car0.json5")
    camera = ["--camera", "sim", "--camera-fps", "10"]
    agent = Proc([*AGENT, "--zenoh-config", conf, "--listen", endpoint, "--seed", "0", *camera])
    try:
        wait_until(lambda: "ready" in agent.output or agent.p.poll() is not None, 20, "agent")
        assert agent.p.poll() is None, agent.output
        yield endpoint
    finally:
        agent.close()


def _session(endpoint: str, config: Path) -> zenoh.Session:
    return zenoh.open(zenoh_config("peer", connect=[endpoint], config_file=config))


def _statuses(session: zenoh.Session, seconds: float) -> list[Status]:
    out: list[Status] = []
    sub = session.declare_subscriber(
        "teleop/car0/status", lambda x: out.append(Status.from_json(x.payload.to_bytes()))
    )
    time.sleep(seconds)
    sub.undeclare()  # type: ignore[no-untyped-call]
    return out


def _attack(session: zenoh.Session, seconds: float) -> None:
    """Valid car0 commands with an arm pulse and full throttle, at 100 Hz."""
    pub = session.declare_publisher("teleop/car0/command")
    end, seq = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        seq += 1
        cmd = OperatorCommand(
            vehicle_id="car0", session=4242, seq=seq, stamp_s=time.monotonic(),
            clock_offset_s=0.0, u_o=(3.0, 0.0), energy=(1e6, 1e6), mode=Mode.RAW,
            encoder=Encoder.MATCHED, b=(7.5, 5.0),
            flags=CommandFlags.ARM | CommandFlags.ARM_PULSE,
        )  # fmt: skip
        pub.put(encode(cmd))
        time.sleep(0.01)
    pub.undeclare()  # type: ignore[no-untyped-call]


def _observe_attack(car0: str, pair: Path, attacker: zenoh.Session | None) -> list[Status]:
    """The car's status, read with the station's certificate, while ``attacker`` sends."""
    with _session(car0, pair / "station.json5") as observer:
        wait_until(lambda: _statuses(observer, 0.3), 10, "the observer to read status")
        if attacker is not None:
            t = threading.Thread(target=_attack, args=(attacker, 1.5))
            t.start()
            seen = _statuses(observer, 2.0)
            t.join()
        else:
            seen = _statuses(observer, 1.0)
    return seen


def test_a_peer_with_another_cars_certificate_cannot_command_car0(car0: str, pair: Path) -> None:
    with _session(car0, pair / "vehicle-car1.json5") as intruder:
        seen = _observe_attack(car0, pair, intruder)
        assert len(_statuses(intruder, 1.0)) == 0, "car1's certificate must not read car0's status"
        frames: list[bytes] = []
        sub = intruder.declare_subscriber("teleop/car0/video", lambda x: frames.append(b""))
        time.sleep(0.5)
        sub.undeclare()  # type: ignore[no-untyped-call]
        assert not frames, "car1's certificate must not see car0's camera"
    assert seen, "the station's certificate reads the status"
    assert all(s.received == 0 and not s.armed for s in seen), [s.received for s in seen]


def test_a_peer_without_a_certificate_cannot_connect(car0: str, pair: Path, tmp_path: Path) -> None:
    conf = tmp_path / "no-cert.json5"
    tls = {"root_ca_certificate": str(pair / "ca.pem"), "verify_name_on_connect": False}
    conf.write_text(json.dumps({"transport": {"link": {"tls": tls}}}))
    with _session(car0, conf) as stranger:
        assert len(_statuses(stranger, 1.5)) == 0, "no status without a certificate"
        seen = _observe_attack(car0, pair, stranger)
    assert seen and all(s.received == 0 and not s.armed for s in seen)
    # and plain TCP reaches no TLS listener at all
    plain = car0.replace("tls/", "tcp/")
    with zenoh.open(zenoh_config("peer", connect=[plain])) as tcp:
        assert len(_statuses(tcp, 1.0)) == 0


def test_the_paired_station_drives_car0_over_tls(car0: str, pair: Path) -> None:
    with (
        live_station(connect=[car0], zenoh_config_file=pair / "station.json5") as st,
        st.client() as c,
    ):
        wait_until(
            lambda: c.get("/api/health").json()["vehicle"]["connected"], 20, "the paired car"
        )
        stop = threading.Event()

        def pedal() -> None:
            from websockets.sync.client import connect

            with connect(st.url.replace("http", "ws") + "/ws/input") as ws:
                value = 0.0
                while not stop.is_set():
                    ws.send(json.dumps({"throttle": value, "steering": 0.0}))
                    value = 0.4 if st.runtime.controller.armed else 0.0
                    time.sleep(0.02)

        t = threading.Thread(target=pedal, daemon=True)
        t.start()
        try:
            arm_and_wait(c, 10)
            state: dict[str, Any] = wait_until(
                lambda: (s := c.get("/api/state").json())["y_r"][0] > 1.0 and s, 15, "driving"
            )
            assert state["vehicle"]["status"]["received"] > 0
            assert state["insecure_link"] is False
            assert state["video"]["received"] > 0, "the camera's frames pass the paired link"
            # its control message passes the car's access control: the car names the owner by
            # the station's name and the common name of its certificate
            owner = wait_until(
                lambda: (c.get("/api/state").json()["vehicle"]["status"]["control"] or {}).get(
                    "owner"
                ),
                5,
                "the car to name its owner",
            )
            assert owner["identity"] == "station" and owner["station"] == st.runtime.station_name
        finally:
            stop.set()
            t.join(5)
            c.post("/api/estop")
