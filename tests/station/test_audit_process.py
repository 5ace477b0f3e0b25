"""The audit trail of a scripted session, end to end: both processes with ``--log-format json``
(every line a JSON object), one audit line per safety action with its source and client, the
same records in ``GET /api/events`` and in the session recording."""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

import httpx
from mcap.reader import make_reader

from tests.station.live import Proc, free_port, vehicle_process, wait_until


def _json_lines(proc: Proc) -> list[dict[str, Any]]:
    out = []
    for line in proc.lines:
        if line.startswith("teleop-station: dashboard"):
            continue  # the one line printed for the user on stdout
        out.append(json.loads(line))  # every log line is JSON
    return out


def test_every_safety_action_of_a_session_is_audited(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_process(endpoint, "--seed", "0", "--log-format", "json")
    port = free_port()
    station = Proc(
        [
            sys.executable,
            "-m",
            "station",
            "--no-viser",
            "--port",
            str(port),
            "--connect",
            endpoint,
            "--record-dir",
            str(tmp_path),
            "--log-format",
            "json",
        ]
    )
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until(lambda: "ready" in vehicle.output, 20, "the agent")

        def up() -> bool:
            try:
                return bool(httpx.get(f"{url}/api/health").json()["vehicle"]["connected"])
            except httpx.HTTPError:
                return False

        wait_until(up, 30, "the station to see the car")
        with httpx.Client(base_url=url, timeout=10) as c:

            def armed() -> bool:
                return bool(c.get("/api/state").json()["vehicle_flags"]["armed"])

            rec = c.post("/api/recording/start").json()["path"]
            assert c.post("/api/arm").status_code == 200
            wait_until(armed, 5, "the arm")
            assert c.patch("/api/config", json={"delay_s": 0.05}).status_code == 200
            r = c.post(
                "/api/faults", json={"kind": "outage", "direction": "forward", "duration_s": 10}
            )
            assert r.status_code == 201
            wait_until(
                lambda: c.get("/api/state").json()["vehicle_flags"]["watchdog_tripped"], 5, "latch"
            )
            assert c.delete("/api/faults").status_code == 200
            r = c.post(
                "/api/faults", json={"kind": "duplicate", "probability": 0.1, "duration_s": 0.3}
            )
            assert r.status_code == 201
            wait_until(lambda: not c.get("/api/faults").json()["active"], 5, "the fault to run out")
            assert c.post("/api/arm").status_code == 200
            wait_until(armed, 5, "the re-arm")
            run = c.post("/api/runs", json={"scenario": "step", "duration_s": 2})
            assert run.status_code == 202, run.text
            wait_until(
                lambda: c.get(f"/api/runs/{run.json()['id']}").json()["status"] != "running",
                30,
                "the run",
            )
            assert c.post("/api/estop").status_code == 200
            assert c.post("/api/disarm").status_code == 200
            assert c.post("/api/recording/stop").status_code == 200
            events = c.get("/api/events", params={"limit": 1000}).json()
        time.sleep(0.5)
        station.terminate(signal.SIGTERM)
        vehicle.terminate(signal.SIGTERM)
    finally:
        station.close()
        vehicle.close()

    expected = [
        "arm", "config", "fault_injected", "latch", "fault_cleared", "fault_injected",
        "fault_cleared", "arm", "run_requested",
        "run_start", "run_end", "estop", "disarm", "recording_stop",
    ]  # fmt: skip
    actions = [e["action"] for e in events]
    it = iter(actions)
    assert all(a in it for a in expected), json.dumps(events, indent=1)
    for e in events:
        if e["source"] == "rest":
            assert e["client"].startswith("127.0.0.1:"), e
    assert {e["source"] for e in events} >= {"rest", "run", "vehicle", "station"}
    ran_out = [e for e in events if e["action"] == "fault_cleared" and e["source"] == "station"]
    assert len(ran_out) == 1 and "ran out" in ran_out[0]["detail"]

    logged = [x for x in _json_lines(station) if x.get("audit")]
    # the same records, and perhaps later ones (the car's e-stop latch reported after the read)
    assert [x["action"] for x in logged][: len(actions)] == actions
    assert all({"source", "client", "detail", "time"} <= set(x) for x in logged)
    car = [x for x in _json_lines(vehicle) if x.get("audit")]
    car_actions = [x["action"] for x in car]
    assert "latch watchdog" in car_actions and "latch e-stop" in car_actions, car_actions
    assert car_actions.count("arm") >= 2

    with Path(rec).open("rb") as f:
        recorded = [
            json.loads(m.data)["action"]
            for _, ch, m in make_reader(f).iter_messages()
            if ch.topic == "/audit"
        ]
    it = iter(recorded)
    assert all(a in it for a in expected[:-1]), recorded  # stopping ends the file first
