"""A wheel is trusted only once identified: recorded sequences of a G29 in PS4 mode and of one
with combined pedals are refused with the fix in the message, and nothing they send moves the
command; the G29 in PS3 mode with separate pedals is used."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import evdev
import pytest
from evdev import ecodes

from station.inputs.g29 import G29Calibration, G29State, G29Wheel, apply_event, to_input
from station.inputs.g29_identity import g29_refusal
from tests.station.test_g29 import FIXTURES, FakeClock, FakeG29Device, FakeOpener

PATH = "/dev/input/event7"


def recorded(name: str) -> tuple[dict[str, Any], list[list[int]]]:
    data = json.loads((FIXTURES / f"g29_{name}.json").read_text())
    return data["device"], data["events"]


def replay_device(device: dict[str, Any]) -> FakeG29Device:
    absinfo = {int(code): v for code, v in device["absinfo"].items()}
    return FakeG29Device(
        path=PATH,
        name=device["name"],
        axes={code: v[0] for code, v in absinfo.items()},
        product=device["product"],
        ranges={code: v[2] for code, v in absinfo.items()},
    )


def replay(name: str, param: Path | None = None) -> tuple[G29Wheel, list[Any]]:
    """The wheel opened on the recorded device, then every recorded event fed and read."""
    device, events = recorded(name)
    fake = replay_device(device)
    wheel = G29Wheel(
        PATH, opener=FakeOpener({PATH: lambda: fake}), clock=FakeClock(), combine_pedals_param=param
    )
    reads = []
    for e in events:
        fake.feed([tuple(e)])  # type: ignore[list-item]
        reads.append(wheel.read(0.0))
    return wheel, reads


def test_a_g29_in_ps4_mode_is_refused_and_never_steers() -> None:
    wheel, reads = replay("ps4_mode")
    assert not wheel.connected
    assert all((r.throttle, r.steering, r.connected) == (0.0, 0.0, False) for r in reads)
    warning = reads[-1].warning or ""
    assert "PS4 mode" in warning and "046d:c260" in warning and "PS3" in warning
    # what trusting it would have done: the centred wheel (128 of 255) read as almost full left
    _, events = recorded("ps4_mode")
    state = apply_event(G29State(), *events[0][2:])
    assert to_input(state, G29Calibration()).steering > 0.99


def test_combined_pedals_are_refused_with_the_setting_to_change() -> None:
    wheel, reads = replay("combined_pedals")
    assert not wheel.connected
    assert all(r.throttle == 0.0 and not r.connected for r in reads)
    assert "combine_pedals" in (reads[-1].warning or "")
    # what trusting it would have done: the brake pinned half pressed, so the throttle pedal
    # floored (the combined axis at 0) commands only about half throttle
    state = G29State(steering=32768, throttle=0, brake=127, clutch=255)
    assert to_input(state, G29Calibration()).throttle < 0.6


@pytest.mark.parametrize(("value", "refused"), [("1", True), ("Y", True), ("0", False)])
def test_the_kernels_combine_pedals_parameter_is_checked(
    tmp_path: Path, value: str, refused: bool
) -> None:
    param = tmp_path / "combine_pedals"
    param.write_text(value + "\n")
    fake = FakeG29Device(path=PATH, axes={ecodes.ABS_X: 32768})
    wheel = G29Wheel(PATH, opener=FakeOpener({PATH: lambda: fake}), combine_pedals_param=param)
    assert wheel.connected is not refused
    if refused:
        assert "combine_pedals" in (wheel.read(0.0).warning or "")


def test_a_ps3_mode_g29_is_used_and_other_devices_are_refused() -> None:
    caps: dict[int, list[Any]] = {
        ecodes.EV_ABS: [
            (ecodes.ABS_X, evdev.AbsInfo(32768, 0, 65535, 0, 0, 0)),
            (ecodes.ABS_Y, evdev.AbsInfo(255, 0, 255, 0, 0, 0)),
            (ecodes.ABS_Z, evdev.AbsInfo(255, 0, 255, 0, 0, 0)),
            (ecodes.ABS_RZ, evdev.AbsInfo(255, 0, 255, 0, 0, 0)),
        ]
    }
    assert g29_refusal(0x046D, 0xC24F, caps, None) is None
    assert "not a G29" in (g29_refusal(0x046D, 0xC262, caps, None) or "")  # a G920
    narrow = {ecodes.EV_ABS: [(c, evdev.AbsInfo(128, 0, 255, 0, 0, 0)) for c, _ in caps[3]]}
    assert "0..65535" in (g29_refusal(0x046D, 0xC24F, narrow, None) or "")
