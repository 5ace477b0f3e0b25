"""The station's REST contract and live behaviour against a real vehicle-agent process over
zenoh, through a real uvicorn server."""

from __future__ import annotations

import contextlib
import json
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from mcap.reader import make_reader
from websockets.sync.client import connect

from teleop_core.livelink import LiveLink
from teleop_core.modes import Mode
from teleop_core.sim import SimCase, simulate
from teleop_core.vehicle import VehicleParams
from tests.station.live import (
    DEFAULTS,
    LiveStation,
    Proc,
    arm_and_wait,
    live_station,
    wait_until,
)
from vehicle_agent.settings import VehicleSettings


@pytest.fixture
def api(system: tuple[LiveStation, Proc]) -> Iterator[httpx.Client]:
    st, _ = system
    with st.client() as c:
        yield c
        c.post("/api/disarm")
        assert c.patch("/api/config", json=DEFAULTS).status_code == 200


def state(c: httpx.Client) -> dict[str, Any]:
    result: dict[str, Any] = c.get("/api/state").json()
    return result


def test_health_sees_the_vehicle(api: httpx.Client) -> None:
    h = api.get("/api/health").json()
    assert h["status"] == "ok"
    assert h["vehicle"]["connected"] is True and h["vehicle"]["alive"] is True
    assert h["vehicle"]["status"]["backend"] == "sim"


def test_patch_returns_the_whole_config(api: httpx.Client) -> None:
    r = api.patch("/api/config", json={"delay_s": 0.2, "b": {"speed": 8.0}})
    assert r.status_code == 200
    body = r.json()
    assert body == {**DEFAULTS, "delay_s": 0.2, "b": {"speed": 8.0, "steering": 5.0}}
    assert api.get("/api/config").json() == body


def test_each_channels_predictor_reaches_the_car(api: httpx.Client) -> None:
    """The steering channel holds by default; its own predictor is set apart from the speed
    channel's, and the car's status says which each runs."""

    def car() -> dict[str, Any]:
        status: dict[str, Any] = api.get("/api/health").json()["vehicle"]["status"]
        return status

    assert (car()["predictor"], car()["steering_predictor"]) == ("mj", "zoh")
    r = api.patch("/api/config", json={"steering_predictor": "linear"})
    assert r.status_code == 200 and r.json()["predictor"] == "mj"
    wait_until(lambda: car()["steering_predictor"] == "linear", 3.0, "the car's new predictor")
    assert car()["predictor"] == "mj"


INVALID = [
    ({"delay_s": -0.1}, "delay_s"),
    ({"delay_s": 5.5}, "delay_s"),
    ({"delay_s": "0.5"}, "delay_s"),
    ({"delay_back_s": 6}, "delay_back_s"),
    ({"jitter_s": 0.6}, "jitter_s"),
    ({"loss": 0.95}, "loss"),
    ({"mode": "warp"}, "mode"),
    ({"encoder": "fancy"}, "encoder"),
    ({"steering_predictor": "oracle"}, "steering_predictor"),
    ({"b": {"speed": 0}}, "speed"),
    ({"b": {"steering": 100.5}}, "steering"),
    ({"b": {"speed": 7.5, "yaw": 1}}, "yaw"),
    ({"energy_guard": "yes"}, "energy_guard"),
    ({"input": "joystick"}, "input"),
    ({"colour": "red"}, "colour"),
    ({"mode": "wave+smith", "encoder": "reflecting"}, "encoder"),
    ({"delay_s": 1.0, "loss": 2.0}, "loss"),  # no partial update: delay_s must not apply either
]


@pytest.mark.parametrize(("body", "field"), INVALID)
def test_invalid_config_is_422_naming_the_field_and_changes_nothing(
    api: httpx.Client, system: tuple[LiveStation, Proc], body: dict[str, Any], field: str
) -> None:
    st, _ = system
    before, version = api.get("/api/config").json(), st.runtime.store.version
    r = api.patch("/api/config", json=body)
    assert r.status_code == 422, r.text
    locs = [e["loc"] for e in r.json()["detail"]]
    assert any(loc[-1] == field for loc in locs), locs
    assert api.get("/api/config").json() == before
    assert st.runtime.store.version == version


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_422(api: httpx.Client, literal: str) -> None:
    before = api.get("/api/config").json()
    r = api.patch(
        "/api/config",
        content=f'{{"delay_s": {literal}}}',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422
    assert r.json()["detail"][0]["loc"][-1] == "delay_s"
    assert api.get("/api/config").json() == before


def test_link_settings_reach_the_vehicle_within_a_second(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    st, _ = system
    api.patch("/api/config", json={"delay_s": 0.3})
    version = st.runtime.store.version
    start = time.monotonic()
    wait_until(
        lambda: (st.runtime.link.status or {}).get("config_version") == version,
        1.0,
        "the vehicle to apply the new config version",
    )
    assert time.monotonic() - start < 1.0


def _measured(api: httpx.Client) -> dict[str, Any]:
    m: dict[str, Any] = state(api)["measured"]
    return m


@pytest.mark.parametrize(("forward", "back"), [(0.5, None), (1.0, 0.25), (0.0, 0.6)])
def test_measured_delays_follow_the_configured_ones(
    api: httpx.Client, forward: float, back: float | None
) -> None:
    api.patch("/api/config", json={"delay_s": forward, "delay_back_s": back})
    want_back = forward if back is None else back
    # the emulators ramp to the new delays at LiveLink's slew; then a command takes `forward`
    # and its feedback `want_back`
    time.sleep(max(forward, want_back) / LiveLink.DEFAULT_SLEW + forward + want_back + 0.3)

    def close() -> bool:
        m = _measured(api)
        return (
            m["delay_forward_s"] is not None
            and abs(m["delay_forward_s"] - forward) < 0.006
            and abs(m["delay_back_s"] - want_back) < 0.006
            and abs(m["round_trip_s"] - forward - want_back) < 0.012
        )

    wait_until(close, 3.0, f"measured delays {forward}/{want_back}: {_measured(api)}")
    assert abs(_measured(api)["clock_offset_s"]) < 0.002  # one machine: one monotonic clock


def test_arm_and_estop_reach_the_vehicle(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    del system  # the shared station and vehicle, through `api`
    assert api.post("/api/arm").json() == {"armed": True, "estop": False}
    wait_until(lambda: state(api)["vehicle_flags"]["armed"], 2.0, "the vehicle to arm")
    r = api.post("/api/estop").json()
    assert r == {"armed": False, "estop": True}
    wait_until(lambda: state(api)["vehicle_flags"]["estop"], 2.0, "the vehicle's e-stop latch")
    time.sleep(0.3)
    assert state(api)["vehicle_flags"]["estop"] is True  # latched
    api.post("/api/arm")
    wait_until(
        lambda: not state(api)["vehicle_flags"]["estop"] and state(api)["vehicle_flags"]["armed"],
        2.0,
        "the explicit arm to clear the latch",
    )


def test_browser_input_drives_x_o_and_bad_values_are_refused(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    st, _ = system
    ws_url = st.url.replace("http", "ws") + "/ws/input"
    arm_and_wait(api)  # a station that is not armed sends no command (x_o stays neutral)
    with connect(ws_url) as ws:
        for _ in range(20):
            ws.send(json.dumps({"throttle": 0.4, "steering": -0.2}))
            time.sleep(0.02)
        wait_until(lambda: state(api)["x_o"] == [0.4, -0.2], 2.0, "x_o to follow the browser")
        for bad in (
            '{"throttle": 2, "steering": 0}',
            '{"throttle": NaN, "steering": 0}',
            "not json",
            '{"throttle": 0.1}',
        ):
            ws.send(bad)
            reply = json.loads(ws.recv(timeout=2))
            assert "error" in reply
        assert state(api)["x_o"] == [0.4, -0.2]
    wait_until(lambda: state(api)["x_o"] == [0.0, 0.0], 2.0, "neutral once the browser goes quiet")


def test_telemetry_frames_at_50_hz(system: tuple[LiveStation, Proc]) -> None:
    st, _ = system
    with connect(st.url.replace("http", "ws") + "/ws/telemetry") as ws:
        ws.recv(timeout=2)
        start, n = time.monotonic(), 0
        while time.monotonic() - start < 1.0:
            frame = json.loads(ws.recv(timeout=2))
            n += 1
        assert 40 <= n <= 60, n
        for key in ("x_o", "y_o", "u_o", "v_o", "x_r", "y_r", "u_r", "v_r", "energy", "measured"):
            assert key in frame


def test_websockets_deflate_only_when_the_settings_offer_it(
    system: tuple[LiveStation, Proc],
) -> None:
    """The client offers per-message deflate (websockets does by default); the station takes it
    only with ``ws_deflate``: the frames of a dashboard beside the station go uncompressed."""
    st, _ = system
    for station, expected in ((st, None), (None, "permessage-deflate")):
        with contextlib.ExitStack() as stack:
            if station is None:
                station = stack.enter_context(live_station(ws_deflate=True))
            ws = stack.enter_context(connect(station.url.replace("http", "ws") + "/ws/telemetry"))
            json.loads(ws.recv(timeout=2))
            offered = ws.response.headers.get("Sec-WebSocket-Extensions")
            assert (offered.split(";")[0] if offered else None) == expected, offered


def test_the_world_answers_from_the_trail_point_asked_for(
    system: tuple[LiveStation, Proc],
) -> None:
    """``GET /api/world?trail_since=N``: what the map asks ten times a second; a bad number
    is refused with the field named."""
    st, _ = system
    with st.client() as api:
        whole = api.get("/api/world").json()
        end = whole["trail_end"]
        assert whole["trail_from"] == whole["trail_start"] == end - len(whole["trail"])
        newer = api.get("/api/world", params={"trail_since": end}).json()
        assert newer["trail_from"] == end and len(newer["trail"]) == newer["trail_end"] - end
        for bad in ("-1", "1.5", "x"):
            r = api.get("/api/world", params={"trail_since": bad})
            assert r.status_code == 422 and r.json()["detail"][0]["loc"] == [
                "query",
                "trail_since",
            ], r.text


def run_ended(api: httpx.Client, run_id: str, timeout_s: float) -> dict[str, Any]:
    """The run's record once it is no longer running."""
    run: dict[str, Any] = wait_until(
        lambda: (d := api.get(f"/api/runs/{run_id}").json())["status"] != "running" and d,
        timeout_s,
        f"run {run_id} to end",
        period_s=0.1,
    )
    return run


def bench_case(mode: Mode, delay: float, duration: float, dt: float) -> tuple[float, float]:
    out = simulate(
        [
            SimCase(
                "live",
                scenario="step",
                mode=mode,
                delay_s=delay,
                duration_s=duration,
                dt_s=dt,
                # the agent's setpoint rate limit (its max_accel default), which the bench models
                vehicle=VehicleParams(max_accel_mps2=VehicleSettings().max_accel),
            )
        ]
    )[0]
    assert out.operator.settling_time_s is not None and out.vehicle.settling_time_s is not None
    return out.operator.settling_time_s, out.vehicle.settling_time_s


def test_live_run_agrees_with_the_bench_and_is_recorded(
    api: httpx.Client, system: tuple[LiveStation, Proc], tmp_path: Path
) -> None:
    """Issue 4's 'sim and live agree': a live wave+smith step at 0.5 s through the real link."""
    st, _ = system
    arm_and_wait(api)
    r = api.post(
        "/api/runs",
        json={
            "scenario": "step",
            "duration_s": 12,
            "config": {"mode": "wave+smith", "delay_s": 0.5},
        },
    )
    assert r.status_code == 202
    run_id = r.json()["id"]
    assert api.post("/api/runs", json={"scenario": "step"}).status_code == 409
    assert api.get(f"/api/runs/{run_id}/recording.mcap").status_code == 409
    run = run_ended(api, run_id, 20.0)
    assert run["status"] == "done", (run.get("error"), run)
    live_op = run["metrics"]["operator"]["settling_time_s"]
    live_veh = run["metrics"]["vehicle"]["settling_time_s"]
    sim_op, sim_veh = bench_case(Mode.WAVE_SMITH, 0.5, 12.0, st.settings.period_s)
    for live, sim in ((live_op, sim_op), (live_veh, sim_veh)):
        assert live is not None
        assert abs(live - sim) <= max(0.1 * sim, 0.2), (live_op, sim_op, live_veh, sim_veh)
    assert abs(run["metrics"]["vehicle"]["final"] - 3.75) < 0.05
    assert run["config"]["live"]["mode"] == "wave+smith"

    mcap = api.get(f"/api/runs/{run_id}/recording.mcap")
    assert mcap.status_code == 200
    path = tmp_path / "run.mcap"
    path.write_bytes(mcap.content)
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic for c in summary.channels.values()}
        assert {"/operator", "/vehicle", "/energy", "/link", "/events"} <= topics
        counts: dict[str, int] = {}
        port: list[float] = []
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/operator":
                decoded = json.loads(message.data)
                assert len(decoded["y_o"]) == 2 and math.isfinite(decoded["t_station_s"])
            if channel.topic == "/energy":
                port.append(json.loads(message.data)["vehicle_port"][0])
    # the wave energy the car's port took from the channel, as the live car reports it: the
    # step put energy in, and the port never gave back more than it took
    assert max(port) > 0.01 and min(port) >= -1e-9, (min(port), max(port))
    recorded = st.runtime.runs.get(run_id)
    assert recorded is not None
    # every tick of the run and every vehicle sample that arrived during it is in the file
    assert counts["/operator"] >= len(recorded.operator_samples) >= 0.5 * 12 * st.settings.rate
    assert counts["/vehicle"] >= len(recorded.vehicle_samples) >= 0.5 * 12 * 200
    csv = api.get(f"/api/runs/{run_id}/recording.csv")
    assert csv.status_code == 200
    header = csv.text.splitlines()[0].split(",")
    assert header[:2] == ["topic", "t_station_s"] and "y_o.speed" in header
    assert len(csv.text.splitlines()) > counts["/operator"]
    runs = api.get("/api/runs").json()
    assert [x["id"] for x in runs][-1] == run_id
    st.runtime.settings.record_dir.joinpath("agree.json").write_text(
        json.dumps(
            {
                "live": {"operator": live_op, "vehicle": live_veh},
                "sim": {"operator": sim_op, "vehicle": sim_veh},
            }
        )
    )


def test_a_live_step_reaches_full_speed_at_a_low_b(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    """The default mode (both predictors) with ``b`` = 2 on the speed channel: the car's
    predictors clamp their prediction to the full pedal in wave units; a range of one command
    unit would cap the live car at ``b`` = 2 m/s against the half-pedal step's 3.75 m/s."""
    try:
        arm_and_wait(api)
        r = api.post(
            "/api/runs",
            json={
                "scenario": "step",
                "duration_s": 8,
                "config": {"mode": "wave+predictors", "delay_s": 0.25, "b": {"speed": 2.0}},
            },
        )
        assert r.status_code == 202, r.text
        run = run_ended(api, r.json()["id"], 15.0)
        assert run["status"] == "done", (run.get("error"), run)
        assert abs(run["metrics"]["vehicle"]["final"] - 3.75) < 0.05, run["metrics"]["vehicle"]
    finally:
        api.patch("/api/config", json={"b": {"speed": 7.5}})


def test_a_closed_loop_run_ends_when_the_encoder_turns_reflecting(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    """The reflecting encoder is refused at a tracking run's start; switched to while the run
    plays, it ends the run failed, naming why, and the car is disarmed: the scripted tracker
    would drive it unstably."""
    try:
        arm_and_wait(api)
        r = api.post(
            "/api/runs",
            json={"scenario": "tracking", "duration_s": 20, "config": {"mode": "wave+mj"}},
        )
        assert r.status_code == 202, r.text
        run_id = r.json()["id"]
        st, _ = system
        played = st.runtime.runs.get(run_id)
        assert played is not None
        wait_until(lambda: played.t0 is not None, 10.0, "the run's script to start")
        assert api.patch("/api/config", json={"encoder": "reflecting"}).status_code == 200
        run = run_ended(api, run_id, 5.0)
        assert run["status"] == "failed" and "scenario 'tracking'" in run["error"], run
        wait_until(lambda: not state(api)["armed"], 2.0, "the station to disarm")
    finally:
        api.patch("/api/config", json={"encoder": "matched"})


def _run_with_outage(
    api: httpx.Client, st: LiveStation, direction: str, duration_s: float, within_s: float
) -> dict[str, Any]:
    """Arm, start a 20 s tracking run, and once its script plays inject an outage of
    ``duration_s`` in ``direction``: the run as it ended (within ``within_s``)."""
    arm_and_wait(api)
    r = api.post("/api/runs", json={"scenario": "tracking", "duration_s": 20})
    assert r.status_code == 202, r.text
    run_id = r.json()["id"]
    run = st.runtime.runs.get(run_id)
    assert run is not None
    wait_until(lambda: run.t0 is not None, 10.0, "the run's script to start")
    body = {"kind": "outage", "direction": direction, "duration_s": duration_s}
    r = api.post("/api/faults", json=body)
    assert r.status_code == 201, r.text
    return run_ended(api, run_id, within_s)


def test_a_run_whose_car_stops_obeying_ends_failed(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    """A forward outage in the middle of a run trips the car's watchdog: the run ends failed,
    saying so, instead of playing its script to a car that stands."""
    done = _run_with_outage(api, system[0], "forward", 2.0, 5.0)
    assert done["status"] == "failed", done
    assert "the car's watchdog latched" in done["error"], done["error"]
    assert state(api)["vehicle_flags"]["watchdog_tripped"] is True
    api.delete("/api/faults")


def test_a_run_that_stops_hearing_its_car_ends_failed(
    api: httpx.Client, system: tuple[LiveStation, Proc]
) -> None:
    """A back outage longer than ``vehicle_timeout_s`` in the middle of a run: the station
    hears nothing from the car, so the run ends failed, saying so, and disarms the car (whose
    commands still arrive), rather than recording a run it no longer sees."""
    timeout = system[0].settings.vehicle_timeout_s
    done = _run_with_outage(api, system[0], "back", timeout + 2.0, timeout + 5.0)
    assert done["status"] == "failed", done
    assert done["error"].startswith(f"no feedback from car0 for {timeout:g} s"), done["error"]
    assert not state(api)["armed"]
    api.delete("/api/faults")
    # the car's feedback is back, and it was disarmed (not latched)
    wait_until(lambda: state(api)["vehicle_flags"]["connected"], 10.0, "the car's feedback")
    flags = state(api)["vehicle_flags"]
    assert not flags["armed"] and not flags["watchdog_tripped"], flags


def test_runs_validation_and_404(api: httpx.Client) -> None:
    assert api.get("/api/runs/run-999").status_code == 404
    r = api.post("/api/runs", json={"scenario": "drift"})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "scenario"
    r = api.post("/api/runs", json={"scenario": "step", "config": {"delay_s": 99}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][-1] == "delay_s"
    assert api.get("/api/config").json()["delay_s"] == 0.0
    # fields that are each valid but not together: refused before anything changes (the run
    # would otherwise fail to build its script after its config change was applied)
    runs = api.get("/api/runs").json()
    bad = {"min_duration_s": 2.0, "max_duration_s": 1.0}
    r = api.post(
        "/api/runs", json={"scenario": "maneuver", "maneuver": bad, "config": {"delay_s": 1}}
    )
    detail = r.json()["detail"][0]
    assert r.status_code == 422 and detail["loc"][-1] == "maneuver", r.text
    assert "min_duration_s <= max_duration_s" in detail["msg"]
    assert api.get("/api/config").json()["delay_s"] == 0.0
    assert api.get("/api/runs").json() == runs
    # a closed-loop script with the reflecting encoder: refused, the configuration unchanged
    before = api.get("/api/config").json()
    r = api.post(
        "/api/runs",
        json={"scenario": "tracking", "config": {"mode": "wave", "encoder": "reflecting"}},
    )
    detail = r.json()["detail"][0]
    assert r.status_code == 422 and detail["loc"] == ["body", "config", "encoder"], r.text
    assert "scenario 'tracking'" in detail["msg"]
    assert api.get("/api/config").json() == before
    assert api.get("/api/runs").json() == runs
