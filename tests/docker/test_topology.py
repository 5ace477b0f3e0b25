"""The compose topology as local processes: a zenoh router (a zenoh session in router mode, from
docker/zenoh-router.json5 with a loopback endpoint), ``vehicle-agent --backend sim`` and
``teleop-station`` in client mode through it, a live scripted run that completes, the containers'
health checks (docker/healthcheck.py) against them, and a clean SIGTERM exit. Then the same over
the TLS overlay's configs: test certificates from docker/gen-test-certs.sh, TLS and user/password
login, and a wrong password refused. All traffic is on 127.0.0.1."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
TOKEN = "topology-test-token"
EXIT_S = 5.0
WATCHDOG_S = "1.5"
TARGET = 3.75  # the step run: 0.5 of v_max 7.5
FINAL_TOLERANCE = 0.4
"""A 4 s step at zero delay in wave+predictors mode: the car settles in about 3.8 s (the bench)
and ends near 3.8-3.9 m/s (mean of the last second); 0.4 m/s leaves room for a loaded machine."""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def router(config: Path, endpoint: str, **inserts: Any) -> zenoh.Session:
    """A zenoh router in this process, from one of docker/'s router configs."""
    conf = zenoh.Config.from_file(str(config))
    assert json.loads(conf.get_json("mode")) == "router"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    for key, value in inserts.items():
        conf.insert_json5(key.replace("__", "/"), json.dumps(value))
    return zenoh.open(conf)


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("STATION_", "VEHICLE_"))}
    env.update(extra)
    return env


@dataclass
class App:
    name: str
    proc: subprocess.Popen[bytes]
    log: Path

    def tail(self) -> str:
        return f"--- {self.name} ---\n" + self.log.read_text(errors="replace")[-3000:]


class Topology:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.apps: list[App] = []
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"

    def spawn(self, name: str, args: list[str], env: dict[str, str]) -> App:
        log = self.tmp / f"{name}.log"
        with log.open("wb") as out:
            proc = subprocess.Popen(
                [sys.executable, *args], env=env, stdout=out, stderr=subprocess.STDOUT, cwd=ROOT
            )
        app = App(name, proc, log)
        self.apps.append(app)
        return app

    def vehicle(self, connect: str, name: str = "vehicle", **env: str) -> App:
        args = ["-m", "vehicle_agent.cli", "--backend", "sim", "--mode", "client"]
        return self.spawn(name, [*args, "--connect", connect], clean_env(**env))

    def station(
        self, connect: str, name: str = "station", port: int | None = None, **env: str
    ) -> App:
        port = self.port if port is None else port
        args = ["-m", "station", "--mode", "client", "--connect", connect, "--port", str(port)]
        args += ["--viser-port", str(free_port()), "--record-dir", str(self.tmp / name)]
        return self.spawn(name, args, clean_env(STATION_TOKEN=TOKEN, **env))

    def logs(self) -> str:
        return "\n".join(a.tail() for a in self.apps)

    def request(self, method: str, path: str, body: Any = None, url: str | None = None) -> Any:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request((url or self.url) + path, data=data, method=method)
        req.add_header("Authorization", f"Bearer {TOKEN}")
        if data is not None:
            req.add_header("Content-Type", "application/json")
        with urllib.request.urlopen(req, timeout=5) as r:
            return json.load(r)

    def wait_connected(self, timeout_s: float = 60.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout_s
        last: Any = None
        while time.monotonic() < deadline:
            for a in self.apps:
                assert a.proc.poll() is None, f"{a.name} exited {a.proc.returncode}\n{self.logs()}"
            try:
                last = self.request("GET", "/api/health")
                if last["vehicle"]["connected"]:
                    health: dict[str, Any] = last
                    return health
            except OSError:
                pass
            time.sleep(0.2)
        raise AssertionError(f"no vehicle after {timeout_s} s: {last}\n{self.logs()}")

    def healthcheck(self, which: str, **env: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [sys.executable, str(DOCKER / "healthcheck.py"), which],
            env=clean_env(**env),
            capture_output=True,
            text=True,
            timeout=30,
            cwd=self.tmp,
        )

    def terminate_all(self) -> None:
        """SIGTERM everything at once; each must exit 0 within EXIT_S."""
        t0 = time.monotonic()
        for a in self.apps:
            a.proc.send_signal(signal.SIGTERM)
        for a in self.apps:
            left = max(0.1, EXIT_S - (time.monotonic() - t0))
            try:
                rc = a.proc.wait(left)
            except subprocess.TimeoutExpired:
                raise AssertionError(f"{a.name} still running {EXIT_S} s after SIGTERM") from None
            assert rc == 0, f"{a.name} exited {rc}\n{self.logs()}"

    def kill_all(self) -> None:
        for a in self.apps:
            if a.proc.poll() is None:
                a.proc.kill()
                a.proc.wait(5)


@pytest.fixture
def topology(tmp_path: Path) -> Iterator[Topology]:
    t = Topology(tmp_path)
    try:
        yield t
    finally:
        t.kill_all()


def test_router_vehicle_and_station_in_client_mode_complete_a_live_run(
    topology: Topology,
) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = router(DOCKER / "zenoh-router.json5", endpoint)
    try:
        # a loaded test machine stalls the processes for tenths of a second: a longer watchdog
        # than the 0.3 s default keeps it from stopping the run (tests/vehicle_agent tests it)
        topology.vehicle(endpoint, VEHICLE_WATCHDOG_S=WATCHDOG_S)
        topology.station(endpoint)
        health = topology.wait_connected()
        assert health["status"] == "ok" and health["vehicle"]["alive"]

        vh = topology.healthcheck("vehicle", VEHICLE_MODE="client", VEHICLE_CONNECT=endpoint)
        assert vh.returncode == 0, vh.stderr
        sh = topology.healthcheck("station", STATION_PORT=str(topology.port))
        assert sh.returncode == 0, sh.stderr
        absent = topology.healthcheck(
            "vehicle", VEHICLE_MODE="client", VEHICLE_CONNECT=endpoint, VEHICLE_VEHICLE_ID="nocar"
        )
        assert absent.returncode == 1, "no agent for that id: unhealthy"

        topology.request("POST", "/api/arm")
        deadline = time.monotonic() + 10.0
        while not topology.request("GET", "/api/state")["vehicle_flags"]["armed"]:
            assert time.monotonic() < deadline, "the car did not confirm the arm"
            time.sleep(0.1)
        # long enough to settle when a loaded machine makes the loops overrun: the law steps at
        # the nominal period, so overrun ticks slow the response in real time
        run_id = topology.request("POST", "/api/runs", {"scenario": "step", "duration_s": 8})["id"]
        deadline = time.monotonic() + 30.0
        run: dict[str, Any] = {}
        while time.monotonic() < deadline:
            run = topology.request("GET", f"/api/runs/{run_id}")
            if run["status"] != "running":
                break
            time.sleep(0.25)
        assert run["status"] == "done", f"{run}\n{topology.logs()}"
        metrics = run["metrics"]
        assert metrics["target"] == pytest.approx(TARGET)
        final = metrics["vehicle"]["final"]
        status = topology.request("GET", "/api/health")["vehicle"]["status"]
        why = f"vehicle final speed {final}\nrun {run}\nvehicle status {status}\n{topology.logs()}"
        assert abs(final - TARGET) <= FINAL_TOLERANCE, why
        assert abs(metrics["operator"]["final"] - TARGET) <= FINAL_TOLERANCE

        topology.terminate_all()
    finally:
        r.close()  # type: ignore[no-untyped-call]


def test_two_cars_and_two_stations_through_the_router(topology: Topology) -> None:
    """The compose demo's fleet as processes: car0 and car1, station-1 and station-2, all
    clients of one router. Each station drives its car and lists both; a station that switches
    to the other's car observes it (409 on arm) and the owner keeps it."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    r = router(DOCKER / "zenoh-router.json5", endpoint)
    second = f"http://127.0.0.1:{free_port()}"
    try:
        for vid in ("car0", "car1"):
            topology.vehicle(
                endpoint, f"vehicle-{vid}", VEHICLE_VEHICLE_ID=vid, VEHICLE_WATCHDOG_S=WATCHDOG_S
            )
        topology.station(endpoint, STATION_STATION_NAME="station-1", STATION_VEHICLE_ID="car0")
        topology.station(
            endpoint,
            "station-2",
            int(second.rsplit(":", 1)[1]),
            STATION_STATION_NAME="station-2",
            STATION_VEHICLE_ID="car1",
        )
        topology.wait_connected()
        deadline = time.monotonic() + 30.0
        owners: dict[str, Any] = {}
        while time.monotonic() < deadline:
            try:
                owners = {v["id"]: v["owner"] for v in topology.request("GET", "/api/vehicles")}
                second_health = topology.request("GET", "/api/health", url=second)
            except OSError:
                time.sleep(0.2)
                continue
            if (
                owners == {"car0": "station-1", "car1": "station-2"}
                and second_health["vehicle"]["connected"]
            ):
                break
            time.sleep(0.2)
        assert owners == {"car0": "station-1", "car1": "station-2"}, topology.logs()
        topology.request("POST", "/api/vehicle", {"vehicle_id": "car1"})
        # the role follows from the car's feedback at once, the owner's name from its next
        # status (10 Hz): wait for both
        deadline = time.monotonic() + 10.0
        while (ctl := topology.request("GET", "/api/control"))["role"] != "observer" or ctl[
            "owner_name"
        ] != "station-2":
            assert time.monotonic() < deadline, (ctl, topology.logs())
            time.sleep(0.1)
        with pytest.raises(urllib.error.HTTPError) as refused:
            topology.request("POST", "/api/arm")
        assert refused.value.code == 409
        assert "car1 is driven by station-2" in json.load(refused.value)["detail"]
        assert topology.request("GET", "/api/control", url=second)["role"] == "owner"
        topology.terminate_all()
    finally:
        r.close()  # type: ignore[no-untyped-call]


def _certs(tmp: Path) -> Path:
    if shutil.which("openssl") is None:
        pytest.fail("openssl is missing: apt-get install -y openssl")
    out = tmp / "certs"
    subprocess.run(
        ["bash", str(DOCKER / "gen-test-certs.sh"), str(out)], check=True, capture_output=True
    )
    # the apps' configs name /certs/ (the containers' mount): point them at this directory
    for name in ("station.json5", "vehicle.json5"):
        f = out / name
        f.write_text(f.read_text().replace("/certs/", f"{out}/"))
    return out


def test_the_tls_overlay_tls_and_login_through_the_router(topology: Topology) -> None:
    certs = _certs(topology.tmp)
    port = free_port()
    r = router(
        DOCKER / "zenoh-router-tls.json5",
        f"tls/127.0.0.1:{port}",
        transport__link__tls__root_ca_certificate=str(certs / "ca.pem"),
        transport__link__tls__listen_certificate=str(certs / "router.pem"),
        transport__link__tls__listen_private_key=str(certs / "router-key.pem"),
        transport__auth__usrpwd__dictionary_file=str(certs / "credentials.txt"),
    )
    try:
        # the name is checked against the certificate (SAN localhost; in compose: zenoh)
        endpoint = f"tls/localhost:{port}"
        topology.vehicle(endpoint, VEHICLE_ZENOH_CONFIG_FILE=str(certs / "vehicle.json5"))
        topology.station(endpoint, STATION_ZENOH_CONFIG_FILE=str(certs / "station.json5"))
        topology.wait_connected()
        vh = topology.healthcheck(
            "vehicle",
            VEHICLE_MODE="client",
            VEHICLE_CONNECT=endpoint,
            VEHICLE_ZENOH_CONFIG_FILE=str(certs / "vehicle.json5"),
        )
        assert vh.returncode == 0, vh.stderr

        wrong = topology.tmp / "wrong.json5"
        text = (certs / "vehicle.json5").read_text()
        wrong.write_text(text.replace('password: "', 'password: "wrong'))
        plain = topology.tmp / "plain.json5"
        plain.write_text(text.replace('user: "vehicle"', 'user: "nobody"'))
        for bad in (wrong, plain):
            refused = topology.healthcheck(
                "vehicle",
                VEHICLE_MODE="client",
                VEHICLE_CONNECT=endpoint,
                VEHICLE_ZENOH_CONFIG_FILE=str(bad),
            )
            assert refused.returncode == 1, f"{bad.name}: {refused.stderr}"
        no_tls = topology.healthcheck(
            "vehicle", VEHICLE_MODE="client", VEHICLE_CONNECT=f"tcp/127.0.0.1:{port}"
        )
        assert no_tls.returncode == 1, "plain TCP to the TLS router is refused"
        topology.terminate_all()
    finally:
        r.close()  # type: ignore[no-untyped-call]
