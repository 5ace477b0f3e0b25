"""Wave transforms: power identity, the law's causal port solutions, port dissipation
(MATH.md)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from teleop_core.law import operator_port, remote_port
from teleop_core.waves import (
    command_from_wave,
    reflecting_waves_operator,
    reflecting_waves_remote,
    wave_from_command,
    wave_power,
)


def operator_matched(x: float, v: float, b: float) -> tuple[float, float]:
    return operator_port(x, v, b, True)  # type: ignore[no-any-return]


def operator_reflecting(x: float, v: float, b: float) -> tuple[float, float]:
    return operator_port(x, v, b, False)  # type: ignore[no-any-return]


def remote_matched(v: float, y: float, b: float) -> tuple[float, float]:
    return remote_port(v, y, b, True)  # type: ignore[no-any-return]


def remote_reflecting(v: float, y: float, b: float) -> tuple[float, float]:
    return remote_port(v, y, b, False)  # type: ignore[no-any-return]


num = st.floats(-50, 50, allow_nan=False)
imp = st.floats(0.01, 100, allow_nan=False)


@given(num, num, imp)
def test_power_identity_eq2_operator(x: float, y: float, b: float) -> None:
    u, v = reflecting_waves_operator(x, y, b)
    assert np.isclose(wave_power(u, v), x * y, rtol=1e-9, atol=1e-9)


@given(num, num, imp)
def test_power_identity_eq2_remote(x: float, y: float, b: float) -> None:
    u, v = reflecting_waves_remote(x, y, b)
    assert np.isclose(wave_power(u, v), -x * y, rtol=1e-9, atol=1e-9)


@given(num, num, imp)
def test_reflecting_operator_solves_eq3(x: float, v: float, b: float) -> None:
    y, u = operator_reflecting(x, v, b)
    u3, v3 = reflecting_waves_operator(x, y, b)
    assert np.allclose([u3, v3], [u, v], rtol=1e-9, atol=1e-7)


@given(num, num, imp)
def test_reflecting_remote_solves_eq4(v: float, y: float, b: float) -> None:
    x, u = remote_reflecting(v, y, b)
    u4, v4 = reflecting_waves_remote(x, y, b)
    assert np.allclose([u4, v4], [u, v], rtol=1e-9, atol=1e-7)


@given(num, num, imp)
def test_matched_operator_port_dissipates(x: float, v: float, b: float) -> None:
    y, u = operator_matched(x, v, b)
    dissipated = x * y - wave_power(u, v)
    expected = 0.5 * (np.sqrt(b / 2) * x + v) ** 2
    assert np.isclose(dissipated, expected, rtol=1e-9, atol=1e-7)
    assert dissipated >= -1e-9


@given(num, num, imp)
def test_matched_remote_port_dissipates(v: float, y: float, b: float) -> None:
    x, u = remote_matched(v, y, b)
    dissipated = wave_power(v, u) - x * y
    expected = 0.5 * (v - y / np.sqrt(2 * b)) ** 2
    assert np.isclose(dissipated, expected, rtol=1e-9, atol=1e-7)
    assert dissipated >= -1e-9


def test_eq8_as_printed() -> None:
    b = 7.5
    y, u = operator_matched(1.0, 0.0, b)
    assert u == np.sqrt(b / 2) and y == b / 2
    x, u = remote_matched(np.sqrt(b / 2), 0.0, b)
    assert np.isclose(x, 0.5) and u == 0.0
    x, _ = remote_matched(0.0, 2 * b, b)
    assert np.isclose(x, -1.0)  # the -y_r/(2b) sign kept as printed


def test_proportional_vehicle_reaches_a_third() -> None:
    """MATH.md: with eq. 8 and y_r = K x_r (K = b) the car reaches x_o/(2 + K/b) of full speed."""
    b = k = 7.5
    y = 0.0
    for _ in range(200):
        x_r, _ = remote_matched(np.sqrt(b / 2) * 1.0, y, b)
        y = float(k * x_r)
    assert np.isclose(y / b, 1 / 3, rtol=1e-6)


@given(num, imp, st.booleans())
def test_command_wave_roundtrip(x: float, b: float, matched: bool) -> None:
    assert np.isclose(command_from_wave(wave_from_command(x, b, matched), b, matched), x, atol=1e-9)
