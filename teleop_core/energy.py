"""Channel energy, port dissipation (passivity observer) and the energy guard.

Discrete time uses the rectangle rule with the loop period on every side, so that a constant-delay
channel stores exactly the energy of the samples in flight and ``E_c >= 0`` holds to rounding
(MATH.md, "The channel and its energy"; Ryu & Hannaford's passivity observer).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.waves import wave_power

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


class PortDissipation:
    """Cumulative energy each port dissipates (never negative for a passive port).

    Operator port: ``x_o·y_o - (u_o²/2 - v_o²/2)``. Vehicle port: ``(v_r²/2 - u_r²/2) - x_r·y_r``.
    """

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.operator = np.zeros(shape)
        self.vehicle = np.zeros(shape)
        self.minimum = np.zeros(shape)

    def reset(self) -> None:
        for a in (self.operator, self.vehicle, self.minimum):
            a[...] = 0.0

    def add(
        self,
        x_o: ArrayLike,
        y_o: ArrayLike,
        u_o: ArrayLike,
        v_o: ArrayLike,
        x_r: ArrayLike,
        y_r: ArrayLike,
        u_r: ArrayLike,
        v_r: ArrayLike,
        dt: float,
    ) -> None:
        self.operator += (np.asarray(x_o) * np.asarray(y_o) - wave_power(u_o, v_o)) * dt
        self.vehicle += (wave_power(v_r, u_r) - np.asarray(x_r) * np.asarray(y_r)) * dt
        np.minimum(self.minimum, np.minimum(self.operator, self.vehicle), out=self.minimum)


class EnergySent:
    """Sender side of the guard: cumulative wave energy sent, ``Σ u²/2 dt``, stamped on samples."""

    def __init__(self, shape: tuple[int, ...]) -> None:
        self.energy = np.zeros(shape)

    def add(self, u: ArrayLike, dt: float) -> Array:
        u = np.asarray(u, dtype=np.float64)
        self.energy += 0.5 * u * u * dt
        return self.energy.copy()


class EnergyGuard:
    """Receiver side: never deliver more wave energy than the sender has sent and we received.

    ``budget`` is the sender's cumulative energy stamped on the newest received sample. A wave
    that would make the delivered total exceed it (a prediction, a hold through a gap, a duplicate)
    is scaled down to what the budget allows, so each direction stays passive under loss, jitter
    and prediction. ``enabled`` is a per-element mask, so the bench can compare both.
    """

    def __init__(self, shape: tuple[int, ...], enabled: ArrayLike = True) -> None:
        self.delivered = np.zeros(shape)
        self.enabled = np.broadcast_to(np.asarray(enabled, dtype=bool), shape).copy()
        self.scaled = np.zeros(shape, dtype=np.int64)
        """How many times each element was scaled down."""

    def deliver(self, v: ArrayLike, budget: ArrayLike, dt: float) -> Array:
        v = np.asarray(v, dtype=np.float64)
        want = 0.5 * v * v * dt
        room = np.maximum(np.asarray(budget, dtype=np.float64) - self.delivered, 0.0)
        over = self.enabled & (want > room * (1.0 + 1e-12) + 1e-15)
        # the common case, in a live tick before its sample leaves (count_nonzero: a quarter of
        # the cost of over.any())
        if not np.count_nonzero(over):
            self.delivered += want
            return v.copy()
        out = np.where(over, np.sign(v) * np.sqrt(2.0 * room / dt), v)
        self.scaled += over
        self.delivered += 0.5 * out * out * dt
        return out
