"""Which passivity layer a mode gets by default, and the energy tank's size (MATH.md, "Smith
predictor at the operator"; docs/math.md, "Passive predictors").

The predictors deliver waves that did not come through the channel, so in predictor modes the
receiver of each direction runs a bounded energy tank (:func:`teleop_core.law._tank`): it fills
with what the sender reports sent, empties by what is delivered, and holds at most its
capacity, which is also its initial level ``E0``. The energy generated is then at most ``E0`` per
channel and direction, whatever the link does. The capacity covers one round trip of half
command: before anything has come back the Smith model's prediction is all the operator end
delivers, and the half-full command is the bench's and an operator's typical one.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.modes import Mode

TANK_COMMAND = 0.5
"""The command (normalized) whose wave power the tank holds for a round trip."""
TANK_MARGIN_S = 0.1
"""Added to the round trip: the first samples' own transport and a few periods."""


def guard_by_default(mode: Mode) -> bool:
    """Predictor modes get the passivity layer unless a case or the operator switches it off."""
    return mode.uses_smith or mode.uses_vehicle_predictor


def tank_capacity(b: ArrayLike, round_trip_s: ArrayLike, pedal: ArrayLike) -> NDArray[np.float64]:
    """Capacity (= initial level) per channel: the matched wave's power at
    :data:`TANK_COMMAND` of the device, ``b (TANK_COMMAND p)²/4`` with ``p`` the device
    command's scale into the port's command (``pedal``, :func:`teleop_core.law.pedal_scale`:
    ``v_max / b`` on the speed channel of the matched wave modes), over the round trip plus
    :data:`TANK_MARGIN_S`. ``b`` and ``pedal`` ``(..., 2)``, ``round_trip_s`` ``(...)``."""
    b = np.asarray(b, dtype=np.float64)
    x = TANK_COMMAND * np.asarray(pedal, dtype=np.float64)
    rtt = np.asarray(round_trip_s, dtype=np.float64)[..., None]
    cap: NDArray[np.float64] = b * x**2 / 4.0 * (rtt + TANK_MARGIN_S)
    return cap
