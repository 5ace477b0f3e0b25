"""The hand-written command lines' number type: bounds as documented, non-finite refused."""

from __future__ import annotations

import argparse

import pytest

from teleop_runtime.argtypes import bounded_float


def test_bounds_and_their_ends() -> None:
    rate = bounded_float("--rate", 0, 2000)
    assert rate("2000") == 2000.0 and rate("1e-3") == 1e-3
    closed = bounded_float("--rate", 1, 2000, low_open=False)
    assert closed("1") == 1.0
    for parse, bad in ((rate, "0"), (rate, "2000.5"), (closed, "0.99")):
        with pytest.raises(argparse.ArgumentTypeError, match="--rate must be in"):
            parse(bad)


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "soon", ""])
def test_non_finite_or_not_a_number_is_refused_naming_the_option(text: str) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match="--timeout must be"):
        bounded_float("--timeout", 0)(text)
