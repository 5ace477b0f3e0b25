"""Fault injection for one direction of the link, on the receiver's clock (pure: time and the
random generator are passed in).

A :class:`FaultModel` holds the faults active on one direction and is consulted by
:class:`teleop_core.livelink.LiveLink` for every sample it receives. :meth:`FaultModel.apply`
returns the extra delays of the copies to put in flight: none (the sample is dropped), one, or
two (duplicated). The faults, each until its ``until_s`` (receiver clock; ``inf``: until cleared):

``outage``
    every sample is dropped.
``burst_loss``
    Gilbert–Elliott two-state channel (Gilbert 1960, Elliott 1963): per sample the state moves
    good -> bad with probability ``p_enter`` and bad -> good with ``p_exit``, then the sample is
    lost with ``loss_bad`` in the bad state and ``loss_good`` in the good one. Mean burst length
    ``1 / p_exit`` samples; long-run loss ``(p_enter·loss_bad + p_exit·loss_good) / (p_enter +
    p_exit)``.
``duplicate``
    with ``probability`` the sample arrives twice (the receiver must drop the copy).
``reorder``
    with ``probability`` the sample gets an extra delay uniform in ``(0, delay_s]``, so newer
    samples overtake it (the receiver must drop it as stale).
``delay_step``
    ``delay_s`` on top of the configured delay, applied at once (not through LiveLink's slew
    ramp), so the delay really steps.
``clock_offset``
    ``offset_s`` added to the stamps this side sends (its clock reads that much later); not a
    per-sample fault, read with :meth:`FaultModel.clock_offset_s`.

Faults draw from their own generator, so adding one never changes the link's own jitter and loss
draws. Several faults of one kind combine: drops if any drops, extra delays add.

:class:`FaultConfig` is the JSON message on key ``faults`` that carries the forward direction's
faults from the station to the vehicle (``docs/vehicle_agent.md``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

import numpy as np

from teleop_core.wire import (
    JSON_SCHEMA,
    WireError,
    _integer,
    _load_object,
    _num,
    _string,
    _vehicle,
)

MAX_FAULT_DELAY_S = 5.0
"""Largest extra delay (reorder, delay step) a fault may add, s."""
MAX_CLOCK_OFFSET_S = 3600.0
MAX_FAULTS = 32
"""Most faults active at once on one direction."""
FAULT_LEASE_S = 3.0
"""The vehicle forgets the station's faults when it has not heard them for this long, s (the
station re-publishes them every ``config_publish_s``): a station that dies never leaves a fault
behind."""


class FaultKind(StrEnum):
    OUTAGE = "outage"
    BURST_LOSS = "burst_loss"
    DUPLICATE = "duplicate"
    REORDER = "reorder"
    DELAY_STEP = "delay_step"
    CLOCK_OFFSET = "clock_offset"


def _unit(name: str, v: float, upper_open: bool = False) -> None:
    if not math.isfinite(v) or v < 0 or v > 1 or (upper_open and v == 1):
        raise ValueError(f"require 0 <= {name} {'<' if upper_open else '<='} 1, got {v!r}")


@dataclass(frozen=True)
class Fault:
    """One fault on one direction. Unused parameters keep their defaults."""

    id: int
    kind: FaultKind
    until_s: float = math.inf
    """End, receiver clock, s (``inf``: until cleared)."""
    p_enter: float = 0.0
    p_exit: float = 1.0
    loss_bad: float = 1.0
    loss_good: float = 0.0
    probability: float = 0.0
    """Duplicate or reorder: fraction of samples affected."""
    delay_s: float = 0.0
    """Delay step, or reorder's largest extra delay, s."""
    offset_s: float = 0.0
    """Clock offset, s."""

    def __post_init__(self) -> None:
        if isinstance(self.id, bool) or not isinstance(self.id, int) or not 0 <= self.id < 1 << 32:
            raise ValueError(f"require id in [0, 2**32), got {self.id!r}")
        FaultKind(self.kind)
        if math.isnan(self.until_s):
            raise ValueError("require until_s not NaN")
        for name in ("p_enter", "p_exit", "loss_bad", "loss_good", "probability"):
            _unit(name, getattr(self, name))
        if self.kind is FaultKind.BURST_LOSS and self.p_exit == 0:
            raise ValueError("require p_exit > 0 (a burst must be able to end)")
        if not math.isfinite(self.delay_s) or not 0 <= self.delay_s <= MAX_FAULT_DELAY_S:
            raise ValueError(f"require 0 <= delay_s <= {MAX_FAULT_DELAY_S}, got {self.delay_s!r}")
        if self.kind is FaultKind.REORDER and self.delay_s == 0:
            raise ValueError("require delay_s > 0 to reorder")
        if not math.isfinite(self.offset_s) or abs(self.offset_s) > MAX_CLOCK_OFFSET_S:
            raise ValueError(f"require |offset_s| <= {MAX_CLOCK_OFFSET_S}, got {self.offset_s!r}")


@dataclass
class FaultCounters:
    """Samples each kind of fault acted on (what was injected)."""

    outage: int = 0
    burst_loss: int = 0
    duplicate: int = 0
    reorder: int = 0
    delay_step: int = 0

    def as_dict(self) -> dict[str, int]:
        # the names once, not dataclasses.fields() per call: it builds its tuple from a
        # generator (a resized tuple), and the vehicle calls this with every status message,
        # which filled CPython's free list of 5-tuples by one per call for minutes
        return {name: getattr(self, name) for name in _COUNTER_NAMES}


_COUNTER_NAMES = tuple(f.name for f in fields(FaultCounters))


@dataclass
class FaultModel:
    """The faults active on one direction (module docstring)."""

    rng: np.random.Generator
    faults: dict[int, Fault] = field(default_factory=dict)
    counters: FaultCounters = field(default_factory=FaultCounters)
    _bad: dict[int, bool] = field(default_factory=dict)

    def set(self, faults: Iterable[Fault]) -> None:
        """Replace the active faults (a Gilbert–Elliott fault kept by id keeps its state)."""
        new = {f.id: f for f in faults}
        if len(new) > MAX_FAULTS:
            raise ValueError(f"require at most {MAX_FAULTS} faults")
        self.faults = new
        self._bad = {i: b for i, b in self._bad.items() if i in new}

    def clear(self) -> None:
        self.set(())

    def active(self, now_s: float) -> list[Fault]:
        """The faults still active at ``now_s`` (expired ones are forgotten)."""
        if any(f.until_s <= now_s for f in self.faults.values()):
            self.set(f for f in self.faults.values() if f.until_s > now_s)
        return list(self.faults.values())

    def clock_offset_s(self, now_s: float) -> float:
        if not self.faults:  # the usual case, asked every loop tick
            return 0.0
        return sum(f.offset_s for f in self.active(now_s) if f.kind is FaultKind.CLOCK_OFFSET)

    def apply(self, now_s: float) -> list[float]:
        """The extra delays (s) of the copies of one sample received at ``now_s``: ``[]`` drops
        it, two entries duplicate it."""
        if not self.faults:
            return [0.0]
        dropped = False
        extra = 0.0
        duplicate = False
        rng, c = self.rng, self.counters
        for f in self.active(now_s):
            k = f.kind
            if k is FaultKind.OUTAGE:
                dropped = True
                c.outage += 1
            elif k is FaultKind.BURST_LOSS:
                bad = self._bad.get(f.id, False)
                bad = float(rng.random()) >= f.p_exit if bad else float(rng.random()) < f.p_enter
                self._bad[f.id] = bad
                if float(rng.random()) < (f.loss_bad if bad else f.loss_good):
                    dropped = True
                    c.burst_loss += 1
            elif k is FaultKind.DUPLICATE:
                if float(rng.random()) < f.probability:
                    duplicate = True
            elif k is FaultKind.REORDER:
                if float(rng.random()) < f.probability:
                    extra += f.delay_s * (1.0 - float(rng.random()))
                    c.reorder += 1
            elif k is FaultKind.DELAY_STEP:
                extra += f.delay_s
                c.delay_step += 1
        if dropped:
            return []
        if duplicate:
            c.duplicate += 1
            return [extra, extra]
        return [extra]


# the wire message -------------------------------------------------------------------------

_ENTRY_KEYS = {
    "id", "kind", "remaining_s", "p_enter", "p_exit", "loss_bad", "loss_good", "probability",
    "delay_s", "offset_s",
}  # fmt: skip


@dataclass(frozen=True)
class FaultConfig:
    """Station -> vehicle on key ``faults`` (JSON): the forward direction's faults and the
    vehicle side's clock offset, re-published with the link configuration.

    ``{"schema": 1, "vehicle_id": "car0", "version": 4, "faults": [{"id": 1, "kind": "outage",
    "remaining_s": 2.0, "p_enter": 0.0, "p_exit": 1.0, "loss_bad": 1.0, "loss_good": 0.0,
    "probability": 0.0, "delay_s": 0.0, "offset_s": 0.0}]}``

    Every entry has every key; ``remaining_s`` (null: until cleared) counts from when the vehicle
    first hears the fault's ``id``, on its own clock, so the two clocks need not agree. A fault
    missing from a later message ends; the vehicle also drops them all after
    :data:`FAULT_LEASE_S` without a message.
    """

    vehicle_id: str
    version: int
    faults: tuple[tuple[Fault, float | None], ...] = ()
    """Each fault (its ``until_s`` unused) with its remaining time, s (None: until cleared)."""

    def to_json(self) -> bytes:
        entries = []
        for f, remaining in self.faults:
            d: dict[str, Any] = {k: getattr(f, k) for k in _ENTRY_KEYS - {"remaining_s"}}
            d["kind"] = str(f.kind)
            d["remaining_s"] = remaining
            entries.append(d)
        return json.dumps(
            {
                "schema": JSON_SCHEMA,
                "vehicle_id": self.vehicle_id,
                "version": self.version,
                "faults": entries,
            }
        ).encode()

    @staticmethod
    def from_json(data: bytes | str, vehicle_id: str | None = None) -> FaultConfig:
        """Parse and validate; raises :class:`teleop_core.wire.WireError`. Unknown keys are
        malformed."""
        w = "fault config"
        obj = _load_object(data, w)
        if set(obj) != {"schema", "vehicle_id", "version", "faults"}:
            raise WireError("malformed", f"{w}: wrong keys {sorted(obj)}")
        entries = obj["faults"]
        if not isinstance(entries, list) or len(entries) > MAX_FAULTS:
            raise WireError("malformed", f"{w}: faults must be a list of at most {MAX_FAULTS}")
        out = []
        for e in entries:
            if not isinstance(e, dict) or set(e) != _ENTRY_KEYS:
                raise WireError("malformed", f"{w}: each fault needs exactly {sorted(_ENTRY_KEYS)}")
            remaining = e["remaining_s"]
            if remaining is not None:
                remaining = _num(e, "remaining_s", w)
                if remaining < 0:
                    raise WireError("malformed", f"{w}: remaining_s must be >= 0")
            try:
                kind = FaultKind(_string(e, "kind", w))
                fault = Fault(
                    id=_integer(e, "id", w),
                    kind=kind,
                    **{k: _num(e, k, w) for k in _ENTRY_KEYS - {"id", "kind", "remaining_s"}},
                )
            except WireError:
                raise
            except ValueError as exc:
                raise WireError("malformed", f"{w}: {exc}") from None
            out.append((fault, remaining))
        if len({f.id for f, _ in out}) != len(out):
            raise WireError("malformed", f"{w}: duplicate fault ids")
        return FaultConfig(
            vehicle_id=_vehicle(obj, w, vehicle_id),
            version=_integer(obj, "version", w),
            faults=tuple(out),
        )
