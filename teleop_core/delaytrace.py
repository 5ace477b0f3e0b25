"""Time-varying one-way delays for the bench: ramps and traces (one column of delays in seconds
at a fixed rate), and a synthetic cellular-like trace.

The synthetic model (documented, seeded): a base delay, an AR(1) jitter around it (a radio
link's queueing), and a two-state Gilbert-Elliott chain whose "bad" state (a handover or a
fade, entered rarely, left after a few hundred milliseconds on average) adds a large extra delay
that rises and falls over a few samples. The numbers are typical of LTE teleoperation
measurements: 40-80 ms one way in the good state, spikes to 300-600 ms.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from teleop_core import params

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CellularModel:
    """Parameters of :func:`cellular_trace`; times in s, probabilities per sample."""

    base_s: float = 0.06
    jitter_s: float = 0.012
    """Standard deviation of the AR(1) jitter."""
    correlation: float = 0.9
    """AR(1) coefficient per sample."""
    p_bad: float = 0.01
    """Probability per sample of entering the bad state."""
    p_good: float = 0.1
    """Probability per sample of leaving it."""
    bad_extra_s: float = 0.35
    """Mean extra delay in the bad state."""
    smoothing: float = 0.3
    """How fast the extra delay follows the state, per sample (a spike rises and falls)."""


def cellular_trace(
    seconds: float, rate_hz: float, seed: int, model: CellularModel | None = None
) -> Array:
    """One-way delays (s) every ``1/rate_hz`` for ``seconds``, within the parameter table's
    bounds."""
    m = model or CellularModel()
    rng = np.random.default_rng(seed)
    n = round(seconds * rate_hz)
    out = np.empty(n)
    ar, extra, bad = 0.0, 0.0, False
    noise = np.sqrt(1.0 - m.correlation**2) * m.jitter_s
    for k in range(n):
        ar = m.correlation * ar + noise * rng.standard_normal()
        bad = (rng.random() >= m.p_good) if bad else (rng.random() < m.p_bad)
        target = m.bad_extra_s * (0.5 + rng.random()) if bad else 0.0
        extra += m.smoothing * (target - extra)
        out[k] = m.base_s + ar + extra
    upper = params.DELAY_S.upper
    return np.clip(out, 0.0, upper)


def ramp(from_s: float, to_s: float, start_s: float, over_s: float, rate_hz: float) -> Array:
    """A delay held at ``from_s`` until ``start_s``, then linear to ``to_s`` over ``over_s``
    (held there after), sampled at ``rate_hz`` until the ramp ends."""
    t = np.arange(round((start_s + over_s) * rate_hz) + 1) / rate_hz
    if over_s > 0:
        frac = np.clip((t - start_s) / over_s, 0.0, 1.0)
    else:
        frac = (t >= start_s).astype(np.float64)
    out: Array = from_s + (to_s - from_s) * frac
    return out


def read_trace(path: Path) -> Array:
    """A trace file: one delay in seconds per line (``#`` comments and blank lines allowed).
    Raises ValueError naming the line for anything that is not a delay within the bounds."""
    values = []
    for no, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            v = float(text)
        except ValueError:
            raise ValueError(f"{path.name}:{no}: not a number: {text!r}") from None
        if not params.DELAY_S.ok(v):
            raise ValueError(f"{path.name}:{no}: require a delay {params.DELAY_S.bounds_text()}")
        values.append(v)
    if not values:
        raise ValueError(f"{path.name}: no delays")
    return np.array(values)


def write_trace(path: Path, delays: Array, rate_hz: float, about: str) -> None:
    header = f"# one-way delay, s, every {1 / rate_hz:g} s: {about}\n"
    path.write_text(header + "\n".join(f"{d:.4f}" for d in delays) + "\n", encoding="utf-8")
