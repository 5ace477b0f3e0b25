"""Wave variables' definitions and scales (the paper's eq. 2-4, ``MATH.md``).

``x`` is the command (normalized), ``y`` the measured response (m/s or rad/s), ``b > 0`` the wave
impedance of each channel; the functions broadcast. The ports the control law runs, the matched
termination (eq. 8) and the reflecting form (eq. 3/4) solved causally, are
:func:`teleop_core.law.operator_port` and :func:`teleop_core.law.remote_port`; the definitions
here are what their tests check them against.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _f(a: ArrayLike) -> Array:
    return np.asarray(a, dtype=np.float64)


def wave_power(u: ArrayLike, v: ArrayLike) -> Array:
    """Net power into a port from its outgoing wave ``u`` and incoming wave ``v`` (eq. 2)."""
    u, v = _f(u), _f(v)
    return 0.5 * (u * u - v * v)


def reflecting_waves_operator(x_o: ArrayLike, y_o: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Eq. 3: ``u_o = beta x_o + alpha y_o``, ``v_o = -beta x_o + alpha y_o``."""
    x_o, y_o, b = _f(x_o), _f(y_o), _f(b)
    alpha, beta = 1.0 / np.sqrt(2.0 * b), np.sqrt(b / 2.0)
    return beta * x_o + alpha * y_o, -beta * x_o + alpha * y_o


def reflecting_waves_remote(x_r: ArrayLike, y_r: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Eq. 4: ``u_r = -beta x_r + alpha y_r``, ``v_r = beta x_r + alpha y_r``."""
    x_r, y_r, b = _f(x_r), _f(y_r), _f(b)
    alpha, beta = 1.0 / np.sqrt(2.0 * b), np.sqrt(b / 2.0)
    return -beta * x_r + alpha * y_r, beta * x_r + alpha * y_r


def command_from_wave(v_r: ArrayLike, b: ArrayLike, matched: ArrayLike) -> Array:
    """The operator command a forward wave carries when the vehicle is at rest.

    Matched: ``u_o = sqrt(b/2) x_o``. Reflecting: ``u_o = sqrt(2b) x_o + v_o`` with ``v_o = 0``.
    Used to express a vehicle-side prediction of ``v_r`` in command units.
    """
    v_r, b = _f(v_r), _f(b)
    return np.where(np.asarray(matched, dtype=bool), v_r / np.sqrt(b / 2.0), v_r / np.sqrt(2.0 * b))


def wave_from_command(x: ArrayLike, b: ArrayLike, matched: ArrayLike) -> Array:
    """Inverse of :func:`command_from_wave` (the command's scale in wave units)."""
    x, b = _f(x), _f(b)
    return np.where(np.asarray(matched, dtype=bool), x * np.sqrt(b / 2.0), x * np.sqrt(2.0 * b))
