"""docker/compose.yaml and its TLS overlay, checked without a Docker engine: valid Compose
(Debian's ``docker-compose config``), commands that are real entry points, environment names that
are real settings, published ports that are the settings' ports, the router image on the zenoh
Python package's minor version, and a Dockerfile that ships the dashboard."""

from __future__ import annotations

import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import pytest
import yaml

from station.settings import StationSettings
from vehicle_agent.settings import VehicleSettings

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
TLS = DOCKER / "compose.tls.yaml"
APPS = ("vehicle", "vehicle-2", "station", "station-2", "station-g29")
SETTINGS: dict[str, type[Any]] = {"STATION_": StationSettings, "VEHICLE_": VehicleSettings}
INSTALL = "apt-get install -y docker-compose (make test installs it when missing)"


def _load(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = yaml.safe_load(path.read_text())
    return data


DEMO_TOKEN = "a-test-token-for-compose"


def _interpolate(value: str) -> str:
    """Compose's ``${NAME:-default}``, with every variable unset, and the required
    ``${STATION_TOKEN:?...}`` as if set to :data:`DEMO_TOKEN`."""
    value = re.sub(r"\$\{STATION_TOKEN:\?[^}]*\}", DEMO_TOKEN, value)
    return re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", value)


@pytest.fixture(scope="module")
def services() -> dict[str, Any]:
    out: dict[str, Any] = _load(COMPOSE)["services"]
    return out


def _scripts() -> dict[str, str]:
    scripts: dict[str, str] = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "scripts"
    ]
    return scripts


def _docker_compose() -> str:
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.fail(f"docker-compose is missing: {INSTALL}")
    return exe


@pytest.mark.parametrize("files", [[COMPOSE], [COMPOSE, TLS]], ids=["base", "tls"])
def test_docker_compose_config_accepts_the_files(files: list[Path], tmp_path: Path) -> None:
    args = [_docker_compose()]
    for f in files:
        args += ["-f", str(f)]
    env = {**os.environ, "STATION_TOKEN": DEMO_TOKEN}
    for extra in ([], ["--profile", "g29"]):
        r = subprocess.run(
            [*args, *extra, "config", "-q"], capture_output=True, text=True, timeout=60, env=env
        )
        assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [*args, "config", "--services"], capture_output=True, text=True, timeout=60, env=env
    )
    assert r.returncode == 0, r.stderr
    assert set(r.stdout.split()) >= {"zenoh", "vehicle", "station"}
    # no default token: without one, compose refuses to start and says what to set
    unset = {k: v for k, v in os.environ.items() if k != "STATION_TOKEN"}
    r = subprocess.run(
        [*args, "config", "-q"], capture_output=True, text=True, timeout=60, env=unset
    )
    assert r.returncode != 0 and "STATION_TOKEN" in r.stderr, r.stderr


def test_the_services_and_their_start_order(services: dict[str, Any]) -> None:
    assert set(services) == {
        "zenoh", "vehicle", "vehicle-2", "station", "station-2", "station-g29"
    }  # fmt: skip
    assert services["station-g29"]["profiles"] == ["g29"]
    for name in APPS:
        s = services[name]
        assert s["restart"] == "unless-stopped"
        assert "healthcheck" in s
        assert s["depends_on"]["zenoh"]["condition"] == "service_healthy"
    for name in ("station", "station-g29"):
        assert services[name]["depends_on"]["vehicle"]["condition"] == "service_healthy"
    assert services["station-2"]["depends_on"]["vehicle-2"]["condition"] == "service_healthy"
    assert services["zenoh"]["restart"] == "unless-stopped"
    assert "healthcheck" in services["zenoh"]


@pytest.mark.parametrize("name", APPS)
def test_each_command_is_an_entry_point(services: dict[str, Any], name: str) -> None:
    command = services[name]["command"]
    assert isinstance(command, list), "exec form, so no shell between init and the app"
    assert command[0] in _scripts(), f"{name}: {command[0]} is not in [project.scripts]"
    if command[0] == "vehicle-agent":
        assert command[1:] == ["--backend", "sim"]


@pytest.mark.parametrize("files", [[COMPOSE], [COMPOSE, TLS]], ids=["base", "tls"])
def test_each_environment_name_is_a_setting_and_the_values_validate(files: list[Path]) -> None:
    merged: dict[str, dict[str, str]] = {}
    for f in files:
        for name, s in _load(f)["services"].items():
            merged.setdefault(name, {}).update(s.get("environment") or {})
    for name in APPS:
        env = {k: _interpolate(str(v)) for k, v in merged[name].items()}
        assert env, name
        for prefix, cls in SETTINGS.items():
            mine = {
                k.removeprefix(prefix).lower(): v for k, v in env.items() if k.startswith(prefix)
            }
            unknown = set(mine) - set(cls.model_fields)
            assert not unknown, f"{name}: {sorted(unknown)} are not fields of {cls.__name__}"
            if mine:
                cls(**mine)  # the values are valid too (a non-loopback host needs the token)
        assert all(k.startswith(tuple(SETTINGS)) for k in env), f"{name}: {sorted(env)}"


def _published(service: dict[str, Any]) -> dict[int, tuple[str, int]]:
    """container port -> (host address, host port)"""
    out = {}
    for p in service.get("ports", []):
        host_ip, host_port, container = _interpolate(p).rsplit(":", 2)
        out[int(container.split("/")[0])] = (host_ip, int(host_port))
    return out


@pytest.mark.parametrize("name", ["station", "station-2", "station-g29"])
def test_the_station_publishes_its_settings_ports_on_loopback(
    services: dict[str, Any], name: str
) -> None:
    env = {k: _interpolate(str(v)) for k, v in services[name]["environment"].items()}
    s = StationSettings(
        **{k.removeprefix("STATION_").lower(): v for k, v in env.items()}  # type: ignore[arg-type]
    )
    assert s.host == "0.0.0.0" and s.token, "reachable through the published port, with a token"
    published = _published(services[name])
    assert set(published) == {s.port, s.viser_port}
    assert all(ip == "127.0.0.1" for ip, _ in published.values())
    test = services[name]["healthcheck"]["test"]
    assert test[-2:] == ["/opt/teleop/healthcheck.py", "station"]


def test_the_router_image_is_pinned_to_the_python_packages_minor_version(
    services: dict[str, Any],
) -> None:
    image, _, tag = services["zenoh"]["image"].partition(":")
    assert image == "eclipse/zenoh"
    py = importlib.metadata.version("eclipse-zenoh")
    assert tag.split(".")[:2] == py.split(".")[:2], f"eclipse/zenoh:{tag} vs eclipse-zenoh {py}"
    assert re.fullmatch(r"\d+\.\d+\.\d+", tag), "an exact release, not latest"
    published = _published(services["zenoh"])
    assert published == {7447: ("127.0.0.1", 7447)}


def test_the_apps_connect_to_the_router_in_client_mode(services: dict[str, Any]) -> None:
    tls = _load(TLS)["services"]
    for name, prefix in (
        ("vehicle", "VEHICLE_"),
        ("vehicle-2", "VEHICLE_"),
        ("station", "STATION_"),
        ("station-2", "STATION_"),
    ):
        assert services[name]["environment"][prefix + "MODE"] == "client"
        assert services[name]["environment"][prefix + "CONNECT"] == "tcp/zenoh:7447"
        assert tls[name]["environment"][prefix + "CONNECT"] == "tls/zenoh:7447"


def test_two_cars_and_two_stations_each_with_its_own_car_and_ports(
    services: dict[str, Any],
) -> None:
    cars = {services[n]["environment"]["VEHICLE_VEHICLE_ID"] for n in ("vehicle", "vehicle-2")}
    assert {_interpolate(c) for c in cars} == {"car0", "car1"}
    driven = {
        _interpolate(services[n]["environment"]["STATION_VEHICLE_ID"])
        for n in ("station", "station-2")
    }
    assert driven == {"car0", "car1"}
    names = {services[n]["environment"]["STATION_STATION_NAME"] for n in ("station", "station-2")}
    assert len(names) == 2
    hosts = [set(_published(services[n]).values()) for n in ("station", "station-2")]
    assert not hosts[0] & hosts[1], "each station on its own host ports"


def test_the_g29_profile_gives_the_station_the_input_devices(services: dict[str, Any]) -> None:
    s = services["station-g29"]
    assert s["environment"]["STATION_INPUT"] == "g29"
    assert "/dev/input:/dev/input" in s["volumes"]
    assert "c 13:* rmw" in s["device_cgroup_rules"]
    assert s["group_add"]


def test_the_config_files_the_services_mount_exist(services: dict[str, Any]) -> None:
    for f in (COMPOSE, TLS):
        for s in _load(f)["services"].values():
            for v in s.get("volumes", []):
                src = v.split(":")[0]
                if src.startswith("./") and not src.startswith("./certs"):
                    assert (DOCKER / src).exists(), f"{f.name}: {src}"
    assert (DOCKER / "gen-test-certs.sh").stat().st_mode & 0o111


def test_the_dockerfile_ships_both_entry_points_the_dashboard_and_a_non_root_user() -> None:
    text = (DOCKER / "Dockerfile").read_text()
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
    copies = [ln.split()[1:] for ln in lines if ln.startswith("COPY") and "--from" not in ln]
    sources = {c[0].rstrip("/") for c in copies}
    for path in ("pyproject.toml", "teleop_core", "teleop_runtime", "station", "vehicle_agent"):
        assert path in sources, path
        assert (ROOT / path).exists()
    web = next(c for c in copies if c[0].rstrip("/") == "web")
    assert f"STATION_WEB_DIR={web[1].rstrip('/')}" in text
    assert "docker/healthcheck.py" in sources
    user = [ln for ln in lines if ln.startswith("USER ")]
    assert user and user[-1].split()[1] not in ("root", "0")
    # dependencies are installed from pyproject.toml alone, before the sources arrive (cache)
    first_source = next(i for i, ln in enumerate(lines) if ln.startswith("COPY teleop_core"))
    deps = next(i for i, ln in enumerate(lines) if "pip install -r" in ln)
    assert deps < first_source


def _image_requirements(extras: str) -> list[str]:
    """What the Dockerfile's dependency layer installs for ``EXTRAS=extras``: its own snippet,
    run on this repository's pyproject.toml."""
    text = (DOCKER / "Dockerfile").read_text()
    match = re.search(r'RUN python -c "(.*?)" > /tmp/requirements.txt', text, re.S)
    assert match is not None, "the Dockerfile's dependency snippet moved"
    code = match.group(1).replace("\\\n", "")
    out = subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env={"EXTRAS": extras},
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return [
        ln.split(";")[0].split(">")[0].split("<")[0].split("=")[0].strip()
        for ln in out.stdout.splitlines()
    ]


def test_the_car_image_installs_the_vehicle_extra_only(services: dict[str, Any]) -> None:
    build = services["vehicle"]["build"]
    assert build["args"]["EXTRAS"] == "vehicle"
    assert services["vehicle"]["image"] != services["station"]["image"]
    car = _image_requirements("vehicle")
    assert {"numpy", "pydantic", "eclipse-zenoh", "pyserial", "rosbags"} <= set(car)
    assert not {"fastapi", "viser", "matplotlib", "uvicorn", "foxglove-sdk"} & set(car)
    full = _image_requirements("station,vehicle,bench")
    assert {"fastapi", "viser", "matplotlib", "foxglove-sdk", "pyserial"} <= set(full)
    assert not any(name.startswith("teleop-wave") for name in full)


def test_the_image_constraints_pin_every_requirement_within_its_range() -> None:
    """docker/constraints.txt (``make lock``) pins a version of every requirement of the core
    and the image extras, and each pin is one pyproject.toml allows."""
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins: dict[str, list[str]] = {}
    for line in (DOCKER / "constraints.txt").read_text().splitlines():
        spec = line.split(";")[0].strip()
        if spec and not spec.startswith("#"):
            name, _, pinned = spec.partition("==")
            pins.setdefault(canonicalize_name(name), []).append(pinned)
    wanted = list(project["dependencies"])
    for extra in ("station", "vehicle", "bench"):
        wanted += project["optional-dependencies"][extra]
    for text in wanted:
        req = Requirement(text)
        if canonicalize_name(req.name) == canonicalize_name(project["name"]):
            continue
        versions = pins.get(canonicalize_name(req.name))
        assert versions, f"{req.name} is not pinned in docker/constraints.txt: run make lock"
        for v in versions:
            assert req.specifier.contains(v, prereleases=True), (
                f"{req.name}=={v} is outside {req.specifier}: run make lock"
            )
