"""Smith predictor at the operator (eq. 9, 10).

    v_o(t) = u_r(t - tau_b) + yhat(t) - yhat(t - rtt)
    y_o(t) = (b/2) x_o(t) + sqrt(b/2) v_o(t)

``yhat`` is the wave ``u_r`` that a model of the remote side (vehicle port, servo, vehicle) sends
when driven by ``u_o`` with no delay. ``rtt`` is the **measured** round trip of the received
sample: its back delay plus the forward delay the vehicle reported for the operator sample it was
acting on, so the model output subtracted is exactly the one the received ``u_r`` corresponds to.
The history is time-stamped by loop step and long enough for the largest round trip allowed;
lookups interpolate linearly between steps. The model's parameters are separate from the
vehicle's so that mismatch can be studied.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from teleop_core.vehicle import Vehicle, VehicleBatch, VehicleState
from teleop_core.waves import remote_port

Array = NDArray[np.float64]


class SmithPredictor:
    """Model-based prediction of the remote wave for ``B`` operators, 2 channels each.

    Args:
        model: the remote side's model parameters.
        b: wave impedance ``(B, 2)``.
        matched: ``(B,)`` mask, matched (eq. 8) or reflecting encoder of the remote port.
        integrating: ``(B,)`` mask, servo kind of the model vehicle (as the real one).
        dt: loop period, s.
        history_s: longest round trip that can be compensated, s.
    """

    def __init__(
        self,
        model: VehicleBatch,
        b: ArrayLike,
        matched: ArrayLike,
        integrating: ArrayLike,
        dt: float,
        history_s: float,
    ) -> None:
        if dt <= 0 or history_s < 0:
            raise ValueError("require dt > 0 and history_s >= 0")
        batch = len(model)
        self.vehicle = Vehicle(model, integrating)
        self.b = np.broadcast_to(np.asarray(b, dtype=np.float64), (batch, 2)).copy()
        self.matched = np.broadcast_to(np.asarray(matched, dtype=bool), (batch,))[:, None].copy()
        self.dt = dt
        self.size = int(np.ceil(history_s / dt)) + 2
        self._history = np.zeros((self.size, batch, 2))
        self._cols = np.arange(batch)
        self._last_u = np.zeros((batch, 2))
        self.step = 0
        self._settled_at = 0
        self.current = self._model_wave()
        self._rest = self.current.copy()
        self._history[0] = self.current

    def reset(self) -> None:
        self.vehicle.reset()
        self._history[...] = 0.0
        self._last_u[...] = 0.0
        self.step = 0
        self._settled_at = 0
        self.current = self._model_wave()
        self._rest = self.current.copy()
        self._history[0] = self.current

    def model_output(self) -> Array:
        """The model vehicle's response now, ``(B, 2)`` [speed, yaw rate]: what the operator's
        prediction says the car is doing."""
        return self.vehicle.output()

    def settle(self, y: ArrayLike) -> None:
        """Put the model at rest at the measured response ``y`` ``(B, 2)`` [speed, yaw rate]
        with a history that has always been so: switching the predictor on while the car moves
        then changes nothing until the command does (bumpless)."""
        y = np.asarray(y, dtype=np.float64)
        p = self.vehicle.params
        speed = y[:, 0]
        moving = np.abs(speed) > 1e-6
        steer = np.where(
            moving, np.arctan(y[:, 1] * p.wheelbase_m / np.where(moving, speed, 1.0)), 0.0
        )
        steer = np.minimum(np.maximum(steer, -p.max_steer_rad), p.max_steer_rad)
        setpoint = np.stack([speed, steer / p.max_steer_rad], axis=-1)
        self.vehicle.state = VehicleState(setpoint, speed.copy(), steer)
        self._last_u = np.zeros_like(self._last_u)
        self.current = self._model_wave()
        self._history[...] = self.current
        self._rest = self.current.copy()
        self._settled_at = self.step

    def _model_wave(self) -> Array:
        # The reflecting port feeds v_r through; the model uses the previous u_o for it (one
        # step of lag) to stay causal, since u_o(t) itself depends on yhat(t).
        _, u_r = remote_port(self._last_u, self.vehicle.output(), self.b, self.matched)
        return u_r

    def delayed(self, age_s: ArrayLike) -> Array:
        """``yhat(t - age)``: ``(B, 2)``; NaN ages (nothing received yet) and ages before the start
        (or the last :meth:`settle`) give the model's rest value then."""
        # Few array operations: this runs in the station's tick before its command leaves.
        steps = np.asarray(age_s, dtype=np.float64) / self.dt
        # NaN fails both comparisons; -inf fails the second, +inf the first
        known = (steps <= self.step - self._settled_at) & (steps > -np.inf)
        n_known = np.count_nonzero(known)  # not known.any(): a quarter of its cost
        if not n_known:
            return self._rest.copy()
        every = n_known == known.size
        if not every:
            steps = np.where(known, steps, 0.0)
        # minimum/maximum, not np.clip: the same values at a fraction of the call's cost
        steps = np.minimum(np.maximum(steps, 0.0), float(min(self.step, self.size - 1)))
        lo = steps.astype(np.int64)  # steps >= 0: truncation is the floor
        frac = (steps - lo)[:, None]
        i0 = (self.step - lo) % self.size
        # i0 - 1 is (step - lo - 1) % size, with -1 the last row
        val = (1.0 - frac) * self._history[i0, self._cols] + frac * self._history[
            i0 - 1, self._cols
        ]
        return val if every else np.where(known[:, None], val, self._rest)

    def correct(self, v_received: ArrayLike, rtt_s: ArrayLike) -> Array:
        """Eq. 9: the predicted incoming wave ``v_o`` for this step."""
        return np.asarray(v_received, dtype=np.float64) + self.current - self.delayed(rtt_s)

    def advance(self, u_o: ArrayLike) -> None:
        """Feed this step's outgoing wave to the model and move to the next step."""
        u = np.asarray(u_o, dtype=np.float64)
        x_r, _ = remote_port(u, self.vehicle.output(), self.b, self.matched)
        self.vehicle.step(x_r, self.dt)
        self._last_u = u.copy()
        self.step += 1
        self.current = self._model_wave()
        self._history[self.step % self.size] = self.current
