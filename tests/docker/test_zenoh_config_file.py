"""``zenoh_config(config_file=...)``: a zenoh JSON5 file is the base the settings are written
over (the TLS overlay's route for certificates and login), and both apps' settings carry it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from station.settings import StationSettings
from teleop_runtime.zenoh_io import zenoh_config
from vehicle_agent.settings import VehicleSettings


def test_a_config_files_keys_are_honoured_and_the_settings_win(tmp_path: Path) -> None:
    f = tmp_path / "base.json5"
    f.write_text(
        "// a comment: JSON5\n"
        '{ mode: "peer", queries_default_timeout: 1234,\n'
        '  transport: { auth: { usrpwd: { user: "station", password: "secret" } } },\n'
        "  scouting: { multicast: { enabled: true } } }\n"
    )
    conf = zenoh_config("client", (), ["tcp/127.0.0.1:7447"], False, config_file=f)
    assert json.loads(conf.get_json("queries_default_timeout")) == 1234
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "station"
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_without_a_file_nothing_changes() -> None:
    conf = zenoh_config("peer")
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) is None


def test_a_missing_or_invalid_file_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(Exception, match=r"(?i)no such file|not found|os error"):
        zenoh_config("peer", config_file=tmp_path / "nope.json5")
    bad = tmp_path / "bad.json5"
    bad.write_text("{ transport: { nonsense_key: 1 } }")
    with pytest.raises(Exception):  # noqa: B017, PT011  (zenoh raises its own ZError)
        zenoh_config("peer", config_file=bad)


def test_both_settings_take_it_from_the_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv("STATION_ZENOH_CONFIG_FILE", str(tmp_path / "s.json5"))
    monkeypatch.setenv("VEHICLE_ZENOH_CONFIG_FILE", str(tmp_path / "v.json5"))
    assert StationSettings().zenoh_config_file == tmp_path / "s.json5"
    assert VehicleSettings().zenoh_config_file == tmp_path / "v.json5"
    monkeypatch.delenv("STATION_ZENOH_CONFIG_FILE")
    assert StationSettings().zenoh_config_file is None
