"""The car's install: ``pip install '.[vehicle]'`` into a fresh venv (packages from the index,
through pip's cache when it has them; about 20 s) has none of the station's or the bench's
libraries, and its ``vehicle-agent --backend sim`` runs: its liveliness token is seen over zenoh
on 127.0.0.1 and SIGTERM stops it cleanly."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from teleop_core.keys import vehicle_keys
from teleop_runtime.zenoh_io import zenoh_config

ROOT = Path(__file__).resolve().parents[2]
STATION_ONLY = ("fastapi", "uvicorn", "viser", "matplotlib", "foxglove-sdk", "mcap", "tqdm")


def _pip(venv: Path) -> list[str]:
    """This interpreter's pip acting on ``venv`` (``--python``): the venv is made without pip of
    its own, which saves installing one into it; what gets resolved and installed is the same."""
    return [
        sys.executable, "-m", "pip", "--disable-pip-version-check",
        "--python", str(venv / "bin" / "python"),
    ]  # fmt: skip


@pytest.fixture(scope="module")
def car_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    venv = tmp_path_factory.mktemp("car") / "venv"
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120
    )
    # no byte-compiling of every installed module (a third of the install's time): the agent
    # compiles what it imports when it starts
    out = subprocess.run(
        [*_pip(venv), "install", "--quiet", "--no-compile", f"{ROOT}[vehicle]"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return venv


def test_the_car_extra_has_none_of_the_station_libraries(car_venv: Path) -> None:
    out = subprocess.run(
        [*_pip(car_venv), "list", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    names = {p["name"].lower() for p in json.loads(out.stdout)}
    assert {"eclipse-zenoh", "numpy", "pydantic", "pyserial", "rosbags"} <= names
    assert not names & set(STATION_ONLY), names & set(STATION_ONLY)


def test_the_car_install_runs_the_sim_agent(car_venv: Path) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    agent = subprocess.Popen(
        [str(car_venv / "bin" / "vehicle-agent"), "--backend", "sim", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=car_venv,  # not the repository: only the installed package is importable
    )
    try:
        session = zenoh.open(zenoh_config("peer", connect=[endpoint]))
        try:
            # the first start of a fresh install compiles the core's numba code (no cache yet):
            # up to about a minute on a loaded 2-core machine
            deadline = time.monotonic() + 120
            seen = False
            while not seen and time.monotonic() < deadline and agent.poll() is None:
                replies = session.liveliness().get(vehicle_keys("car0").alive, timeout=0.5)
                seen = any(r.ok is not None for r in replies)
                time.sleep(0.1)
        finally:
            session.close()  # type: ignore[no-untyped-call]
        assert seen, "the car install's agent never showed its liveliness token"
        agent.send_signal(signal.SIGTERM)
        output, _ = agent.communicate(timeout=10)
        assert agent.returncode == 0, output
        assert "clean exit" in output
    finally:
        if agent.poll() is None:
            agent.kill()
            agent.communicate(timeout=5)
