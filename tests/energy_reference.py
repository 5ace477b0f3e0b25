"""Reference energy sums for the tests: a channel's stored energy and a sender's stamped energy,
written out independently of the control law (which keeps its own in ``teleop_core.law``).

Discrete time uses the rectangle rule with the loop period on every side, so that a constant-delay
channel stores exactly the energy of the samples in flight and ``E_c >= 0`` holds to rounding
(MATH.md, "The channel and its energy"; Ryu & Hannaford's passivity observer).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


class ChannelEnergy:
    """Energy stored in the two-port channel, ``E_c = ∫ psi dt`` with
    ``psi = (u_o²/2 - v_o²/2) + (u_r²/2 - v_r²/2)``: the net power into the channel at the
    operator end plus that at the vehicle end.

    :meth:`add` takes the power into the channel at the operator end (waves:
    ``wave_power(u_o, v_o)``; raw: ``x_o·y_o``) and the power out of it at the vehicle end
    (waves: ``wave_power(v_r, u_r)``; raw: ``x_r·y_r``).
    """

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.energy = np.zeros(shape)
        self.minimum = np.zeros(shape)

    def reset(self) -> None:
        self.energy[...] = 0.0
        self.minimum[...] = 0.0

    def add(self, p_in_operator: ArrayLike, p_out_vehicle: ArrayLike, dt: float) -> None:
        """Add one step: power into the channel at the operator end, power out at the vehicle."""
        self.energy += (np.asarray(p_in_operator) - np.asarray(p_out_vehicle)) * dt
        np.minimum(self.minimum, self.energy, out=self.minimum)


class EnergySent:
    """Sender side of the guard: cumulative wave energy sent, ``Σ u²/2 dt``, stamped on samples."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.energy = np.zeros(shape)

    def add(self, u: ArrayLike, dt: float) -> Array:
        u = np.asarray(u, dtype=np.float64)
        self.energy += 0.5 * u * u * dt
        return self.energy.copy()
