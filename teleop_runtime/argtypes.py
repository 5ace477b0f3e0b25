"""argparse value types for the hand-written command lines (the benches, ``teleop-demo``): a bad
value exits 2 with argparse's message, naming the option and the bounds."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def bounded_float(
    name: str, low: float, high: float = math.inf, *, low_open: bool = True
) -> Callable[[str], float]:
    """A finite number in ``(low, high]`` (``[low, high]`` with ``low_open=False``)."""
    left = "(" if low_open else "["
    bounds = f"{left}{low:g}, {high:g}]" if math.isfinite(high) else None

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        above = v > low if low_open else v >= low
        if not (math.isfinite(v) and above and v <= high):
            want = f"in {bounds}" if bounds else f"{'>' if low_open else '>='} {low:g} and finite"
            raise argparse.ArgumentTypeError(f"{name} must be {want}, got {text!r}")
        return v

    return parse
