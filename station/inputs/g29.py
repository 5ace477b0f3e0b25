"""Logitech G29 wheel and pedals through Linux evdev, with constant-force feedback.

Two layers, as in a pure transition function beside a thin stateful adapter:

- Pure parsing: :class:`G29State` holds the last raw value of each axis, :func:`apply_event` folds
  one evdev event ``(type, code, value)`` into it and :func:`to_input` maps it through a
  :class:`G29Calibration` to an :class:`OperatorInput`. :func:`ff_level` maps a torque request to
  the effect level. None of them imports evdev; recorded sequences and the live device go through
  the same code.
- :class:`G29Wheel`, the :class:`~station.inputs.base.InputSource` at the evdev boundary: finds
  and opens the device, drains its events without blocking, drives one ``FF_CONSTANT`` effect and
  survives the wheel being unplugged and plugged back.

Axes (hid-lg4ff, G29 in native mode): steering ``ABS_X`` 0..65535 with 0 at full left; pedals
``ABS_Z`` throttle, ``ABS_RZ`` brake and ``ABS_Y`` clutch, 255 released and 0 fully pressed. The
clutch is tracked but not part of the command. See ``docs/g29.md``.
"""

from __future__ import annotations

import contextlib
import errno
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol

from station.inputs.base import OperatorInput
from station.inputs.g29_identity import COMBINE_PEDALS_PARAM, g29_refusal
from teleop_runtime.closing import ClosesOnExit

if TYPE_CHECKING:
    from evdev import ff

G29_NAME = "Logitech G29 Driving Force Racing Wheel"
"""The name the kernel's hid-logitech driver gives the wheel in native mode."""

# Linux input ABI (linux/input-event-codes.h), fixed by the kernel; here so that parsing needs no
# evdev import. A test checks them against evdev.ecodes.
EV_SYN = 0x00
EV_ABS = 0x03
SYN_REPORT = 0
SYN_DROPPED = 3
ABS_X = 0x00
ABS_Y = 0x01
ABS_Z = 0x02
ABS_RZ = 0x05

FF_GAIN_FULL = 0xFFFF
"""``FF_GAIN`` is 0..0xFFFF: the device-wide scale of every effect."""

INT16_MAX = 0x7FFF
"""Largest magnitude of an ``ff_constant_effect.level`` (a signed 16-bit field)."""

FF_DIRECTION_LEFT = 0x4000
"""Effect direction 90°: linux/input.h encodes 0x0000 down, 0x4000 left, 0x8000 up, 0xC000 right,
and a positive level pulls toward the direction, so a positive level pulls the wheel left."""

MAX_EVENTS_PER_READ = 4096
"""Bound on the events one :meth:`G29Wheel.read` drains, so a flooding device cannot stall the
loop; what is left is read at the next tick."""


@dataclass(frozen=True)
class G29Calibration:
    """How raw G29 values map to commands and how torque maps to the effect level.

    ``deadzone`` is a fraction of each axis's travel (steering: around the centre; pedals: from the
    released end) that reads as zero; outside it the axis is rescaled so it still reaches ±1.
    ``steering_min``/``steering_max`` are the raw ``ABS_X`` values at full left/right (swap them,
    or set ``invert_steering``, for a wheel that reports the other way). ``pedal_released`` and
    ``pedal_pressed`` are the raw pedal values at rest and fully down. ``invert_steering`` flips
    the steering sign and, with it, the force feedback sign. ``ff_gain`` in [0, 1] scales a torque
    request of 1 to that fraction of ``ff_max_level`` (1..32767, the effect level at full force).
    """

    deadzone: float = 0.02
    steering_min: int = 0
    steering_max: int = 65535
    pedal_released: int = 255
    pedal_pressed: int = 0
    invert_steering: bool = False
    ff_gain: float = 0.6
    ff_max_level: int = INT16_MAX

    def __post_init__(self) -> None:
        if not (math.isfinite(self.deadzone) and 0.0 <= self.deadzone < 1.0):
            raise ValueError(f"deadzone: require 0 <= deadzone < 1, got {self.deadzone!r}")
        if self.steering_min == self.steering_max:
            raise ValueError(
                f"steering_max: require steering_max != steering_min, got {self.steering_max!r}"
            )
        if self.pedal_released == self.pedal_pressed:
            raise ValueError(
                f"pedal_pressed: require pedal_pressed != pedal_released, "
                f"got {self.pedal_pressed!r}"
            )
        if not (math.isfinite(self.ff_gain) and 0.0 <= self.ff_gain <= 1.0):
            raise ValueError(f"ff_gain: require 0 <= ff_gain <= 1, got {self.ff_gain!r}")
        if not 1 <= self.ff_max_level <= INT16_MAX:
            raise ValueError(
                f"ff_max_level: require 1 <= ff_max_level <= 32767, got {self.ff_max_level!r}"
            )


@dataclass(frozen=True)
class G29State:
    """The last raw value of each axis; ``None`` until the axis has reported (reads as neutral).

    ``dropping`` is set by ``SYN_DROPPED`` (the kernel's buffer overflowed): events are ignored
    until the next ``SYN_REPORT``, after which the adapter re-reads the axes from the device.
    """

    steering: int | None = None
    throttle: int | None = None
    brake: int | None = None
    clutch: int | None = None
    dropping: bool = False


def apply_event(state: G29State, ev_type: int, code: int, value: int) -> G29State:
    """Fold one evdev event into the state; events other than the four axes are ignored."""
    if ev_type == EV_SYN:
        if code == SYN_DROPPED:
            return replace(state, dropping=True)
        if code == SYN_REPORT and state.dropping:
            return replace(state, dropping=False)
        return state
    if state.dropping or ev_type != EV_ABS:
        return state
    if code == ABS_X:
        return replace(state, steering=int(value))
    if code == ABS_Z:
        return replace(state, throttle=int(value))
    if code == ABS_RZ:
        return replace(state, brake=int(value))
    if code == ABS_Y:
        return replace(state, clutch=int(value))
    return state


def _deadzone(x: float, deadzone: float) -> float:
    """Zero inside ``|x| <= deadzone``, rescaled outside so that ±1 stays ±1."""
    magnitude = abs(x)
    if magnitude <= deadzone:
        return 0.0
    return math.copysign((magnitude - deadzone) / (1.0 - deadzone), x)


def steering_of(raw: int | None, cal: G29Calibration) -> float:
    """Raw ``ABS_X`` to steering in [-1, 1], positive left: ``steering_min`` (full left) is +1."""
    if raw is None:
        return 0.0
    right = 2.0 * (raw - cal.steering_min) / (cal.steering_max - cal.steering_min) - 1.0
    steering = -min(1.0, max(-1.0, right))
    if cal.invert_steering:
        steering = -steering
    return _deadzone(steering, cal.deadzone)


def pedal_of(raw: int | None, cal: G29Calibration) -> float:
    """Raw pedal value to travel in [0, 1]: 0 released, 1 fully pressed."""
    if raw is None:
        return 0.0
    travel = (cal.pedal_released - raw) / (cal.pedal_released - cal.pedal_pressed)
    return _deadzone(min(1.0, max(0.0, travel)), cal.deadzone)


def to_input(state: G29State, cal: G29Calibration) -> OperatorInput:
    """The command for a state: throttle travel minus brake travel, and the steering."""
    throttle = pedal_of(state.throttle, cal) - pedal_of(state.brake, cal)
    steering = steering_of(state.steering, cal)
    return OperatorInput(throttle=throttle, steering=steering, connected=True)


def ff_level(torque: float, cal: G29Calibration) -> int:
    """``ff_constant_effect.level`` for a torque request in [-1, 1] (positive pulls left).

    The request is clamped to [-1, 1] and scaled by ``ff_gain * ff_max_level``; the clamp keeps the
    value inside the effect's own output range and is not a safety limit (the wheel's motor and
    driver bound the real torque). A non-finite request gives no force.
    """
    if not math.isfinite(torque):
        return 0
    request = min(1.0, max(-1.0, torque))
    if cal.invert_steering:
        request = -request
    level = round(request * cal.ff_gain * cal.ff_max_level)
    return min(cal.ff_max_level, max(-cal.ff_max_level, level))


class G29Event(Protocol):
    """What ``read_one`` returns: an ``evdev.InputEvent`` or anything with these fields."""

    @property
    def type(self) -> int: ...

    @property
    def code(self) -> int: ...

    @property
    def value(self) -> int: ...


class G29Device(Protocol):
    """The part of ``evdev.InputDevice`` the wheel uses; tests put a fake here."""

    @property
    def name(self) -> str: ...

    @property
    def path(self) -> str | bytes: ...

    @property
    def info(self) -> Any: ...

    def read_one(self) -> G29Event | None: ...

    def write(self, etype: int, code: int, value: int) -> Any: ...

    def upload_effect(self, effect: ff.Effect) -> int: ...

    def erase_effect(self, ff_id: int) -> None: ...

    def capabilities(
        self, verbose: Literal[False] = False, absinfo: bool = True
    ) -> Mapping[int, Sequence[Any]]: ...

    def close(self) -> None: ...


def _evdev_open(path: str) -> G29Device:
    import evdev

    return evdev.InputDevice(path)


def _constant_effect() -> ff.Effect:
    from evdev import ecodes, ff

    constant = ff.Constant(level=0, ff_envelope=ff.Envelope(0, 0, 0, 0))
    return ff.Effect(
        type=ecodes.FF_CONSTANT,
        id=-1,
        direction=FF_DIRECTION_LEFT,
        ff_trigger=ff.Trigger(0, 0),
        # length 0 plays until stopped
        ff_replay=ff.Replay(length=0, delay=0),
        u=ff.EffectType(ff_constant_effect=constant),
    )


class G29Wheel(ClosesOnExit):
    """The G29 as an :class:`~station.inputs.base.InputSource`.

    Opens ``device_path``, or the first of ``evdev.list_devices()`` whose name is ``name``, through
    ``opener`` (default ``evdev.InputDevice``, which opens non-blocking), and uses it only if
    :func:`~station.inputs.g29_identity.g29_refusal` finds nothing wrong (USB id, axis ranges,
    separate pedals); a refused device is closed and reported like an absent one, with the fix
    in the warning. ``read`` drains the pending events with ``read_one()`` until it returns
    ``None`` (no thread: the loop's own tick does the reading, and a non-blocking descriptor
    never waits). On open, the device's ``FF_GAIN`` is set to full, auto-centre is turned off
    and one ``FF_CONSTANT`` effect at level 0 is uploaded and played; ``feedback`` updates that
    effect in place by its id, at most one upload per call and none when the level is unchanged.

    Any ``OSError`` from the device (unplugging raises ``ENODEV``) makes the command neutral with
    ``connected=False`` and a ``"G29 disconnected: ..."`` warning, closes the device and retries
    opening from ``read`` once every ``reconnect_s`` by the injected ``clock``, never sleeping; a
    reconnected wheel gets a fresh effect. A wheel that opens but refuses force feedback for any
    other reason (no ``FF_CONSTANT``, device opened read-only) is used without it, with a warning.

    Not thread-safe: call ``read``, ``feedback`` and ``close`` from one thread.
    """

    disarm_on_disconnect = True
    """Unplugged while armed, the station disarms (``station.operator``): re-arm explicitly."""

    def __init__(
        self,
        device_path: str | None = None,
        name: str = G29_NAME,
        calibration: G29Calibration | None = None,
        opener: Callable[[str], G29Device] = _evdev_open,
        clock: Callable[[], float] = time.monotonic,
        reconnect_s: float = 1.0,
        combine_pedals_param: Path | None = COMBINE_PEDALS_PARAM,
    ) -> None:
        if not (math.isfinite(reconnect_s) and reconnect_s > 0):
            raise ValueError(f"reconnect_s: require reconnect_s > 0, got {reconnect_s!r}")
        self.name = name
        self.device_path = device_path
        self.calibration = calibration if calibration is not None else G29Calibration()
        self.reconnect_s = reconnect_s
        self.combine_pedals_param = combine_pedals_param
        """hid-logitech's ``combine_pedals`` in sysfs (None: do not look)."""
        self._opener = opener
        self._clock = clock
        self._device: G29Device | None = None
        self._effect: ff.Effect | None = None
        self._effect_id = -1
        self._level = 0
        self._state = G29State()
        self._warning: str | None = None
        self._ff_warning: str | None = None
        self._next_attempt_s = 0.0
        self._closed = False
        self._open()

    @property
    def connected(self) -> bool:
        return self._device is not None

    @property
    def state(self) -> G29State:
        """The raw axis values last read (all ``None`` while disconnected)."""
        return self._state

    @property
    def effect_id(self) -> int | None:
        """The kernel's id of the force feedback effect, ``None`` without one."""
        return self._effect_id if self._effect is not None else None

    def read(self, now_s: float) -> OperatorInput:
        """The latest command; ``now_s`` is unused (reconnection runs on the injected clock)."""
        if self._closed:
            return OperatorInput(0.0, 0.0, connected=False, warning="G29 closed")
        if self._device is None and self._clock() >= self._next_attempt_s:
            self._open()
        device = self._device
        if device is None:
            return OperatorInput(0.0, 0.0, connected=False, warning=self._warning)
        try:
            for _ in range(MAX_EVENTS_PER_READ):
                event = device.read_one()
                if event is None:
                    break
                dropping = self._state.dropping
                self._state = apply_event(self._state, event.type, event.code, event.value)
                if dropping and not self._state.dropping:
                    self._state = self._axes_now(device)
        except OSError as exc:
            self._lose(exc)
            return OperatorInput(0.0, 0.0, connected=False, warning=self._warning)
        return replace(to_input(self._state, self.calibration), warning=self._ff_warning)

    def feedback(self, torque: float) -> None:
        """Set the constant force to ``torque`` in [-1, 1], positive pulling left (see ff_level)."""
        device, effect = self._device, self._effect
        if device is None or effect is None:
            return
        level = ff_level(torque, self.calibration)
        if level == self._level:
            return
        effect.u.ff_constant_effect.level = level
        effect.id = self._effect_id
        try:
            device.upload_effect(effect)
        except OSError as exc:
            self._lose(exc)
            return
        self._level = level

    def close(self) -> None:
        """Stop and erase the effect and close the device; later calls do nothing."""
        if self._closed:
            return
        self._closed = True
        device, self._device = self._device, None
        if device is None:
            return
        try:
            if self._effect is not None:
                from evdev import ecodes

                device.write(ecodes.EV_FF, self._effect_id, 0)
                device.erase_effect(self._effect_id)
        except OSError:
            pass
        finally:
            self._effect = None
            _close_quietly(device)

    def _open(self) -> None:
        self._next_attempt_s = self._clock() + self.reconnect_s
        try:
            device = self._find()
        except OSError as exc:
            self._warning = f"G29 disconnected: {exc}"
            return
        if device is None:
            self._warning = f"G29 disconnected: no input device named {self.name!r}"
            return
        try:
            refusal = g29_refusal(
                int(device.info.vendor),
                int(device.info.product),
                device.capabilities(verbose=False, absinfo=True),
                self.combine_pedals_param,
            )
        except OSError as exc:
            _close_quietly(device)
            self._warning = f"G29 disconnected: {exc}"
            return
        if refusal is not None:
            _close_quietly(device)
            self._warning = f"G29 refused: {refusal}"
            return
        try:
            self._state = self._axes_now(device)
            self._start_feedback(device)
        except OSError as exc:
            _close_quietly(device)
            self._state = G29State()
            self._warning = f"G29 disconnected: {exc}"
            return
        self._device = device
        self._warning = None

    def _find(self) -> G29Device | None:
        if self.device_path is not None:
            return self._opener(self.device_path)
        import evdev

        for path in sorted(evdev.list_devices()):
            try:
                device = self._opener(path)
            except OSError:
                continue
            if device.name == self.name:
                return device
            _close_quietly(device)
        return None

    def _axes_now(self, device: G29Device) -> G29State:
        """The axes' current values from the device's absinfo (``EVIOCGABS``)."""
        state = G29State()
        for entry in device.capabilities(verbose=False, absinfo=True).get(EV_ABS, ()):
            if isinstance(entry, tuple) and len(entry) == 2:
                code, info = entry
                state = apply_event(state, EV_ABS, code, int(info.value))
        return state

    def _start_feedback(self, device: G29Device) -> None:
        """Auto-centre off, one constant effect at level 0 uploaded and playing.

        ``ENODEV`` propagates (the wheel is gone); any other refusal leaves the wheel usable as an
        input without force feedback.
        """
        from evdev import ecodes

        self._effect = None
        self._level = 0
        self._ff_warning = None
        if ecodes.FF_CONSTANT not in device.capabilities(verbose=False).get(ecodes.EV_FF, ()):
            self._ff_warning = "G29 force feedback off: the device has no FF_CONSTANT"
            return
        effect = _constant_effect()
        try:
            # the device-wide gain at full, so that a level means the same force every time
            # (another program may have left it lower); ff_gain scales the levels instead
            device.write(ecodes.EV_FF, ecodes.FF_GAIN, FF_GAIN_FULL)
            device.write(ecodes.EV_FF, ecodes.FF_AUTOCENTER, 0)
            effect_id = device.upload_effect(effect)
            device.write(ecodes.EV_FF, effect_id, 1)
        except OSError as exc:
            if exc.errno == errno.ENODEV:
                raise
            self._ff_warning = f"G29 force feedback off: {exc}"
            return
        self._effect = effect
        self._effect_id = effect_id

    def _lose(self, exc: OSError) -> None:
        device, self._device = self._device, None
        self._effect = None
        self._state = G29State()
        self._warning = f"G29 disconnected: {exc}"
        self._next_attempt_s = self._clock() + self.reconnect_s
        if device is not None:
            _close_quietly(device)


def _close_quietly(device: G29Device) -> None:
    with contextlib.suppress(OSError):
        device.close()
