"""The ownership parts of the wire: ControlMessage, Status.control, the descriptive liveliness
keys."""

from __future__ import annotations

import json

import pytest

from teleop_core.keys import ALL_VEHICLES_DESCRIBED, describe_alive, key_chunk, parse_alive
from teleop_core.wire import ControlMessage, Status, WireError


def test_control_message_round_trips() -> None:
    msg = ControlMessage("car0", 7, "lab pc:8000", "station", request=True)
    assert ControlMessage.from_json(msg.to_json(), "car0") == msg


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"session": 0}, "malformed"),
        ({"station": ""}, "malformed"),
        ({"station": "x" * 65}, "malformed"),
        ({"station": "a\\nb"}, "malformed"),
        ({"request": 1}, "malformed"),
        ({"extra": True}, "malformed"),
        ({"schema": 2}, "version"),
        ({"vehicle_id": "car1"}, "vehicle"),
    ],
)
def test_bad_control_messages_are_refused_with_a_reason(
    change: dict[str, object], reason: str
) -> None:
    obj = json.loads(ControlMessage("car0", 7, "a").to_json())
    obj.update(change)
    text = json.dumps(obj).replace("\\\\n", "\\n")
    with pytest.raises(WireError) as exc:
        ControlMessage.from_json(text, "car0")
    assert exc.value.reason == reason


def _status(**kw: object) -> Status:
    base = json.loads(
        Status.from_json(
            json.dumps(
                {
                    "schema": 1,
                    "vehicle_id": "car0",
                    "stamp_s": 1.0,
                    "speed": 0.0,
                    "yaw_rate": 0.0,
                    "steering": 0.0,
                    "armed": False,
                    "estop": False,
                    "watchdog_tripped": False,
                    "link_ok": True,
                    "delay_forward_s": None,
                    "mode": "wave",
                    "encoder": "matched",
                    "predictor": "mj",
                    "energy_guard": False,
                    "b": {"speed": 7.5, "steering": 5.0},
                    "seq": 1,
                    "backend": "sim",
                    "config_version": 0,
                    "received": 0,
                    "dropped": {},
                    "overruns": 0,
                }
            )
        ).to_json()
    )
    base.update(kw)
    return Status.from_json(json.dumps(base))


def test_status_control_is_optional_and_validated() -> None:
    old = json.loads(_status().to_json())
    del old["control"]
    assert Status.from_json(json.dumps(old)).control is None  # a car that does not say
    owner = {"session": 7, "station": "a", "identity": "", "since_s": 0.5}
    control = {"owner": owner, "free": False, "release": False, "requests": []}
    assert _status(control=control).control == control
    for bad in ({"free": "no"}, {"owner": {"session": 7}, "free": False}, [1]):
        with pytest.raises(WireError):
            _status(control=bad)


def test_descriptive_liveliness_keys() -> None:
    key = describe_alive("car0", "sim", "lab pc:8000/x", "armed")
    assert key == "teleop/car0/alive/sim/lab_pc:8000_x/armed"
    assert parse_alive(key) == (
        "car0",
        {"backend": "sim", "owner": "lab_pc:8000_x", "state": "armed"},
    )
    assert parse_alive("teleop/car0/alive") == ("car0", None)
    assert describe_alive("car1", "vesc", None, "latched").endswith("/alive/vesc/free/latched")
    for bad in ("teleop/car0/status", "teleop/c*r/alive", "teleop/car0/alive/a/b/bogus", "x"):
        assert parse_alive(bad) is None
    assert key_chunk("") == "_" and "*" not in key_chunk("a*b$c#d?e")
    assert ALL_VEHICLES_DESCRIBED == "teleop/*/alive/**"
    with pytest.raises(ValueError, match="state"):
        describe_alive("car0", "sim", None, "driving")
