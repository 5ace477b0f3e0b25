"""The recorder: MCAP written with every topic, read back with the mcap library's own reader."""

from __future__ import annotations

import csv
import io
import json
import math
import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from station import scene
from station.recording import (
    PAIR_FIELDS,
    SIGNAL_GROUPS,
    Recorder,
    export_csv,
    read_recording,
    recording_metadata,
)

TOPICS = ("/operator", "/vehicle", "/energy", "/link", "/config", "/events")


def _pair(k: int, a: float) -> list[float]:
    return [a * k + 0.1, -a * k / 3.0]


def sample(topic: str, k: int) -> dict[str, Any]:
    """A message for ``topic`` at tick ``k`` with values that are not round in binary."""
    t = 1.0 + k * 0.005
    if topic == "/operator":
        return {"t_station_s": t} | {f"{f}_o": _pair(k, i + 0.7) for i, f in enumerate("xyuv")}
    if topic == "/vehicle":
        message: dict[str, Any] = {"t_station_s": t, "t_vehicle_s": t + 12.345678}
        message.update({f"{f}_r": _pair(k, i + 1.3) for i, f in enumerate("xyuv")})
        return message | {"seq": 1000 + k}
    if topic == "/energy":
        return {
            "t_station_s": t,
            "channel": _pair(k, 0.11),
            "terminal": _pair(k, 0.13),
            "dissipation_operator": _pair(k, 0.17),
            "dissipation_vehicle": _pair(k, 0.19),
            "vehicle_termination": _pair(k, 0.23),
            "vehicle_port": _pair(k, 0.29),
        }
    if topic == "/link":
        return {
            "t_station_s": t,
            "delay_forward_s": 0.25 + k * 1e-4,
            "delay_back_s": 0.5 - k * 1e-4,
            "round_trip_s": 0.75,
            "clock_offset_s": 12.345678,
        }
    if topic == "/config":
        config = {"delay_s": 0.25 * k, "mode": "smith", "b": [7.5, 5.0], "nested": {"on": True}}
        return {"t_station_s": t, "config": config, "source": "rest"}
    if topic == "/audit":
        return {
            "t_station_s": t,
            "action": "arm",
            "source": "rest",
            "client": "127.0.0.1:54321",
            "detail": f"tick {k}",
        }
    return {"t_station_s": t, "event": "arm", "detail": f'tick {k}, with "quotes"\nand a line'}


def messages(ticks: int) -> list[tuple[str, dict[str, Any]]]:
    return [(topic, sample(topic, k)) for k in range(ticks) for topic in TOPICS]


META = {"vehicle_id": "car-7", "config": json.dumps({"delay_s": 0.25})}
ALL_TOPICS = set(SIGNAL_GROUPS) | set(scene.FOXGLOVE_CHANNELS)


def _offset(path: Path) -> int:
    """The file's monotonic -> Unix epoch offset, ns (its log times are epoch ns)."""
    return int(recording_metadata(path)["teleop"]["epoch_offset_ns"])


@pytest.fixture
def recorded(tmp_path: Path) -> tuple[Path, list[tuple[str, dict[str, Any]]]]:
    sent = messages(50)
    path = tmp_path / "run.mcap"
    with Recorder(path, META) as recorder:
        for topic, message in reversed(sent):
            recorder.log(topic, message)
    events = sum(topic == "/events" for topic, _ in sent)
    assert recorder.messages_written == len(sent) + events  # each event also a foxglove.Log
    assert recorder.messages_dropped == 0
    return path, sent


def _check_value(schema: dict[str, Any], value: Any, where: str) -> None:
    """The subset of JSON Schema that SIGNAL_GROUPS uses (type, items, min/maxItems)."""
    kind = schema["type"]
    assert isinstance(kind, str), f"{where}: Foxglove needs one type string"
    python_types: dict[str, tuple[type, ...]] = {
        "number": (int, float),
        "integer": (int,),
        "string": (str,),
        "object": (dict,),
        "array": (list,),
    }
    assert isinstance(value, python_types[kind]), f"{where}: {value!r} is not {kind}"
    assert not isinstance(value, bool), where
    if isinstance(value, list):
        assert schema["minItems"] <= len(value) <= schema["maxItems"], where
        for item in value:
            _check_value(schema["items"], item, where)


def test_file_read_with_mcap_reader(
    recorded: tuple[Path, list[tuple[str, dict[str, Any]]]],
) -> None:
    path, sent = recorded
    with path.open("rb") as stream:
        reader = make_reader(stream, validate_crcs=True)
        summary = reader.get_summary()
        assert summary is not None
        assert summary.statistics is not None
        events = sum(topic == "/events" for topic, _ in sent)
        assert summary.statistics.message_count == len(sent) + events
        assert len(summary.chunk_indexes) >= 1
        assert summary.chunk_indexes[0].compression in ("zstd", "lz4")

        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == ALL_TOPICS
        offset = int(
            next(m.metadata for m in reader.iter_metadata() if m.name == "teleop")[
                "epoch_offset_ns"
            ]
        )
        for topic, channel in channels.items():
            if topic not in SIGNAL_GROUPS:
                continue
            assert channel.message_encoding == "json"
            schema_record = summary.schemas[channel.schema_id]
            assert schema_record.encoding == "jsonschema"
            schema = json.loads(schema_record.data)
            assert schema == SIGNAL_GROUPS[topic]
            assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
            assert schema["type"] == "object"
            assert "t_station_s" in schema["required"]
            assert set(schema["required"]) <= set(schema["properties"])
            assert set(schema["required"]) == set(sample(topic, 0))

        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert metadata["teleop"]["vehicle_id"] == "car-7"
        assert json.loads(metadata["teleop"]["config"]) == {"delay_s": 0.25}
        assert metadata["teleop"]["software_version"]

        got = []
        for message_schema, channel, message in reader.iter_messages(
            topics=list(SIGNAL_GROUPS), log_time_order=True
        ):
            assert message_schema is not None
            decoded = json.loads(message.data)
            schema = json.loads(message_schema.data)
            for key in schema["required"]:
                _check_value(schema["properties"][key], decoded[key], f"{channel.topic}.{key}")
            assert message.log_time == round(decoded["t_station_s"] * 1e9) + offset
            got.append((channel.topic, decoded))

    times = [m["t_station_s"] for _, m in got]
    assert times == sorted(times)
    assert len(got) == len(sent)
    for topic in TOPICS:
        assert [m for t, m in got if t == topic] == [m for t, m in sent if t == topic]


def test_expected_fields() -> None:
    required = {topic: set(schema["required"]) for topic, schema in SIGNAL_GROUPS.items()}
    assert required["/operator"] == {"t_station_s", "x_o", "y_o", "u_o", "v_o"}
    assert required["/vehicle"] == {
        "t_station_s",
        "t_vehicle_s",
        *("x_r", "y_r", "u_r", "v_r"),
        "seq",
    }
    assert required["/energy"] == {
        "t_station_s",
        "channel",
        "terminal",
        "dissipation_operator",
        "dissipation_vehicle",
        "vehicle_termination",
        "vehicle_port",
    }
    assert required["/link"] == {
        "t_station_s",
        "delay_forward_s",
        "delay_back_s",
        "round_trip_s",
        "clock_offset_s",
    }
    assert required["/config"] == {"t_station_s", "config", "source"}
    assert required["/events"] == {"t_station_s", "event", "detail"}
    for schema in SIGNAL_GROUPS.values():
        for name, field in schema["properties"].items():
            # What Foxglove's JSON-schema parser needs of every field.
            assert isinstance(field["type"], str), name
            if field["type"] == "object":
                assert "properties" in field, name
            if field["type"] == "array":
                assert field["items"]["type"] == "number", name
                assert field["minItems"] == field["maxItems"] == 2, name


def test_read_recording_round_trip(
    recorded: tuple[Path, list[tuple[str, dict[str, Any]]]],
) -> None:
    path, sent = recorded
    got = list(read_recording(path))
    assert len(got) == len(sent)
    by_time: dict[float, list[tuple[str, dict[str, Any]]]] = {}
    for topic, message in sent:
        by_time.setdefault(message["t_station_s"], []).append((topic, message))
    previous = -1
    offset = _offset(path)
    for topic, message, log_time_ns in got:
        assert log_time_ns >= previous
        previous = log_time_ns
        assert log_time_ns == round(message["t_station_s"] * 1e9) + offset
        assert (topic, message) in by_time[message["t_station_s"]]
    assert sorted((t, json.dumps(m)) for t, m, _ in got) == sorted(
        (t, json.dumps(m)) for t, m in sent
    )
    assert recording_metadata(path)["teleop"]["vehicle_id"] == "car-7"


def _expected_cells(topic: str, message: dict[str, Any]) -> dict[str, Any]:
    cells: dict[str, Any] = {}
    for key, value in message.items():
        field = SIGNAL_GROUPS[topic]["properties"][key]
        if field["type"] == "array":
            cells.update({f"{key}.{p}": v for p, v in zip(PAIR_FIELDS, value, strict=True)})
        else:
            cells[key] = value
    return cells


def _parse_cell(expected: Any, cell: str) -> Any:
    if isinstance(expected, dict):
        return json.loads(cell)
    if isinstance(expected, int):
        return int(cell)
    if isinstance(expected, float):
        return float(cell)
    return cell


def test_export_csv_round_trip(
    recorded: tuple[Path, list[tuple[str, dict[str, Any]]]], tmp_path: Path
) -> None:
    path, _ = recorded
    read = list(read_recording(path))
    buffer = io.StringIO()
    assert export_csv(path, buffer) == len(read)
    out = tmp_path / "run.csv"
    assert export_csv(path, out) == len(read)
    assert out.read_text(encoding="utf-8") == buffer.getvalue()

    rows = list(csv.reader(io.StringIO(buffer.getvalue())))
    header, body = rows[0], rows[1:]
    assert header[:2] == ["topic", "t_station_s"]
    assert len(header) == len(set(header))
    for column in ("x_o.speed", "x_o.steering", "u_r.steering", "seq", "config", "detail"):
        assert column in header
    assert len(body) == len(read)
    for row, (topic, message, _) in zip(body, read, strict=True):
        cells = dict(zip(header, row, strict=True))
        assert cells["topic"] == topic
        expected = _expected_cells(topic, message)
        for column, cell in cells.items():
            if column == "topic":
                continue
            if column not in expected:
                assert cell == "", (topic, column)
                continue
            assert _parse_cell(expected[column], cell) == expected[column], (topic, column)


def test_extra_fields_and_non_finite(tmp_path: Path) -> None:
    path = tmp_path / "extra.mcap"
    link = sample("/link", 0) | {"delay_back_s": math.nan, "jitter_s": 0.01}
    with Recorder(path) as recorder:
        recorder.log("/link", link)
        recorder.log("/events", {"t_station_s": 0.5, "event": "estop", "detail": ""}, 7)
    got = list(read_recording(path))
    assert got[0] == (
        "/events",
        {"t_station_s": 0.5, "event": "estop", "detail": ""},
        7 + _offset(path),
    )
    assert got[1][1] == link | {"delay_back_s": None}
    buffer = io.StringIO()
    assert export_csv(path, buffer) == 2
    rows = list(csv.DictReader(io.StringIO(buffer.getvalue())))
    assert rows[1]["jitter_s"] == "0.01"
    assert rows[1]["delay_back_s"] == ""
    assert rows[0]["jitter_s"] == ""


@pytest.mark.parametrize(
    ("topic", "message", "named"),
    [
        ("/nope", {"t_station_s": 1.0}, "/nope"),
        ("/link", {"t_station_s": 1.0, "round_trip_s": 0.5}, "delay_back_s"),
        ("/vehicle", {k: v for k, v in sample("/vehicle", 0).items() if k != "seq"}, "seq"),
        ("/events", {"event": "arm", "detail": ""}, "t_station_s"),
        ("/events", {"t_station_s": -1.0, "event": "arm", "detail": ""}, "t_station_s"),
        ("/events", {"t_station_s": math.inf, "event": "arm", "detail": ""}, "t_station_s"),
        ("/events", {"t_station_s": "1", "event": "arm", "detail": ""}, "t_station_s"),
    ],
)
def test_invalid_messages_raise_and_write_nothing(
    tmp_path: Path, topic: str, message: dict[str, Any], named: str
) -> None:
    path = tmp_path / "bad.mcap"
    with Recorder(path) as recorder:
        with pytest.raises(ValueError, match=named) as error:
            recorder.log(topic, message)
        assert topic in str(error.value)
    assert recorder.messages_written == 0
    assert list(read_recording(path)) == []


def test_missing_field_names_each(tmp_path: Path) -> None:
    with (
        Recorder(tmp_path / "bad.mcap") as recorder,
        pytest.raises(ValueError, match="/energy") as error,
    ):
        recorder.log("/energy", {"t_station_s": 0.0, "channel": [0.0, 0.0]})
    for field in ("terminal", "dissipation_operator", "dissipation_vehicle"):
        assert field in str(error.value)


def test_close_is_idempotent_and_refuses_logging(tmp_path: Path) -> None:
    path = tmp_path / "closed.mcap"
    recorder = Recorder(path, {"vehicle_id": "car-1"})
    recorder.log("/events", {"t_station_s": 0.0, "event": "run_start", "detail": ""})
    recorder.close()
    recorder.close()
    assert recorder.path == path
    assert recorder.messages_written == 2  # the event and its foxglove.Log
    with pytest.raises(RuntimeError, match="closed"):
        recorder.log("/events", {"t_station_s": 1.0, "event": "run_end", "detail": ""})
    assert [m["event"] for _, m, _ in read_recording(path)] == ["run_start"]
    assert recording_metadata(path)["teleop"]["vehicle_id"] == "car-1"


def test_metadata_must_be_strings(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="vehicle_id"):
        Recorder(tmp_path / "m.mcap", {"vehicle_id": 7})  # type: ignore[dict-item]


def test_empty_recording_has_summary(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    Recorder(path).close()
    with path.open("rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        assert summary is not None
        assert {c.topic for c in summary.channels.values()} == ALL_TOPICS
    assert list(read_recording(path)) == []


def test_concurrent_logging_loses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"
    per_thread = 2000
    start = threading.Barrier(4)

    def worker(recorder: Recorder, index: int) -> None:
        start.wait()
        for k in range(per_thread):
            detail = f"{index}:{k}"
            recorder.log("/events", {"t_station_s": k * 1e-3, "event": "e", "detail": detail})

    with Recorder(path) as recorder:
        threads = [threading.Thread(target=worker, args=(recorder, i)) for i in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    assert recorder.messages_dropped == 0
    assert recorder.messages_written == 2 * 4 * per_thread  # the events and their Log lines
    details = [m["detail"] for _, m, _ in read_recording(path)]
    assert sorted(details) == sorted(f"{i}:{k}" for i in range(4) for k in range(per_thread))


def test_numpy_values_are_plain_json(tmp_path: Path) -> None:
    path = tmp_path / "numpy.mcap"
    x_o = np.array([0.25, np.nan])
    message = {
        "t_station_s": np.float32(0.5),
        "x_o": x_o,
        "y_o": np.zeros(2),
        "u_o": [np.float64(1.5), np.int64(2)],
        "v_o": np.array([np.inf, -1.0]),
    }
    with Recorder(path) as recorder:
        recorder.log("/operator", message)
        with pytest.raises(ValueError, match=r"/operator.*JSON"):
            recorder.log("/operator", message | {"x_o": object()})
    assert list(read_recording(path)) == [
        (
            "/operator",
            {
                "t_station_s": 0.5,
                "x_o": [0.25, None],
                "y_o": [0.0, 0.0],
                "u_o": [1.5, 2],
                "v_o": [None, -1.0],
            },
            500_000_000 + _offset(path),
        )
    ]
