"""Whether an input device is a G29 this station can trust, before any of its values is read.

Matching by name is not enough: in PS4 mode a G29 keeps the same name but is another USB device
(046d:c260) whose axes are 8-bit, so a centred wheel (128 of 255) read on the 0..65535 scale is
almost full left. And with hid-logitech's ``combine_pedals`` parameter set, throttle and brake
share one axis and the brake byte is pinned at 127: one pedal reads half pressed. So a device is
used only if

* its USB id is 046d:c24f (the G29 in PS3 mode, the mode hid-lg4ff drives natively),
* ``ABS_X`` spans 0..65535 and each of ``ABS_Z``, ``ABS_RZ``, ``ABS_Y`` spans 0..255,
* the brake does not sit at exactly 127 when opened, and the kernel's ``combine_pedals``
  parameter (where sysfs shows it) is 0.

Otherwise :func:`g29_refusal` says which mode or setting to change (``docs/g29.md``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

LOGITECH = 0x046D
G29_PS3 = 0xC24F
"""The G29's product id in PS3 mode (hid-lg4ff: ``USB_DEVICE_ID_LOGITECH_G29_WHEEL``)."""
G29_PS4 = 0xC260
"""The same wheel with its mode switch on PS4."""

ABS_X, ABS_Y, ABS_Z, ABS_RZ = 0x00, 0x01, 0x02, 0x05
EV_ABS = 0x03
RANGES: Mapping[int, tuple[str, int, int]] = {
    ABS_X: ("steering ABS_X", 0, 65535),
    ABS_Z: ("throttle ABS_Z", 0, 255),
    ABS_RZ: ("brake ABS_RZ", 0, 255),
    ABS_Y: ("clutch ABS_Y", 0, 255),
}
COMBINED_BRAKE = 0x7F
"""What hid-lg4ff writes into the brake byte when ``combine_pedals`` is on."""
COMBINE_PEDALS_PARAM = Path("/sys/module/hid_logitech/parameters/combine_pedals")

FIX_COMBINE = (
    "the pedals are combined into one axis (hid_logitech's combine_pedals is on): turn it off "
    "with `echo 0 | sudo tee /sys/module/hid_logitech/parameters/combine_pedals` (or "
    "`options hid_logitech combine_pedals=0` in /etc/modprobe.d/) and plug the wheel in again"
)


def _absinfo(capabilities: Mapping[int, Sequence[Any]]) -> dict[int, Any]:
    out = {}
    for entry in capabilities.get(EV_ABS, ()):
        if isinstance(entry, tuple) and len(entry) == 2:
            out[int(entry[0])] = entry[1]
    return out


def g29_refusal(
    vendor: int,
    product: int,
    capabilities: Mapping[int, Sequence[Any]],
    combine_pedals_param: Path | None = COMBINE_PEDALS_PARAM,
) -> str | None:
    """Why the device must not be used (the fix included), or None for a PS3-mode G29 with
    separate pedals. ``capabilities`` is ``InputDevice.capabilities(absinfo=True)``."""
    ident = f"{vendor:04x}:{product:04x}"
    if vendor == LOGITECH and product == G29_PS4:
        return (
            f"the G29 is in PS4 mode ({ident}, 8-bit axes): set the mode switch next to the "
            "wheel's paddles to PS3 and plug it in again"
        )
    if (vendor, product) != (LOGITECH, G29_PS3):
        return (
            f"device {ident} is not a G29 in PS3 mode (046d:c24f): use a G29 with its mode "
            "switch on PS3, or the browser input for other wheels"
        )
    info = _absinfo(capabilities)
    for code, (name, lo, hi) in RANGES.items():
        axis = info.get(code)
        if axis is None:
            return f"the device has no {name} axis: not a G29 in PS3 mode"
        if (int(axis.min), int(axis.max)) != (lo, hi):
            return (
                f"{name} spans {axis.min}..{axis.max}, not {lo}..{hi}: set the wheel's mode "
                "switch to PS3, plug it in again, and check that no other driver (a "
                "user-space tool) reconfigured it"
            )
    if combine_pedals_param is not None:
        try:
            if combine_pedals_param.read_text().strip() not in ("0", "N"):
                return FIX_COMBINE
        except OSError:
            pass  # no such parameter on this kernel
    if int(info[ABS_RZ].value) == COMBINED_BRAKE:
        return f"the brake reads exactly {COMBINED_BRAKE} with the wheel just opened: {FIX_COMBINE}"
    return None
