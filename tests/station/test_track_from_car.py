"""The car's track reaches the station from the car (its ``track`` queryable), so the live views
and a live course run work on any track file, not only those the station ships; a malformed
answer is dropped and counted. Real processes and sessions over zenoh on loopback."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from teleop_core.keys import vehicle_keys
from teleop_core.track import SHIPPED, generate_circuit, read_track_csv, write_track_csv
from teleop_runtime.zenoh_io import zenoh_config
from tests.station.live import arm_and_wait, free_port, live_station, vehicle_process, wait_until


@pytest.fixture(scope="module")
def own_track(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A circuit the station does not ship, written exactly."""
    path = tmp_path_factory.mktemp("track") / "backyard.csv"
    write_track_csv(generate_circuit(seed=3), path)
    assert "backyard" not in SHIPPED
    return path


def test_the_station_draws_and_drives_the_cars_own_track(own_track: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # a watchdog longer than the default 0.3 s: on a loaded machine the station's loop can
    # stall that long, and the run would then (rightly) fail on the car's latch; the watchdog
    # has tests of its own
    car = vehicle_process(endpoint, "--seed", "0", "--track", str(own_track), "--watchdog-s", "2.0")
    try:
        wait_until(lambda: "ready" in car.output or car.p.poll() is not None, 20, "the agent")
        assert car.p.poll() is None, car.output
        with live_station(connect=[endpoint]) as st, st.client() as c:
            world = wait_until(
                lambda: (w := c.get("/api/world").json())["track_source"] == "car" and w,
                10,
                "the car's track at the station",
            )
            assert world["track"] == "backyard" and world["track_known"] is True
            assert world["track_errors"] == 0
            want = read_track_csv(own_track)
            geometry = c.get("/api/world/track").json()
            assert geometry["length_m"] == pytest.approx(want.length, rel=1e-12)
            assert np.allclose(geometry["centre"][0], want.xy[0], atol=1e-3)
            # the station's course driver drives it through the real link
            arm_and_wait(c)
            r = c.post("/api/runs", json={"scenario": "course", "duration_s": 3})
            assert r.status_code == 202, r.text
            run_id = r.json()["id"]
            wait_until(
                lambda: c.get(f"/api/runs/{run_id}").json()["status"] != "running",
                20,
                "the course run to end",
            )
            run = c.get(f"/api/runs/{run_id}").json()
            state = c.get("/api/state").json()
            assert run["status"] == "done", (run.get("error"), state["loop"], car.output[-2000:])
            course = run["metrics"]["course"]
            # the state says why a car did not move (a tripped watchdog, a refusal)
            why = (course, c.get("/api/state").json(), car.output[-2000:])
            assert course["progress_m"] > 2.0 and course["off_track_s"] == 0.0, why
            assert course["lap_length_m"] == pytest.approx(want.length, rel=1e-12)
    finally:
        car.close()


def _status(track: str) -> bytes:
    return json.dumps(
        {
            "schema": 1, "vehicle_id": "car0", "stamp_s": 1.0, "speed": 0.0, "yaw_rate": 0.0,
            "steering": 0.0, "armed": False, "estop": False, "watchdog_tripped": False,
            "link_ok": False, "delay_forward_s": None, "mode": "wave", "encoder": "matched",
            "predictor": "mj", "energy_guard": True, "b": {"speed": 7.5, "steering": 5.0},
            "seq": 0, "backend": "sim", "config_version": 0, "received": 0, "dropped": {},
            "overruns": 0, "pose": [0.0, 0.0, 0.0], "track": track, "progress_m": 0.0,
            "off_track": False,
        }
    ).encode()  # fmt: skip


@pytest.fixture
def fake_car() -> Iterator[tuple[str, zenoh.Session, list[bytes]]]:
    """A zenoh peer that says it is car0 on a track and answers the track query with
    ``answers[0]`` (set by the test)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(listen=[endpoint]))
    k = vehicle_keys("car0")
    answers: list[bytes] = [b""]

    def on_query(query: zenoh.Query) -> None:
        query.reply(k.track, answers[0])

    q = session.declare_queryable(k.track, on_query)
    try:
        yield endpoint, session, answers
    finally:
        q.undeclare()
        session.close()


@pytest.mark.parametrize(
    "answer",
    [
        b"not json",
        json.dumps({"schema": 1, "vehicle_id": "car0", "name": "bent", "csv": "# x_m\n1, 2\n"}),
        json.dumps({"schema": 1, "vehicle_id": "car9", "name": "bent", "csv": ""}),
    ],
)
def test_a_malformed_track_is_dropped_and_counted(
    fake_car: tuple[str, zenoh.Session, list[bytes]], answer: Any
) -> None:
    endpoint, session, answers = fake_car
    answers[0] = answer.encode() if isinstance(answer, str) else answer
    stop = threading.Event()
    status = session.declare_publisher(vehicle_keys("car0").status)

    def talk() -> None:
        while not stop.wait(0.1):
            status.put(_status("bent"))

    t = threading.Thread(target=talk, daemon=True)
    t.start()
    try:
        with live_station(connect=[endpoint]) as st, st.client() as c:
            world = wait_until(
                lambda: (w := c.get("/api/world").json())["track_errors"] == 1 and w,
                10,
                "the malformed track to be counted",
            )
            assert world["track"] == "bent" and world["track_known"] is False
            assert world["track_source"] is None
            assert c.get("/api/world/track").status_code == 404
            r = c.post("/api/runs", json={"scenario": "course", "duration_s": 3})
            assert r.status_code == 409
    finally:
        stop.set()
        t.join(2)
        status.undeclare()
