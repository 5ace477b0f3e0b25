"""``--foxglove-port``: a real station (uvicorn, operator loop, zenoh) with a simulated car
process, and a WebSocket client speaking ``foxglove.websocket.v1`` as Foxglove's app does:
server info, channel advertisements with the recordings' schemas, subscribe, message data."""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Iterator
from typing import Any

import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import ClientConnection, connect

from station.recording import SIGNAL_GROUPS
from tests.station.live import LiveStation, free_port, live_station, vehicle_process, wait_until

SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
"""What Foxglove's app offers: foxglove-sdk 0.30 picks ``foxglove.sdk.v1``, the successor of
``foxglove.websocket.v1`` with the same JSON ops and binary frames used here."""
MESSAGE_DATA = 0x01


@pytest.fixture(scope="module")
def station() -> Iterator[LiveStation]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    vehicle = vehicle_process(endpoint, "--seed", "0")
    try:
        wait_until(lambda: "ready" in vehicle.output or vehicle.p.poll() is not None, 20, "agent")
        with live_station(connect=[endpoint], foxglove_port=0) as st:
            yield st
    finally:
        vehicle.close()


def _advertised(ws: ClientConnection) -> dict[str, dict[str, Any]]:
    channels: dict[str, dict[str, Any]] = {}
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and len(channels) < 9:
        msg = ws.recv(timeout=5)
        if isinstance(msg, str):
            obj = json.loads(msg)
            if obj["op"] == "advertise":
                channels.update({c["topic"]: c for c in obj["channels"]})
    return channels


def _collect(ws: ClientConnection, ids: dict[int, str], seconds: float) -> dict[str, list[Any]]:
    got: dict[str, list[Any]] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            msg = ws.recv(timeout=0.5)
        except TimeoutError:
            continue
        if isinstance(msg, bytes) and msg[0] == MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", msg, 1)
            got.setdefault(ids[sub_id], []).append((log_time, msg[13:]))
    return got


def test_a_foxglove_client_sees_the_recording_channels_live(station: LiveStation) -> None:
    port = _port(station)
    offered: Any = SUBPROTOCOLS
    with connect(f"ws://127.0.0.1:{port}", subprotocols=offered) as ws:
        assert ws.subprotocol in SUBPROTOCOLS
        info = json.loads(ws.recv(timeout=5))
        assert info["op"] == "serverInfo"
        channels = _advertised(ws)
        for topic in ("/operator", "/vehicle", "/energy", "/link", "/events"):
            assert channels[topic]["encoding"] == "json"
            assert json.loads(channels[topic]["schema"]) == SIGNAL_GROUPS[topic]
        assert channels["/tf"]["schemaName"] == "foxglove.FrameTransform"
        assert channels["/car/pose"]["schemaName"] == "foxglove.PoseInFrame"
        assert channels["/foxglove/log"]["schemaName"] == "foxglove.Log"
        assert channels["/tf"]["encoding"] == "protobuf"

        topics = ["/operator", "/vehicle", "/tf", "/car/pose", "/foxglove/log", "/events"]
        ids = {k + 1: topic for k, topic in enumerate(topics)}
        ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": k, "channelId": channels[t]["id"]} for k, t in ids.items()
                    ],
                }
            )
        )
        time.sleep(0.3)
        station.runtime.event("arm", "from the test")
        got = _collect(ws, ids, 1.5)

    for topic in topics:
        assert got.get(topic), f"no message on {topic}"
    wall = time.time_ns()
    for topic in topics:
        for log_time, _ in got[topic]:
            assert abs(log_time - wall) < 60e9, topic  # Unix epoch ns
    operator = [json.loads(data) for _, data in got["/operator"]]
    assert set(operator[0]) >= {"t_station_s", "x_o", "y_o", "u_o", "v_o"}
    assert 20 <= len(operator) <= 80  # 50 Hz over about 1.5 s, not the loop's 200 Hz
    vehicle = [json.loads(data) for _, data in got["/vehicle"]]
    assert vehicle[-1]["seq"] > vehicle[0]["seq"]
    events = [json.loads(data) for _, data in got["/events"]]
    assert {"event": "arm", "detail": "from the test"}.items() <= events[-1].items()

    decode_log = _decoder(channels["/foxglove/log"])
    assert decode_log(got["/foxglove/log"][-1][1]).message == "arm: from the test"
    decode_tf = _decoder(channels["/tf"])
    frames = {decode_tf(data).child_frame_id for _, data in got["/tf"]}
    assert frames == {"base_link", "ghost"}


def _decoder(channel: dict[str, Any]) -> Any:
    import base64

    schema = Schema(
        id=1,
        name=channel["schemaName"],
        encoding="protobuf",
        data=base64.b64decode(channel["schema"]),
    )
    decode = DecoderFactory().decoder_for("protobuf", schema)
    assert decode is not None
    return decode


def _port(station: LiveStation) -> int:
    fox = station.server.config.app.state.foxglove  # type: ignore[attr-defined]
    assert fox is not None
    return int(fox.port)
