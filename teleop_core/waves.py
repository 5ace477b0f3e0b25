"""Wave transforms between power variables (x, y) and wave variables (u, v).

Notation and equation numbers follow the paper and ``MATH.md``: ``x`` is the command (normalized),
``y`` the measured response (m/s or rad/s), ``b > 0`` the wave impedance of each channel. All
functions broadcast: ``x``, ``y``, ``v`` and ``b`` may be ``(B, 2)`` arrays or anything that
broadcasts against them.

Two encoders:

* **matched** termination (eq. 8, the default): no reflections, each port dissipates;
* **reflecting** form (eq. 3/4) solved causally: lossless ports that re-emit what they receive.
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


def operator_matched(x_o: ArrayLike, v_o: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Operator port, matched termination (eq. 8). Returns ``(y_o, u_o)``.

    ``u_o = sqrt(b/2) x_o`` and ``y_o = (b/2) x_o + sqrt(b/2) v_o``.
    """
    x_o, v_o, b = _f(x_o), _f(v_o), _f(b)
    beta = np.sqrt(b / 2.0)
    return 0.5 * b * x_o + beta * v_o, beta * x_o


def remote_matched(v_r: ArrayLike, y_r: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Vehicle port, matched termination (eq. 8). Returns ``(x_r, u_r)``.

    ``u_r = y_r / sqrt(2b)`` and ``x_r = -y_r/(2b) + v_r/sqrt(2b)``.
    """
    v_r, y_r, b = _f(v_r), _f(y_r), _f(b)
    inv = 1.0 / np.sqrt(2.0 * b)
    return -y_r / (2.0 * b) + inv * v_r, inv * y_r


def operator_reflecting(x_o: ArrayLike, v_o: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Operator port, eq. 3 solved for the known ``x_o`` and ``v_o``. Returns ``(y_o, u_o)``.

    ``y_o = b x_o + sqrt(2b) v_o`` and ``u_o = sqrt(2b) x_o + v_o``.
    """
    x_o, v_o, b = _f(x_o), _f(v_o), _f(b)
    k = np.sqrt(2.0 * b)
    return b * x_o + k * v_o, k * x_o + v_o


def remote_reflecting(v_r: ArrayLike, y_r: ArrayLike, b: ArrayLike) -> tuple[Array, Array]:
    """Vehicle port, eq. 4 solved for the known ``v_r`` and ``y_r``. Returns ``(x_r, u_r)``.

    ``x_r = sqrt(2/b) v_r - y_r/b`` and ``u_r = -v_r + sqrt(2/b) y_r``.
    """
    v_r, y_r, b = _f(v_r), _f(y_r), _f(b)
    k = np.sqrt(2.0 / b)
    return k * v_r - y_r / b, -v_r + k * y_r


def operator_port(
    x_o: ArrayLike, v_o: ArrayLike, b: ArrayLike, matched: ArrayLike
) -> tuple[Array, Array]:
    """Operator port of either encoder; ``matched`` is a boolean mask broadcasting like ``b``,
    or one ``bool`` for all (then only that encoder is computed: a live tick's case)."""
    if matched is True or matched is False:
        return operator_matched(x_o, v_o, b) if matched else operator_reflecting(x_o, v_o, b)
    ym, um = operator_matched(x_o, v_o, b)
    yr, ur = operator_reflecting(x_o, v_o, b)
    m = np.asarray(matched, dtype=bool)
    return np.where(m, ym, yr), np.where(m, um, ur)


def remote_port(
    v_r: ArrayLike, y_r: ArrayLike, b: ArrayLike, matched: ArrayLike
) -> tuple[Array, Array]:
    """Vehicle port of either encoder; ``matched`` is a boolean mask broadcasting like ``b``,
    or one ``bool`` for all (then only that encoder is computed: a live tick's case)."""
    if matched is True or matched is False:
        return remote_matched(v_r, y_r, b) if matched else remote_reflecting(v_r, y_r, b)
    xm, um = remote_matched(v_r, y_r, b)
    xr, ur = remote_reflecting(v_r, y_r, b)
    m = np.asarray(matched, dtype=bool)
    return np.where(m, xm, xr), np.where(m, um, ur)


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
