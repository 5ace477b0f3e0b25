"""G29 parsing from recorded event sequences, and the wheel against a fake evdev device."""

from __future__ import annotations

import errno
import itertools
import json
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import evdev
import pytest
from evdev import ecodes, ff

from station.inputs import g29
from station.inputs.base import InputSource, OperatorInput
from station.inputs.g29 import (
    G29_NAME,
    G29Calibration,
    G29State,
    G29Wheel,
    apply_event,
    ff_level,
    to_input,
)

FIXTURES = Path(__file__).parent / "fixtures"
CAL = G29Calibration()

Event = Sequence[int]


def recording(name: str) -> list[Event]:
    """A recorded sequence ``[[sec, usec, type, code, value], ...]``."""
    events: list[Event] = json.loads((FIXTURES / f"g29_{name}.json").read_text())
    return events


def frames(events: Iterable[Event], cal: G29Calibration = CAL) -> list[OperatorInput]:
    """The command after each ``SYN_REPORT``, through the same parsing the wheel uses."""
    state = G29State()
    out = []
    for _sec, _usec, ev_type, code, value in events:
        state = apply_event(state, ev_type, code, value)
        if ev_type == ecodes.EV_SYN and code == ecodes.SYN_REPORT:
            out.append(to_input(state, cal))
    return out


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


REST = {ecodes.ABS_X: 32768, ecodes.ABS_Y: 255, ecodes.ABS_Z: 255, ecodes.ABS_RZ: 255}
"""What a G29 at rest reports: the wheel centred, the pedals released."""


class FakeG29Device:
    """Stands in for ``evdev.InputDevice`` at the evdev boundary.

    Events queued with :meth:`feed` come out of ``read_one()``; writes, uploads (copies of the
    effect as uploaded) and erases are recorded; effect ids are handed out like the kernel does
    (a new one for ``id == -1``, in place for a known id). After :meth:`unplug` every call raises
    ``OSError(ENODEV)``, as evdev does for a removed device.
    """

    def __init__(
        self,
        path: str = "/dev/input/event7",
        name: str = G29_NAME,
        axes: dict[int, int] | None = None,
        ff_codes: Sequence[int] = (ecodes.FF_CONSTANT, ecodes.FF_AUTOCENTER),
        refuse_upload: OSError | None = None,
        product: int = 0xC24F,
        ranges: dict[int, int] | None = None,
    ) -> None:
        self.name = name
        self.info = evdev.DeviceInfo(bustype=3, vendor=0x046D, product=product, version=0x111)
        self.ranges = {ecodes.ABS_X: 65535, **(ranges or {})}
        """Each axis's maximum as absinfo reports it (255 unless given)."""
        self.path = path
        self.axes = dict(axes or {})
        self.ff_codes = list(ff_codes)
        self.refuse_upload = refuse_upload
        self.events: deque[evdev.InputEvent] = deque()
        self.writes: list[tuple[int, int, int]] = []
        self.uploads: list[ff.Effect] = []
        self.erased: list[int] = []
        self.effects: dict[int, ff.Effect] = {}
        self.closed = False
        self.unplugged = False
        self._next_id = 0

    def feed(self, events: Iterable[Event]) -> None:
        for sec, usec, ev_type, code, value in events:
            self.events.append(evdev.InputEvent(sec, usec, ev_type, code, value))
            if ev_type == ecodes.EV_ABS:
                self.axes[code] = value

    def unplug(self) -> None:
        self.unplugged = True

    def _check(self) -> None:
        if self.unplugged:
            raise OSError(errno.ENODEV, "No such device")

    def read_one(self) -> evdev.InputEvent | None:
        self._check()
        return self.events.popleft() if self.events else None

    def write(self, etype: int, code: int, value: int) -> None:
        self._check()
        self.writes.append((etype, code, value))

    def upload_effect(self, effect: ff.Effect) -> int:
        self._check()
        if self.refuse_upload is not None:
            raise self.refuse_upload
        if effect.id == -1:
            effect.id = self._next_id
            self._next_id += 1
        elif effect.id not in self.effects:
            raise OSError(errno.EINVAL, "Invalid argument")
        self.effects[effect.id] = ff.Effect.from_buffer_copy(effect)
        self.uploads.append(ff.Effect.from_buffer_copy(effect))
        return int(effect.id)

    def erase_effect(self, ff_id: int) -> None:
        self._check()
        del self.effects[ff_id]
        self.erased.append(ff_id)

    def capabilities(self, verbose: bool = False, absinfo: bool = True) -> dict[int, list[Any]]:
        self._check()
        codes = (ecodes.ABS_X, ecodes.ABS_Y, ecodes.ABS_Z, ecodes.ABS_RZ)
        abs_caps: list[Any] = [
            (c, evdev.AbsInfo(self.axes.get(c, REST[c]), 0, self.ranges.get(c, 255), 0, 0, 0))
            if absinfo
            else c
            for c in codes
        ]
        buttons = [ecodes.BTN_TRIGGER, ecodes.BTN_THUMB, ecodes.BTN_BASE]
        return {ecodes.EV_KEY: buttons, ecodes.EV_ABS: abs_caps, ecodes.EV_FF: self.ff_codes}

    def close(self) -> None:
        self.closed = True
        self._check()


class FakeOpener:
    """Opens fake devices by path; a path whose device is unplugged from the bus raises ENOENT."""

    def __init__(self, make: dict[str, Callable[[], FakeG29Device]]) -> None:
        self.make = make
        self.present = set(make)
        self.calls: list[str] = []
        self.opened: list[FakeG29Device] = []

    def __call__(self, path: str) -> FakeG29Device:
        self.calls.append(path)
        if path not in self.present:
            raise FileNotFoundError(errno.ENOENT, "No such file or directory", path)
        device = self.make[path]()
        self.opened.append(device)
        return device


def wheel_on(
    device_factory: Callable[[], FakeG29Device] = FakeG29Device,
    **kwargs: Any,
) -> tuple[G29Wheel, FakeOpener, FakeClock]:
    opener = FakeOpener({"/dev/input/event7": device_factory})
    clock = FakeClock()
    wheel = G29Wheel("/dev/input/event7", opener=opener, clock=clock, **kwargs)
    return wheel, opener, clock


def constant_level(effect: ff.Effect) -> int:
    return int(effect.u.ff_constant_effect.level)


# -- parsing -------------------------------------------------------------------------------------


def test_abi_constants_match_evdev() -> None:
    assert (g29.EV_SYN, g29.EV_ABS) == (ecodes.EV_SYN, ecodes.EV_ABS)
    assert (g29.SYN_REPORT, g29.SYN_DROPPED) == (ecodes.SYN_REPORT, ecodes.SYN_DROPPED)
    assert (g29.ABS_X, g29.ABS_Y, g29.ABS_Z, g29.ABS_RZ) == (
        ecodes.ABS_X,
        ecodes.ABS_Y,
        ecodes.ABS_Z,
        ecodes.ABS_RZ,
    )


def test_steering_sweep_left_to_right() -> None:
    steering = [f.steering for f in frames(recording("steering_sweep"))]
    assert steering[0] == 1.0  # ABS_X 0 is full left, and left is positive
    assert steering[-1] == -1.0
    assert all(a > b or a == b == 0.0 for a, b in itertools.pairwise(steering))
    assert steering[8] == 0.0  # 32768, the centre, inside the deadzone
    assert all(-1.0 <= s <= 1.0 for s in steering)


def test_throttle_press_and_release() -> None:
    out = frames(recording("throttle"))
    throttle = [f.throttle for f in out]
    peak = throttle.index(max(throttle))
    assert throttle[peak] == 1.0
    assert throttle[:peak] == sorted(throttle[:peak])
    assert throttle[peak:] == sorted(throttle[peak:], reverse=True)
    assert throttle[-1] == 0.0  # 255 is released
    assert all(f.steering == 0.0 for f in out)


def test_brake_press() -> None:
    throttle = [f.throttle for f in frames(recording("brake"))]
    assert throttle[-1] == -1.0
    assert all(-1.0 <= t <= 0.0 for t in throttle)
    assert throttle == sorted(throttle, reverse=True)


def test_combined_drive_ignores_clutch_and_buttons() -> None:
    out = frames(recording("drive"))
    assert out[0] == OperatorInput(0.0, 0.0, connected=True)  # clutch in, paddle pressed
    assert out[1] == OperatorInput(0.0, 0.0, connected=True)
    half_throttle = (127 / 255 - 0.02) / 0.98
    assert out[4].throttle == pytest.approx(half_throttle)
    turning = out[8]  # throttle 128, ABS_X 16384: a quarter turn left
    assert turning.throttle == pytest.approx(half_throttle)
    assert turning.steering == pytest.approx((0.5 - 0.02) / 0.98, abs=1e-4)
    braking = out[11]  # brake 64, ABS_X 49152: braking while turning right
    assert braking.throttle == pytest.approx(-(191 / 255 - 0.02) / 0.98)
    assert braking.steering == pytest.approx(-(0.5 - 0.02) / 0.98, abs=1e-4)
    assert out[-1] == OperatorInput(0.0, 0.0, connected=True)


def test_deadzone() -> None:
    def steer(raw: int, deadzone: float) -> float:
        return to_input(G29State(steering=raw), G29Calibration(deadzone=deadzone)).steering

    def pedal(raw: int, deadzone: float) -> float:
        return to_input(G29State(throttle=raw), G29Calibration(deadzone=deadzone)).throttle

    inside = round(32767.5 * (1 - 0.09))  # 9 % of the half-travel left of centre
    assert steer(inside, 0.1) == 0.0
    assert steer(inside, 0.05) == pytest.approx((0.09 - 0.05) / 0.95, abs=1e-4)
    assert steer(0, 0.1) == 1.0
    assert steer(65535, 0.1) == -1.0
    assert pedal(250, 0.1) == 0.0  # pedal noise near rest
    assert pedal(0, 0.1) == 1.0
    assert pedal(250, 0.0) == pytest.approx(5 / 255)


def test_inversion_and_custom_range() -> None:
    inverted = G29Calibration(invert_steering=True)
    assert to_input(G29State(steering=0), inverted).steering == -1.0
    assert to_input(G29State(steering=65535), inverted).steering == 1.0
    narrow = G29Calibration(steering_min=1000, steering_max=64535, pedal_released=250)
    assert to_input(G29State(steering=0), narrow).steering == 1.0  # beyond the range: clamped
    assert to_input(G29State(steering=64535), narrow).steering == -1.0
    assert to_input(G29State(throttle=255, brake=250), narrow).throttle == 0.0
    swapped = G29Calibration(steering_min=65535, steering_max=0)
    assert to_input(G29State(steering=65535), swapped).steering == 1.0


def test_syn_dropped_discards_until_report() -> None:
    state = apply_event(G29State(), ecodes.EV_ABS, ecodes.ABS_X, 0)
    state = apply_event(state, ecodes.EV_SYN, ecodes.SYN_DROPPED, 0)
    state = apply_event(state, ecodes.EV_ABS, ecodes.ABS_X, 65535)
    assert state.steering == 0
    assert state.dropping
    state = apply_event(state, ecodes.EV_SYN, ecodes.SYN_REPORT, 0)
    assert not state.dropping
    assert apply_event(state, ecodes.EV_ABS, ecodes.ABS_X, 65535).steering == 65535


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"deadzone": -0.1}, "deadzone"),
        ({"deadzone": 1.0}, "deadzone"),
        ({"deadzone": float("nan")}, "deadzone"),
        ({"steering_min": 5, "steering_max": 5}, "steering_max"),
        ({"pedal_pressed": 255}, "pedal_pressed"),
        ({"ff_gain": 1.5}, "ff_gain"),
        ({"ff_gain": -0.1}, "ff_gain"),
        ({"ff_max_level": 0}, "ff_max_level"),
        ({"ff_max_level": 40000}, "ff_max_level"),
    ],
)
def test_bad_calibration_names_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ValueError, match=rf"^{field}:"):
        G29Calibration(**kwargs)


def test_bad_reconnect_period() -> None:
    with pytest.raises(ValueError, match=r"^reconnect_s:"):
        wheel_on(reconnect_s=0.0)


def test_ff_level_scaling_and_sign() -> None:
    assert ff_level(0.0, CAL) == 0
    assert ff_level(0.5, CAL) == round(0.5 * 0.6 * 32767)
    assert ff_level(-0.5, CAL) == -round(0.5 * 0.6 * 32767)
    assert ff_level(3.0, CAL) == round(0.6 * 32767)
    assert ff_level(1.0, G29Calibration(ff_gain=1.0)) == 32767
    assert ff_level(-1.0, G29Calibration(ff_gain=1.0)) == -32767
    assert ff_level(1.0, G29Calibration(ff_gain=1.0, ff_max_level=1000)) == 1000
    assert ff_level(0.5, G29Calibration(invert_steering=True)) == -round(0.5 * 0.6 * 32767)
    assert ff_level(float("nan"), CAL) == 0


# -- the wheel at the evdev boundary ---------------------------------------------------------------


def test_open_sets_full_gain_and_uploads_one_effect_with_autocentre_off() -> None:
    wheel, opener, _ = wheel_on()
    device = opener.opened[0]
    assert len(device.uploads) == 1
    effect = device.uploads[0]
    assert effect.type == ecodes.FF_CONSTANT
    assert effect.direction == g29.FF_DIRECTION_LEFT
    assert constant_level(effect) == 0
    assert effect.ff_replay.length == 0
    assert device.writes == [
        (ecodes.EV_FF, ecodes.FF_GAIN, 0xFFFF),
        (ecodes.EV_FF, ecodes.FF_AUTOCENTER, 0),
        (ecodes.EV_FF, effect.id, 1),
    ]
    assert wheel.effect_id == effect.id
    source: InputSource = wheel
    assert source.read(0.0) == OperatorInput(0.0, 0.0, connected=True)


def test_feedback_updates_the_same_effect_by_id() -> None:
    wheel, opener, _ = wheel_on()
    device = opener.opened[0]
    first_id = device.uploads[0].id
    wheel.feedback(0.5)
    wheel.feedback(-0.25)
    wheel.feedback(-0.25)  # unchanged: no upload
    wheel.feedback(2.0)
    levels = [constant_level(e) for e in device.uploads[1:]]
    assert levels == [round(0.3 * 32767), -round(0.15 * 32767), round(0.6 * 32767)]
    assert {e.id for e in device.uploads} == {first_id}
    assert list(device.effects) == [first_id]
    assert all(e.type == ecodes.FF_CONSTANT for e in device.uploads)


def test_close_stops_and_erases_the_effect_once() -> None:
    wheel, opener, _ = wheel_on()
    device = opener.opened[0]
    effect_id = device.uploads[0].id
    wheel.close()
    assert device.writes[-1] == (ecodes.EV_FF, effect_id, 0)
    assert device.erased == [effect_id]
    assert device.closed
    writes = len(device.writes)
    wheel.close()
    wheel.feedback(1.0)
    assert len(device.writes) == writes
    assert len(device.uploads) == 1
    assert device.erased == [effect_id]
    closed = wheel.read(0.0)
    assert not closed.connected
    assert (closed.throttle, closed.steering) == (0.0, 0.0)


def test_context_manager_closes() -> None:
    wheel, opener, _ = wheel_on()
    with wheel:
        pass
    assert opener.opened[0].closed


def test_read_drains_a_recording_through_the_same_parsing() -> None:
    wheel, opener, _ = wheel_on()
    device = opener.opened[0]
    drive = recording("drive")
    device.feed(drive[:17])  # half throttle, two frames into the left turn
    assert wheel.read(0.0) == frames(drive[:17])[-1]
    assert not device.events
    device.feed(drive[17:])
    assert wheel.read(0.01) == OperatorInput(0.0, 0.0, connected=True)
    assert wheel.state.clutch == 255


def test_open_reads_the_axes_already_held() -> None:
    wheel, _, _ = wheel_on(lambda: FakeG29Device(axes={ecodes.ABS_X: 0, ecodes.ABS_Z: 0}))
    assert wheel.read(0.0) == OperatorInput(1.0, 1.0, connected=True)


def test_syn_dropped_resyncs_from_the_device() -> None:
    wheel, opener, _ = wheel_on()
    device = opener.opened[0]
    device.feed([[0, 0, ecodes.EV_ABS, ecodes.ABS_X, 65535], [0, 0, ecodes.EV_SYN, 0, 0]])
    assert wheel.read(0.0).steering == -1.0
    device.events.append(evdev.InputEvent(0, 1, ecodes.EV_SYN, ecodes.SYN_DROPPED, 0))
    device.events.append(evdev.InputEvent(0, 1, ecodes.EV_ABS, ecodes.ABS_Z, 0))  # lost half
    device.axes[ecodes.ABS_X] = 0  # what the kernel holds now
    device.events.append(evdev.InputEvent(0, 2, ecodes.EV_SYN, ecodes.SYN_REPORT, 0))
    command = wheel.read(0.01)
    assert command.steering == 1.0
    assert command.throttle == 0.0


def test_unplug_gives_neutral_then_reconnects_with_a_fresh_effect() -> None:
    wheel, opener, clock = wheel_on(reconnect_s=1.0)
    first = opener.opened[0]
    first.feed(recording("throttle")[:20])
    wheel.feedback(0.5)
    assert wheel.read(0.0).throttle > 0.5

    clock.t = 10.0
    first.unplug()
    opener.present.clear()
    command = wheel.read(10.0)
    assert (command.throttle, command.steering, command.connected) == (0.0, 0.0, False)
    assert command.warning is not None
    assert command.warning.startswith("G29 disconnected:")
    assert "No such device" in command.warning
    assert first.closed
    assert not wheel.connected
    wheel.feedback(0.9)  # no device: nothing to do, nothing raised

    clock.t = 10.5
    assert not wheel.read(10.5).connected
    assert opener.calls == ["/dev/input/event7"]  # not retried before reconnect_s

    clock.t = 11.0
    still_gone = wheel.read(11.0)  # retried, still absent
    assert opener.calls == ["/dev/input/event7"] * 2
    assert not still_gone.connected
    assert still_gone.warning is not None
    assert still_gone.warning.startswith("G29 disconnected:")

    opener.present.add("/dev/input/event7")  # plugged back in
    clock.t = 11.9
    assert not wheel.read(11.9).connected
    clock.t = 12.0
    assert wheel.read(12.0) == OperatorInput(0.0, 0.0, connected=True)
    second = opener.opened[1]
    assert second is not first
    assert len(second.uploads) == 1
    assert second.uploads[0].id == 0  # uploaded afresh, not reused from the old device
    assert second.writes[1] == (ecodes.EV_FF, ecodes.FF_AUTOCENTER, 0)
    wheel.feedback(-0.5)
    assert constant_level(second.uploads[-1]) == -round(0.3 * 32767)
    assert len(first.uploads) == 2


def test_unplug_seen_by_feedback() -> None:
    wheel, opener, _ = wheel_on()
    opener.opened[0].unplug()
    wheel.feedback(0.5)
    command = wheel.read(0.0)
    assert not command.connected
    assert command.warning is not None
    assert command.warning.startswith("G29 disconnected:")


def test_unplug_during_open_is_a_disconnection() -> None:
    def gone() -> FakeG29Device:
        device = FakeG29Device()
        device.unplug()
        return device

    wheel, opener, _ = wheel_on(gone)
    command = wheel.read(0.0)
    assert not command.connected
    assert command.warning == "G29 disconnected: [Errno 19] No such device"
    assert opener.opened[0].closed


def test_found_by_name_among_several(monkeypatch: pytest.MonkeyPatch) -> None:
    names = {
        "/dev/input/event3": "AT Translated Set 2 keyboard",
        "/dev/input/event5": "Logitech USB Receiver Mouse",
        "/dev/input/event7": G29_NAME,
        "/dev/input/event9": G29_NAME,
    }

    def plugged(path: str, name: str) -> Callable[[], FakeG29Device]:
        return lambda: FakeG29Device(path=path, name=name)

    opener = FakeOpener({p: plugged(p, n) for p, n in names.items()})
    opener.present.discard("/dev/input/event1")
    monkeypatch.setattr(
        evdev, "list_devices", lambda: ["/dev/input/event9", *names, "/dev/input/event1"]
    )
    wheel = G29Wheel(opener=opener, clock=FakeClock())
    assert wheel.read(0.0).connected
    chosen = [d for d in opener.opened if not d.closed]
    assert [d.path for d in chosen] == ["/dev/input/event7"]  # the first G29 in path order
    assert all(d.closed for d in opener.opened if d.name != G29_NAME)
    assert "/dev/input/event9" not in opener.calls


def test_not_found_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    opener = FakeOpener({"/dev/input/event3": lambda: FakeG29Device(name="keyboard")})
    monkeypatch.setattr(evdev, "list_devices", lambda: ["/dev/input/event3"])
    clock = FakeClock()
    wheel = G29Wheel(opener=opener, clock=clock)
    command = wheel.read(0.0)
    assert not command.connected
    assert command.warning == f"G29 disconnected: no input device named {G29_NAME!r}"
    assert opener.opened[0].closed


def test_without_ff_constant_the_wheel_still_drives() -> None:
    wheel, opener, _ = wheel_on(lambda: FakeG29Device(ff_codes=()))
    command = wheel.read(0.0)
    assert command.connected
    assert command.warning == "G29 force feedback off: the device has no FF_CONSTANT"
    wheel.feedback(1.0)
    assert opener.opened[0].uploads == []
    assert wheel.effect_id is None


def test_refused_upload_leaves_input_working() -> None:
    refusal = OSError(errno.EBADF, "Bad file descriptor")  # opened read-only
    wheel, opener, _ = wheel_on(lambda: FakeG29Device(refuse_upload=refusal))
    opener.opened[0].feed([[0, 0, ecodes.EV_ABS, ecodes.ABS_RZ, 0], [0, 0, ecodes.EV_SYN, 0, 0]])
    command = wheel.read(0.0)
    assert command.connected
    assert command.throttle == -1.0
    assert command.warning is not None
    assert command.warning.startswith("G29 force feedback off:")
    wheel.feedback(0.5)
    wheel.close()
    assert opener.opened[0].erased == []
    assert opener.opened[0].closed
