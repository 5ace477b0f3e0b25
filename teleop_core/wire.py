"""Wire format between the station and the vehicle agent (versioned; pure: ``struct`` and ``json``).

Control traffic is compact little-endian binary. Every binary message starts with the header

    magic  b"TW"  (2 bytes)
    version       uint8   = :data:`WIRE_VERSION`
    kind          uint8   (:class:`Kind`)
    id_len        uint8   1..32
    vehicle_id    id_len bytes, ASCII, validated by :func:`teleop_core.keys.validate_vehicle_id`

followed by the body of its kind (field tables in ``docs/vehicle_agent.md`` and on each class).
Configuration and status are JSON (:class:`LinkConfig`, :class:`Status`) with a ``schema`` field.

Decoding never trusts its input: anything malformed (short, long, bad magic, unknown kind or flag
bits, non-finite numbers where finite ones are required, ``b <= 0``, an unknown mode), a different
version, or a different vehicle id than expected raises :class:`WireError` (a ValueError) whose
``reason`` says which, so receivers can drop and count without catching anything else.

Clocks: every ``*_stamp_s`` is the *sender's* monotonic clock in seconds. The station sends its
current estimate of ``clock_offset_s = vehicle_clock - station_clock`` (from the ``time``
queryable and :mod:`teleop_core.clocksync`) with every command, so the vehicle maps a command's
stamp to its own clock as ``stamp_s + clock_offset_s``. ``0.0`` is right when both run on one
machine (the monotonic clock is system-wide); the station should send its best estimate otherwise.
"""

from __future__ import annotations

import dataclasses
import json
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum, IntEnum, IntFlag
from typing import Any, Literal, TypeVar

from teleop_core import params
from teleop_core.keys import validate_vehicle_id
from teleop_core.modes import (
    PREDICTOR_DEFAULT,
    STEERING_PREDICTOR_DEFAULT,
    Encoder,
    Mode,
    Predictor,
)
from teleop_core.track import Track, parse_track_csv

WIRE_VERSION = 2
"""Version byte of the binary messages; bump on any layout change."""
JSON_SCHEMA = 1
"""``schema`` field of the JSON messages."""
MAGIC = b"TW"
MAX_DELAY_S = params.DELAY_S.upper
"""Largest one-way delay a :class:`LinkConfig` may ask for, s."""
MAX_JITTER_S = params.JITTER_S.upper
"""Largest jitter (standard deviation of the extra per-sample delay) it may ask for, s."""

Reason = Literal["malformed", "version", "vehicle"]


class WireError(ValueError):
    """A message that must be dropped. ``reason``: ``"malformed"``, ``"version"`` (a well-formed
    header of another version) or ``"vehicle"`` (addressed to or sent by another vehicle)."""

    def __init__(self, reason: Reason, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason: Reason = reason


class Kind(IntEnum):
    """Binary message kind (header byte 3)."""

    COMMAND = 1
    FEEDBACK = 2
    TIME = 3
    VIDEO = 4


class CommandFlags(IntFlag):
    """Flags of :class:`OperatorCommand`.

    ``ARM``: the operator's arm switch is on (level; a command without it disarms the vehicle).
    ``ESTOP``: emergency stop (level; latches on the vehicle as soon as it is received).
    ``ARM_PULSE``: the operator pressed *arm* (edge; the only thing that clears a latched e-stop or
    watchdog trip, and only if sent after the latch; send it on a few consecutive commands, about
    0.1 s, so one lost packet does not swallow it, and never automatically).
    """

    NONE = 0
    ARM = 1
    ESTOP = 2
    ARM_PULSE = 4


class FeedbackFlags(IntFlag):
    """Flags of :class:`VehicleFeedback`: the vehicle's safety state, and ``HAS_ACK`` when the
    ``ack_*`` and ``forward_delay_s`` fields refer to a received command."""

    NONE = 0
    ARMED = 1
    ESTOP = 2
    WATCHDOG = 4
    HAS_ACK = 8


_COMMAND_FLAG_BITS = int(CommandFlags.ARM | CommandFlags.ESTOP | CommandFlags.ARM_PULSE)
_FEEDBACK_FLAG_BITS = int(
    FeedbackFlags.ARMED | FeedbackFlags.ESTOP | FeedbackFlags.WATCHDOG | FeedbackFlags.HAS_ACK
)


_ARM, _ESTOP, _ARM_PULSE = (
    int(f) for f in (CommandFlags.ARM, CommandFlags.ESTOP, CommandFlags.ARM_PULSE)
)
_ARMED, _ESTOPPED, _WATCHDOG, _HAS_ACK = (
    int(f)
    for f in (
        FeedbackFlags.ARMED,
        FeedbackFlags.ESTOP,
        FeedbackFlags.WATCHDOG,
        FeedbackFlags.HAS_ACK,
    )
)
"""The flags' bits as ints, for the properties that test them: a member's ``.value`` is an
enum descriptor lookup, several times the cost of the test itself."""


def _member(enum: type[Enum], value: object) -> None:
    """Refuse a value that is not one of ``enum``'s (a member already is: no lookup, which is
    most of a message's validation time otherwise)."""
    if type(value) is not enum:
        enum(value)


MODE_CODES: dict[Mode, int] = {m: i for i, m in enumerate(Mode)}
"""``Mode`` <-> uint8, in the enum's declaration order (raw=0, wave=1, wave+smith=2, wave+mj=3,
wave+predictors=4)."""
ENCODER_CODES: dict[Encoder, int] = {e: i for i, e in enumerate(Encoder)}
"""``Encoder`` <-> uint8: matched=0, reflecting=1."""
_MODES = {i: m for m, i in MODE_CODES.items()}
_ENCODERS = {i: e for e, i in ENCODER_CODES.items()}

_HEADER = struct.Struct("<2sBBB")
_TIME = struct.Struct("<d")

Pair = tuple[float, float]


def _finite(name: str, *values: float) -> None:
    # the common case first, in one call per field: every message is checked on both ends
    try:
        if all(map(math.isfinite, values)):
            return
    except TypeError:
        pass
    bad = next(v for v in values if not isinstance(v, int | float) or not math.isfinite(v))
    raise ValueError(f"require finite {name}, got {bad!r}")


def _pair(name: str, value: Pair) -> None:
    if len(value) != 2:
        raise ValueError(f"require two values for {name}")
    _finite(name, *value)


def _uint(name: str, value: int, bits: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 1 << bits:
        raise ValueError(f"require {name} in [0, 2**{bits}), got {value!r}")


def _b(b: Pair) -> None:
    _pair("b", b)
    if not (params.B_SPEED.ok(b[0]) and params.B_STEERING.ok(b[1])):
        raise ValueError(
            f"require b {params.B_SPEED.bounds_text()} (speed) and "
            f"{params.B_STEERING.bounds_text()} (steering), got {b!r}"
        )


@dataclass(frozen=True)
class OperatorCommand:
    """Station -> vehicle, one per operator tick, on key ``command``.

    Binary body after the header (little-endian, 79 bytes):

    ==================  =========  ===========================================================
    field               type       meaning
    ==================  =========  ===========================================================
    session             uint32     random id of this station run (!= 0); a new session resets
                                   the vehicle's receiver (sequence numbers) but never a latch
    seq                 uint64     +1 per command of the session
    stamp_s             float64    station monotonic clock when sent, s
    clock_offset_s      float64    station's estimate of vehicle_clock - station_clock, s
    u_o[2]              float64    wave ``u_o`` per channel; in ``raw`` mode the command ``x_o``
    energy[2]           float64    cumulative ``Σ u_o²/2 dt`` sent this session (energy guard)
    mode                uint8      :data:`MODE_CODES`
    encoder             uint8      :data:`ENCODER_CODES`
    b[2]                float64    wave impedance per channel (> 0) ``u_o`` was encoded with
    flags               uint8      :class:`CommandFlags`
    ==================  =========  ===========================================================
    """

    vehicle_id: str
    session: int
    seq: int
    stamp_s: float
    clock_offset_s: float
    u_o: Pair
    energy: Pair
    mode: Mode
    encoder: Encoder
    b: Pair
    flags: CommandFlags = CommandFlags.NONE

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        _uint("session", self.session, 32)
        if self.session == 0:
            raise ValueError("require session != 0")
        _uint("seq", self.seq, 64)
        _finite("stamp_s", self.stamp_s)
        _finite("clock_offset_s", self.clock_offset_s)
        _pair("u_o", self.u_o)
        _pair("energy", self.energy)
        if min(self.energy) < 0:
            raise ValueError("require energy >= 0")
        _b(self.b)
        _member(Mode, self.mode)
        _member(Encoder, self.encoder)
        if int(self.flags) & ~_COMMAND_FLAG_BITS:
            raise ValueError(f"unknown command flags {int(self.flags):#x}")

    @property
    def armed_request(self) -> bool:
        return int(self.flags) & _ARM != 0

    @property
    def estop(self) -> bool:
        return int(self.flags) & _ESTOP != 0

    @property
    def arm_pulse(self) -> bool:
        return int(self.flags) & _ARM_PULSE != 0


@dataclass(frozen=True)
class VehicleFeedback:
    """Vehicle -> station, one per vehicle tick, on key ``feedback``.

    Binary body after the header (little-endian, 179 bytes):

    ==================  =========  ===========================================================
    field               type       meaning
    ==================  =========  ===========================================================
    session             uint32     session of the command acted on (0 before the first)
    seq                 uint64     +1 per vehicle tick since the agent started
    stamp_s             float64    vehicle monotonic clock at the tick, s
    u_r[2]              float64    wave ``u_r`` per channel; in ``raw`` mode ``y_r``
    y_r[2]              float64    measured speed m/s, yaw rate rad/s
    energy[2]           float64    cumulative ``Σ u_r²/2 dt`` sent since start (energy guard)
    ack_seq             uint64     seq of the command the vehicle acted on this tick
    ack_stamp_s         float64    that command's ``stamp_s`` (station clock): round trip for
                                   the Smith predictor = station_now - ack_stamp_s; NaN if none
    forward_delay_s     float64    measured age of that command at this tick, s; NaN if none
    mode, encoder       uint8 x2   the mode and encoder the vehicle applied this tick
    config_version      uint32     version of the last :class:`LinkConfig` applied
    flags               uint8      :class:`FeedbackFlags`
    x_r[2]              float64    command that reached the actuators (port output), normalized
    v_r[2]              float64    wave the port used (after prediction and energy guard); raw
                                   mode: ``x_o``
    energy_received[2]  float64    cumulative ``Σ v²/2 dt`` of the wave as the channel delivered
                                   it (held sample, before prediction), wave modes only
    energy_delivered[2] float64    cumulative ``Σ v_r²/2 dt`` into the port, wave modes only
    dissipation[2]      float64    cumulative vehicle port dissipation
                                   ``Σ ((v_r² - u_r²)/2 - x_r·y_r) dt``, wave modes only
    ==================  =========  ===========================================================

    With the station's own sums, ``energy - energy_received`` (vehicle end of the channel) and
    ``energy - energy_delivered`` (vehicle terminal) close the passivity observer's balance.
    """

    vehicle_id: str
    session: int
    seq: int
    stamp_s: float
    u_r: Pair
    y_r: Pair
    energy: Pair
    ack_seq: int
    ack_stamp_s: float
    forward_delay_s: float
    mode: Mode
    encoder: Encoder
    config_version: int
    flags: FeedbackFlags = FeedbackFlags.NONE
    x_r: Pair = (0.0, 0.0)
    v_r: Pair = (0.0, 0.0)
    energy_received: Pair = (0.0, 0.0)
    energy_delivered: Pair = (0.0, 0.0)
    dissipation: Pair = (0.0, 0.0)
    termination: Pair = (0.0, 0.0)
    """``∫ x_r y_r dt``: the energy into the vehicle termination (servo and car), per channel."""

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        _pair("x_r", self.x_r)
        _pair("v_r", self.v_r)
        _pair("energy_received", self.energy_received)
        _pair("energy_delivered", self.energy_delivered)
        _pair("dissipation", self.dissipation)
        if min(self.energy_received) < 0 or min(self.energy_delivered) < 0:
            raise ValueError("require energy_received, energy_delivered >= 0")
        _uint("session", self.session, 32)
        _uint("seq", self.seq, 64)
        _uint("ack_seq", self.ack_seq, 64)
        _uint("config_version", self.config_version, 32)
        _finite("stamp_s", self.stamp_s)
        _pair("u_r", self.u_r)
        _pair("y_r", self.y_r)
        _pair("energy", self.energy)
        if min(self.energy) < 0:
            raise ValueError("require energy >= 0")
        _member(Mode, self.mode)
        _member(Encoder, self.encoder)
        if int(self.flags) & ~_FEEDBACK_FLAG_BITS:
            raise ValueError(f"unknown feedback flags {int(self.flags):#x}")
        if self.has_ack:
            _finite("ack_stamp_s", self.ack_stamp_s)
            _finite("forward_delay_s", self.forward_delay_s)
        elif not (math.isnan(self.ack_stamp_s) and math.isnan(self.forward_delay_s)):
            raise ValueError("require NaN ack_stamp_s and forward_delay_s without HAS_ACK")

    @property
    def has_ack(self) -> bool:
        return int(self.flags) & _HAS_ACK != 0

    @property
    def armed(self) -> bool:
        return int(self.flags) & _ARMED != 0

    @property
    def estop(self) -> bool:
        return int(self.flags) & _ESTOPPED != 0

    @property
    def watchdog_tripped(self) -> bool:
        return int(self.flags) & _WATCHDOG != 0


@dataclass(frozen=True)
class TimeReply:
    """The vehicle's answer to a query on ``time``: its monotonic clock when it answered.

    Body: ``stamp_s`` float64 (8 bytes). The querier records ``t_send`` before ``session.get`` and
    ``t_recv`` when the reply arrives, and feeds ``(t_send, stamp_s, t_recv)`` to
    :class:`teleop_core.clocksync.ClockSync`. The query's payload is ignored.
    """

    vehicle_id: str
    stamp_s: float

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        _finite("stamp_s", self.stamp_s)


Message = OperatorCommand | VehicleFeedback | TimeReply
M = TypeVar("M", OperatorCommand, VehicleFeedback)


@dataclass(frozen=True)
class _Field:
    """One field of a binary message body: its ``struct`` code, how many values (1, or 2 for a
    pair), and the conversion to and from the wire (None: the value as it is)."""

    name: str
    code: str
    n: int = 1
    to_wire: Callable[[Any], Any] | None = None
    from_wire: Callable[[Any], Any] | None = None


def _mode_code(m: Mode) -> int:
    code = MODE_CODES.get(m)  # a member (the usual case) without the enum's lookup
    return MODE_CODES[Mode(m)] if code is None else code


def _encoder_code(e: Encoder) -> int:
    code = ENCODER_CODES.get(e)
    return ENCODER_CODES[Encoder(e)] if code is None else code


_COMMAND_FIELDS = (
    _Field("session", "I"),
    _Field("seq", "Q"),
    _Field("stamp_s", "d"),
    _Field("clock_offset_s", "d"),
    _Field("u_o", "d", 2),
    _Field("energy", "d", 2),
    _Field("mode", "B", 1, _mode_code, _MODES.__getitem__),
    _Field("encoder", "B", 1, _encoder_code, _ENCODERS.__getitem__),
    _Field("b", "d", 2),
    _Field("flags", "B", to_wire=int, from_wire=CommandFlags),
)
"""The command's body, in wire order (the layout docs/vehicle_agent.md documents)."""

_FEEDBACK_FIELDS = (
    _Field("session", "I"),
    _Field("seq", "Q"),
    _Field("stamp_s", "d"),
    _Field("u_r", "d", 2),
    _Field("y_r", "d", 2),
    _Field("energy", "d", 2),
    _Field("ack_seq", "Q"),
    _Field("ack_stamp_s", "d"),
    _Field("forward_delay_s", "d"),
    _Field("mode", "B", 1, _mode_code, _MODES.__getitem__),
    _Field("encoder", "B", 1, _encoder_code, _ENCODERS.__getitem__),
    _Field("config_version", "I"),
    _Field("flags", "B", to_wire=int, from_wire=FeedbackFlags),
    _Field("x_r", "d", 2),
    _Field("v_r", "d", 2),
    _Field("energy_received", "d", 2),
    _Field("energy_delivered", "d", 2),
    _Field("dissipation", "d", 2),
    _Field("termination", "d", 2),
)
"""The feedback's body, in wire order."""


class _Layout:
    """A binary body built from its field table: one ``struct`` and both directions."""

    def __init__(self, fields: tuple[_Field, ...], cls: type[Any]) -> None:
        self.fields = fields
        self.cls = cls
        self.struct = struct.Struct("<" + "".join(f"{f.n}{f.code}" for f in fields))
        names = {"vehicle_id"} | {f.name for f in fields}
        if names != {f.name for f in dataclasses.fields(cls)}:
            raise TypeError(f"{cls.__name__}: the field table must name every field")
        self.pack = self._packer()
        self._fields_of = self._unpacker()

    def _packer(self) -> Callable[[Any], bytes]:
        """``msg -> body``, generated from the field table as one expression (the way
        ``dataclasses`` writes ``__init__``): every message sent goes through it, and a loop over
        the fields costs several times more."""
        args, env = [], {"_pack": self.struct.pack}
        for k, f in enumerate(self.fields):
            if f.n == 2:
                args += [f"m.{f.name}[0]", f"m.{f.name}[1]"]
            elif f.to_wire is None:
                args.append(f"m.{f.name}")
            else:
                env[f"_w{k}"] = f.to_wire
                args.append(f"_w{k}(m.{f.name})")
        code = f"lambda m: _pack({', '.join(args)})"
        packer: Callable[[Any], bytes] = eval(code, env)
        return packer

    def _unpacker(self) -> Callable[[str, tuple[Any, ...]], dict[str, Any]]:
        """``(vehicle_id, values) -> fields``, generated from the field table like the packer:
        every message received goes through it."""
        items, env = ["'vehicle_id': vid"], {}
        i = 0
        for k, f in enumerate(self.fields):
            if f.n == 2:
                items.append(f"{f.name!r}: (r[{i}], r[{i + 1}])")
            elif f.from_wire is None:
                items.append(f"{f.name!r}: r[{i}]")
            else:
                env[f"_r{k}"] = f.from_wire
                items.append(f"{f.name!r}: _r{k}(r[{i}])")
            i += f.n
        unpacker: Callable[[str, tuple[Any, ...]], dict[str, Any]] = eval(
            f"lambda vid, r: {{{', '.join(items)}}}", env
        )
        return unpacker

    def unpack(self, vehicle_id: str, body: bytes, what: str) -> Any:
        """The message of ``body``, with every check of its constructor (``__post_init__``);
        the fields are set in one go rather than by the frozen dataclass's ``__init__``, which
        sets them one ``object.__setattr__`` at a time (the table names every field)."""
        fields = self._fields_of(vehicle_id, _unpack(self.struct, body, what))
        msg = object.__new__(self.cls)
        msg.__dict__.update(fields)
        msg.__post_init__()
        return msg


_COMMAND = _Layout(_COMMAND_FIELDS, OperatorCommand)
_FEEDBACK = _Layout(_FEEDBACK_FIELDS, VehicleFeedback)


_HEADERS: dict[tuple[Kind, str], bytes] = {}


def _header(kind: Kind, vehicle_id: str) -> bytes:
    # a process sends for one or a few vehicle ids: each header is built once
    h = _HEADERS.get((kind, vehicle_id))
    if h is None:
        vid = vehicle_id.encode("ascii")
        h = _HEADER.pack(MAGIC, WIRE_VERSION, int(kind), len(vid)) + vid
        if len(_HEADERS) < 1024:
            _HEADERS[(kind, vehicle_id)] = h
    return h


_FIELD_NAMES: dict[type[Any], frozenset[str]] = {
    cls: frozenset(f.name for f in layout.fields) | {"vehicle_id"}
    for cls, layout in ((OperatorCommand, _COMMAND), (VehicleFeedback, _FEEDBACK))
}


def unchecked(cls: type[M], **fields: Any) -> M:
    """A command or feedback built from values its own process computed (the control law's
    output, its own counters and configuration), without the field checks of its constructor.

    The loops build one per tick on the path to the hand-off to zenoh, where those checks cost
    more than the rest of the message; they protect receivers, and every receiver still runs
    them on what it decodes (a non-finite value is dropped and counted there). Every field must
    be given. ``tests/teleop_core/test_wire.py`` checks that the loops' messages pass the
    checks.
    """
    if fields.keys() != _FIELD_NAMES[cls]:
        missing = sorted(_FIELD_NAMES[cls] - fields.keys())
        extra = sorted(fields.keys() - _FIELD_NAMES[cls])
        raise TypeError(f"{cls.__name__}: missing {missing}, unknown {extra}")
    msg = object.__new__(cls)
    msg.__dict__.update(fields)
    return msg


def encode(msg: Message) -> bytes:
    """Serialize one binary message (fields were validated when it was constructed)."""
    if isinstance(msg, OperatorCommand):
        return _header(Kind.COMMAND, msg.vehicle_id) + _COMMAND.pack(msg)
    if isinstance(msg, VehicleFeedback):
        return _header(Kind.FEEDBACK, msg.vehicle_id) + _FEEDBACK.pack(msg)
    if isinstance(msg, TimeReply):
        return _header(Kind.TIME, msg.vehicle_id) + _TIME.pack(msg.stamp_s)
    raise TypeError(f"not a wire message: {type(msg).__name__}")


def encoded_size(kind: Kind, vehicle_id: str) -> int:
    """Bytes of an encoded command, feedback or time reply for ``vehicle_id`` (each has a fixed
    size): what a benchmark of the transport sends to stand for it."""
    body = {Kind.COMMAND: _COMMAND.struct, Kind.FEEDBACK: _FEEDBACK.struct, Kind.TIME: _TIME}
    if kind not in body:
        raise ValueError(f"{kind!r} has no fixed size")
    return _HEADER.size + len(vehicle_id.encode("ascii")) + body[kind].size


_HEADERS_SEEN: dict[bytes, tuple[Kind, str]] = {}
"""Headers already accepted, with their kind and vehicle id: a process receives from one or a
few vehicle ids, and the same bytes pass the same checks."""


def _split(data: bytes, expected_vehicle_id: str | None) -> tuple[Kind, str, bytes]:
    if len(data) >= _HEADER.size:
        end = _HEADER.size + data[4]
        header = data[:end]
        seen = _HEADERS_SEEN.get(header)
        if seen is not None:
            k, vid = seen
            if expected_vehicle_id is not None and vid != expected_vehicle_id:
                raise WireError("vehicle", f"for vehicle {vid!r}, not {expected_vehicle_id!r}")
            return k, vid, data[end:]
    if len(data) < _HEADER.size:
        raise WireError("malformed", f"{len(data)} bytes is shorter than the header")
    magic, version, kind, id_len = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise WireError("malformed", "bad magic")
    if version != WIRE_VERSION:
        raise WireError("version", f"wire version {version}, expected {WIRE_VERSION}")
    try:
        k = Kind(kind)
    except ValueError:
        raise WireError("malformed", f"unknown kind {kind}") from None
    end = _HEADER.size + id_len
    if len(data) < end:
        raise WireError("malformed", "truncated vehicle id")
    try:
        vid = validate_vehicle_id(data[_HEADER.size : end].decode("ascii"))
    except (UnicodeDecodeError, ValueError) as e:
        raise WireError("malformed", f"bad vehicle id: {e}") from None
    if len(_HEADERS_SEEN) < 1024:
        _HEADERS_SEEN[data[:end]] = (k, vid)
    if expected_vehicle_id is not None and vid != expected_vehicle_id:
        raise WireError("vehicle", f"for vehicle {vid!r}, not {expected_vehicle_id!r}")
    return k, vid, data[end:]


def _unpack(s: struct.Struct, body: bytes, what: str) -> tuple[Any, ...]:
    if len(body) != s.size:
        raise WireError("malformed", f"{what} body of {len(body)} bytes, expected {s.size}")
    return s.unpack(body)


def _build(kind: Kind, vid: str, body: bytes) -> Message:
    if kind is Kind.COMMAND:
        cmd: OperatorCommand = _COMMAND.unpack(vid, body, "command")
        return cmd
    if kind is Kind.FEEDBACK:
        fb: VehicleFeedback = _FEEDBACK.unpack(vid, body, "feedback")
        return fb
    if kind is Kind.VIDEO:
        raise WireError("malformed", "a video frame is not a control message (decode_video)")
    (stamp,) = _unpack(_TIME, body, "time")
    return TimeReply(vehicle_id=vid, stamp_s=stamp)


def decode(data: bytes, expected_vehicle_id: str | None = None) -> Message:
    """Parse one binary message; raises :class:`WireError` on anything it cannot accept."""
    kind, vid, body = _split(bytes(data), expected_vehicle_id)
    try:
        return _build(kind, vid, body)
    except WireError:
        raise
    except (KeyError, ValueError, TypeError) as e:
        raise WireError("malformed", f"{kind.name.lower()}: {e}") from None


_STAMP = struct.Struct("<IQd")


def peek_stamp(data: bytes) -> float | None:
    """The sender's ``stamp_s`` of a command or feedback without decoding it (for timing at
    arrival, where a full decode would cost more than the measurement is worth); ``None`` for
    anything else or anything too short. Not validation: :func:`decode` still decides."""
    if len(data) < _HEADER.size or data[0:2] != MAGIC or data[3] not in (1, 2):
        return None
    at = _HEADER.size + data[4]
    if len(data) < at + _STAMP.size:
        return None
    stamp: float = _STAMP.unpack_from(data, at)[2]
    return stamp


def decode_command(data: bytes, vehicle_id: str | None = None) -> OperatorCommand:
    """:func:`decode` that also requires an :class:`OperatorCommand`."""
    msg = decode(data, vehicle_id)
    if not isinstance(msg, OperatorCommand):
        raise WireError("malformed", f"expected a command, got {type(msg).__name__}")
    return msg


def decode_feedback(data: bytes, vehicle_id: str | None = None) -> VehicleFeedback:
    """:func:`decode` that also requires a :class:`VehicleFeedback`."""
    msg = decode(data, vehicle_id)
    if not isinstance(msg, VehicleFeedback):
        raise WireError("malformed", f"expected feedback, got {type(msg).__name__}")
    return msg


def decode_time_reply(data: bytes, vehicle_id: str | None = None) -> TimeReply:
    """:func:`decode` that also requires a :class:`TimeReply`."""
    msg = decode(data, vehicle_id)
    if not isinstance(msg, TimeReply):
        raise WireError("malformed", f"expected a time reply, got {type(msg).__name__}")
    return msg


# video ----------------------------------------------------------------------------------------

MAX_VIDEO_FRAME_BYTES = 4 << 20
"""Largest JPEG a :class:`VideoFrame` may carry on the wire, bytes (the vehicle's own cap,
``video_max_frame_bytes``, is usually far lower)."""
_VIDEO = struct.Struct("<QddHH")
_JPEG_SOI = b"\xff\xd8"


@dataclass(frozen=True)
class VideoFrame:
    """Vehicle -> station, one per camera frame, on key ``video``.

    Body after the header (little-endian, 28 bytes, then the image):

    ====================  ========  ==========================================================
    ``seq``               uint64    frame number, +1 per frame captured (gaps: frames dropped)
    ``capture_stamp_s``   float64   when the frame was captured, vehicle clock, s
    ``encode_s``          float64   capture -> JPEG ready (render or read, and encode), s
    ``width``             uint16    pixels
    ``height``            uint16    pixels
    ``jpeg``              rest      the JPEG file (starts with FF D8), at most
                                    :data:`MAX_VIDEO_FRAME_BYTES`
    ====================  ========  ==========================================================
    """

    vehicle_id: str
    seq: int
    capture_stamp_s: float
    encode_s: float
    width: int
    height: int
    jpeg: bytes = field(repr=False)

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        _uint("seq", self.seq, 64)
        _finite("capture_stamp_s", self.capture_stamp_s, self.encode_s)
        if self.encode_s < 0:
            raise ValueError(f"require encode_s >= 0, got {self.encode_s!r}")
        _uint("width", self.width, 16)
        _uint("height", self.height, 16)
        if self.width == 0 or self.height == 0:
            raise ValueError("require a frame of at least 1x1 pixels")
        if not isinstance(self.jpeg, bytes) or not self.jpeg.startswith(_JPEG_SOI):
            raise ValueError("require a JPEG image (bytes starting with FF D8)")
        if len(self.jpeg) > MAX_VIDEO_FRAME_BYTES:
            raise ValueError(
                f"require a JPEG of at most {MAX_VIDEO_FRAME_BYTES} bytes, got {len(self.jpeg)}"
            )


def encode_video(frame: VideoFrame) -> bytes:
    """Serialize a :class:`VideoFrame` (validated when it was constructed)."""
    body = _VIDEO.pack(frame.seq, frame.capture_stamp_s, frame.encode_s, frame.width, frame.height)
    return _header(Kind.VIDEO, frame.vehicle_id) + body + frame.jpeg


def decode_video(data: bytes, vehicle_id: str | None = None) -> VideoFrame:
    """Parse a :class:`VideoFrame`; :class:`WireError` on anything it cannot accept (the JPEG
    itself is not decoded here: the receiver does that when it needs the pixels)."""
    kind, vid, body = _split(bytes(data), vehicle_id)
    if kind is not Kind.VIDEO:
        raise WireError("malformed", f"expected a video frame, got {kind.name.lower()}")
    if len(body) < _VIDEO.size:
        raise WireError("malformed", f"video body of {len(body)} bytes is shorter than its header")
    seq, stamp, enc, w, h = _VIDEO.unpack_from(body)
    try:
        return VideoFrame(vid, seq, stamp, enc, w, h, body[_VIDEO.size :])
    except ValueError as e:
        raise WireError("malformed", f"video: {e}") from None


# JSON messages ---------------------------------------------------------------------------------


def _load_object(data: bytes | str, what: str) -> dict[str, Any]:
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise WireError("malformed", f"{what}: not JSON ({e})") from None
    if not isinstance(obj, dict):
        raise WireError("malformed", f"{what}: expected a JSON object")
    if obj.get("schema") != JSON_SCHEMA:
        raise WireError("version", f"{what}: schema {obj.get('schema')!r}, expected {JSON_SCHEMA}")
    return obj


def _exact_keys(
    obj: dict[str, Any], known: set[str], what: str, optional: set[str] | None = None
) -> None:
    """Refuse an object whose keys are not ``known`` (plus any of ``optional``), naming them."""
    keys = set(obj) - (optional or set())
    if keys != known:
        raise WireError("malformed", f"{what}: keys {sorted(keys ^ known)} wrong")


def _number(obj: dict[str, Any], key: str, what: str, allow_none: bool = False) -> float | None:
    v = obj.get(key)
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise WireError("malformed", f"{what}: {key} must be a finite number, got {v!r}")
    return float(v)


def _num(obj: dict[str, Any], key: str, what: str) -> float:
    v = _number(obj, key, what)
    assert v is not None
    return v


def _boolean(obj: dict[str, Any], key: str, what: str) -> bool:
    v = obj.get(key)
    if not isinstance(v, bool):
        raise WireError("malformed", f"{what}: {key} must be true or false, got {v!r}")
    return v


def _integer(obj: dict[str, Any], key: str, what: str) -> int:
    v = obj.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 1 << 32:
        raise WireError("malformed", f"{what}: {key} must be an integer in [0, 2**32), got {v!r}")
    return v


def _string(obj: dict[str, Any], key: str, what: str) -> str:
    v = obj.get(key)
    if not isinstance(v, str):
        raise WireError("malformed", f"{what}: {key} must be a string, got {v!r}")
    return v


def _num_pair(obj: dict[str, Any], key: str, what: str) -> Pair:
    v = obj.get(key)
    if not (isinstance(v, list) and len(v) == 2):
        raise WireError("malformed", f"{what}: {key} must be a list of two numbers")
    a, b = v
    for x in (a, b):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise WireError("malformed", f"{what}: {key} must be a list of two numbers")
    return (float(a), float(b))


def _pose(obj: dict[str, Any], what: str) -> tuple[float, float, float] | None:
    """The optional ``pose``: absent or null, or three finite numbers."""
    v = obj.get("pose")
    if v is None:
        return None
    ok = isinstance(v, list) and len(v) == 3
    ok = ok and all(not isinstance(x, bool) and isinstance(x, int | float) for x in v)
    if not ok or not all(math.isfinite(x) for x in v):
        raise WireError("malformed", f"{what}: pose must be a list of three finite numbers")
    return (float(v[0]), float(v[1]), float(v[2]))


def _b_object(obj: dict[str, Any], what: str) -> Pair:
    b = obj.get("b")
    if not isinstance(b, dict) or set(b) != {"speed", "steering"}:
        raise WireError("malformed", f'{what}: b must be {{"speed": .., "steering": ..}}')
    return (_num(b, "speed", what), _num(b, "steering", what))


def _vehicle(obj: dict[str, Any], what: str, expected: str | None) -> str:
    vid = _string(obj, "vehicle_id", what)
    try:
        validate_vehicle_id(vid)
    except ValueError as e:
        raise WireError("malformed", f"{what}: {e}") from None
    if expected is not None and vid != expected:
        raise WireError("vehicle", f"{what} for vehicle {vid!r}, not {expected!r}")
    return vid


def _enum(
    cls: type[Mode] | type[Encoder] | type[Predictor], obj: dict[str, Any], key: str, what: str
) -> Any:
    try:
        return cls(_string(obj, key, what))
    except ValueError:
        raise WireError("malformed", f"{what}: unknown {key} {obj.get(key)!r}") from None


@dataclass(frozen=True)
class LinkConfig:
    """Station -> vehicle on key ``config`` (JSON): how to emulate the forward link and run.

    ``{"schema": 1, "vehicle_id": "car0", "version": 3, "delay_s": 0.5, "jitter_s": 0.0,
    "loss": 0.0, "mode": "wave+predictors", "encoder": "matched",
    "b": {"speed": 7.5, "steering": 5.0}, "energy_guard": false, "predictor": "mj",
    "steering_predictor": "zoh"}``

    The vehicle applies ``delay_s``/``jitter_s``/``loss`` to the commands it receives from then on,
    and ``predictor`` (speed channel), ``steering_predictor`` and ``energy_guard`` to its receiver
    (``steering_predictor`` is optional when parsing: ``zoh`` from a station that does not send
    it). A config whose ``version`` differs from the
    one applied is applied (so a restarted station with a smaller counter is heard); publishing the
    same one again is harmless. ``mode``, ``encoder`` and ``b`` are the station's intent, shown in
    status; the vehicle decodes each command with the mode, encoder and ``b`` that the command
    itself carries, so a change takes effect with the samples encoded with it.
    """

    vehicle_id: str
    version: int = 0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    mode: Mode = Mode.WAVE_PREDICTORS
    encoder: Encoder = Encoder.MATCHED
    b: Pair = (params.B_SPEED.default, params.B_STEERING.default)
    energy_guard: bool = False
    predictor: Predictor = PREDICTOR_DEFAULT
    """The vehicle-side predictor of the speed channel."""
    steering_predictor: Predictor = STEERING_PREDICTOR_DEFAULT
    """The vehicle-side predictor of the steering channel."""
    tank: Pair = (0.0, 0.0)
    """With ``energy_guard``: the receiver's energy tank capacity per channel (0: the budget
    guard); the station sizes it for the round trip (teleop_core.passivity)."""

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        _uint("version", self.version, 32)
        _pair("tank", self.tank)
        if min(self.tank) < 0:
            raise ValueError(f"require tank >= 0, got {self.tank!r}")
        params.DELAY_S.check("delay_s", self.delay_s)
        params.JITTER_S.check("jitter_s", self.jitter_s)
        params.LOSS.check("loss", self.loss)
        _b(self.b)
        _member(Mode, self.mode)
        _member(Encoder, self.encoder)
        _member(Predictor, self.predictor)
        _member(Predictor, self.steering_predictor)
        if not isinstance(self.energy_guard, bool):
            raise ValueError("require energy_guard true or false")

    def to_json(self) -> bytes:
        return json.dumps(
            {
                "schema": JSON_SCHEMA,
                "vehicle_id": self.vehicle_id,
                "version": self.version,
                "delay_s": self.delay_s,
                "jitter_s": self.jitter_s,
                "loss": self.loss,
                "mode": str(self.mode),
                "encoder": str(self.encoder),
                "b": {"speed": self.b[0], "steering": self.b[1]},
                "energy_guard": self.energy_guard,
                "predictor": str(self.predictor),
                "steering_predictor": str(self.steering_predictor),
                "tank": list(self.tank),
            }
        ).encode()

    @staticmethod
    def from_json(data: bytes | str, vehicle_id: str | None = None) -> LinkConfig:
        """Parse and validate; raises :class:`WireError`. Unknown keys are malformed."""
        w = "link config"
        obj = _load_object(data, w)
        known = {
            "schema", "vehicle_id", "version", "delay_s", "jitter_s", "loss", "mode", "encoder",
            "b", "energy_guard", "predictor", "tank",
        }  # fmt: skip
        _exact_keys(obj, known, w, optional={"steering_predictor"})
        try:
            return LinkConfig(
                vehicle_id=_vehicle(obj, w, vehicle_id),
                version=_integer(obj, "version", w),
                delay_s=_num(obj, "delay_s", w),
                jitter_s=_num(obj, "jitter_s", w),
                loss=_num(obj, "loss", w),
                mode=_enum(Mode, obj, "mode", w),
                encoder=_enum(Encoder, obj, "encoder", w),
                b=_b_object(obj, w),
                energy_guard=_boolean(obj, "energy_guard", w),
                predictor=_enum(Predictor, obj, "predictor", w),
                steering_predictor=_enum(Predictor, obj, "steering_predictor", w)
                if "steering_predictor" in obj
                else STEERING_PREDICTOR_DEFAULT,
                tank=_num_pair(obj, "tank", w),
            )
        except WireError:
            raise
        except ValueError as e:
            raise WireError("malformed", f"{w}: {e}") from None


DROP_REASONS = ("malformed", "version", "vehicle", "session", "stale", "duplicate", "lost")
"""Counters in :attr:`Status.dropped`: the three :class:`WireError` reasons, commands of another
station session, stale and duplicated commands, and losses the link emulator drew."""


@dataclass(frozen=True)
class Status:
    """Vehicle -> anyone on key ``status``, JSON at 10 Hz, for dashboards and tools.

    The issue's fields ``speed`` (m/s), ``yaw_rate`` (rad/s), ``steering`` (rad), ``armed``,
    ``estop``, ``watchdog_tripped``, ``link_ok`` (a command was released within ``watchdog_s``),
    ``delay_forward_s`` (null while ``link_ok`` is false: before the first command and once
    commands stop), ``mode``, ``b`` (``{"speed", "steering"}``), ``seq`` (of the latest
    feedback), ``backend``; and ``schema``,
    ``vehicle_id``, ``stamp_s`` (vehicle clock), ``encoder``, ``predictor`` (the speed
    channel's; ``steering_predictor`` the steering channel's, optional), ``energy_guard``,
    ``config_version``, ``received`` (valid commands), ``dropped`` (:data:`DROP_REASONS` ->
    count), ``overruns`` (loop ticks skipped because a tick ran late), ``faults`` (injected
    forward-link faults: ``active`` ``[{id, kind, remaining_s}]``, ``injected`` counts per kind,
    ``dropped`` by them, the injected ``clock_offset_s``; optional when parsing).
    """

    vehicle_id: str
    stamp_s: float
    speed: float
    yaw_rate: float
    steering: float
    armed: bool
    estop: bool
    watchdog_tripped: bool
    link_ok: bool
    delay_forward_s: float | None
    mode: Mode
    encoder: Encoder
    predictor: Predictor
    energy_guard: bool
    b: Pair
    seq: int
    backend: str
    config_version: int = 0
    received: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))
    overruns: int = 0
    faults: dict[str, Any] = field(default_factory=dict)
    backend_health: dict[str, Any] = field(default_factory=dict)
    """What the backend reports about its own link (the ROS 2 backend: ``odom_stale``,
    ``odom_age_s``, counters); empty for backends that report nothing. Optional when parsing."""
    insecure_link: bool = False
    """The agent runs with ``--insecure-link`` (optional when parsing)."""
    setpoint: Pair = (0.0, 0.0)
    """What the car was told last: speed setpoint (m/s) and steering angle (rad), after the
    limits (optional when parsing)."""
    pose: tuple[float, float, float] | None = None
    """The car's pose in its world, ``[x m, y m, heading rad]`` (the simulator on a track;
    null for backends without one; optional when parsing)."""
    progress_m: float | None = None
    """Progress along the track's centreline, m, unwrapped (optional when parsing)."""
    off_track: bool | None = None
    """Beyond the track's edges (optional when parsing)."""
    track: str | None = None
    """The track's name (optional when parsing)."""
    steering_predictor: Predictor = STEERING_PREDICTOR_DEFAULT
    """The steering channel's vehicle-side predictor (optional when parsing)."""
    control: dict[str, Any] | None = None
    """Who drives the car: ``{"owner": {"session", "station", "identity", "since_s"} | null,
    "free": bool, "release": bool, "requests": [{"session", "station", "identity", "since_s"}]}``;
    ``since_s`` on the vehicle clock (compare with ``stamp_s``); ``free``: no owner, or the owner
    silent for the watchdog time, so the next station's commands take the car; ``release``: the
    owner has let it go. Optional when parsing (None from a car that does not say)."""
    camera: str | None = None
    """The car's camera (:data:`CAMERA_STATES`): ``running``, ``failed`` (its process or its
    source stopped; driving goes on), or None (no camera, or a car that does not say)."""

    def to_json(self) -> bytes:
        return json.dumps(
            {
                "schema": JSON_SCHEMA,
                "vehicle_id": self.vehicle_id,
                "stamp_s": self.stamp_s,
                "speed": self.speed,
                "yaw_rate": self.yaw_rate,
                "steering": self.steering,
                "armed": self.armed,
                "estop": self.estop,
                "watchdog_tripped": self.watchdog_tripped,
                "link_ok": self.link_ok,
                "delay_forward_s": self.delay_forward_s,
                "mode": str(self.mode),
                "encoder": str(self.encoder),
                "predictor": str(self.predictor),
                "steering_predictor": str(self.steering_predictor),
                "energy_guard": self.energy_guard,
                "b": {"speed": self.b[0], "steering": self.b[1]},
                "seq": self.seq,
                "backend": self.backend,
                "config_version": self.config_version,
                "received": self.received,
                "dropped": dict(self.dropped),
                "overruns": self.overruns,
                "faults": self.faults,
                "backend_health": self.backend_health,
                "insecure_link": self.insecure_link,
                "setpoint": list(self.setpoint),
                "pose": None if self.pose is None else list(self.pose),
                "progress_m": self.progress_m,
                "off_track": self.off_track,
                "track": self.track,
                "control": self.control,
                "camera": self.camera,
            }
        ).encode()

    @staticmethod
    def from_json(data: bytes | str, vehicle_id: str | None = None) -> Status:
        """Parse and validate; raises :class:`WireError`."""
        w = "status"
        obj = _load_object(data, w)
        dropped = obj.get("dropped")
        if not isinstance(dropped, dict) or not all(
            isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0
            for k, v in dropped.items()
        ):
            raise WireError("malformed", f"{w}: dropped must map names to counts")
        seq = obj.get("seq")
        if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 1 << 64:
            raise WireError("malformed", f"{w}: seq must be a non-negative integer")
        faults = obj.get("faults", {})
        if not isinstance(faults, dict):
            raise WireError("malformed", f"{w}: faults must be an object")
        backend_health = obj.get("backend_health", {})
        if not isinstance(backend_health, dict):
            raise WireError("malformed", f"{w}: backend_health must be an object")
        return Status(
            vehicle_id=_vehicle(obj, w, vehicle_id),
            stamp_s=_num(obj, "stamp_s", w),
            speed=_num(obj, "speed", w),
            yaw_rate=_num(obj, "yaw_rate", w),
            steering=_num(obj, "steering", w),
            armed=_boolean(obj, "armed", w),
            estop=_boolean(obj, "estop", w),
            watchdog_tripped=_boolean(obj, "watchdog_tripped", w),
            link_ok=_boolean(obj, "link_ok", w),
            delay_forward_s=_number(obj, "delay_forward_s", w, allow_none=True),
            mode=_enum(Mode, obj, "mode", w),
            encoder=_enum(Encoder, obj, "encoder", w),
            predictor=_enum(Predictor, obj, "predictor", w),
            energy_guard=_boolean(obj, "energy_guard", w),
            b=_b_object(obj, w),
            seq=seq,
            backend=_string(obj, "backend", w),
            config_version=_integer(obj, "config_version", w),
            received=_integer(obj, "received", w),
            dropped=dict(dropped),
            overruns=_integer(obj, "overruns", w),
            faults=faults,
            backend_health=backend_health,
            insecure_link=_boolean(obj, "insecure_link", w) if "insecure_link" in obj else False,
            setpoint=_num_pair(obj, "setpoint", w) if "setpoint" in obj else (0.0, 0.0),
            pose=_pose(obj, w),
            progress_m=_number(obj, "progress_m", w, allow_none=True),
            off_track=_boolean(obj, "off_track", w) if obj.get("off_track") is not None else None,
            track=_string(obj, "track", w) if obj.get("track") is not None else None,
            steering_predictor=_enum(Predictor, obj, "steering_predictor", w)
            if "steering_predictor" in obj
            else STEERING_PREDICTOR_DEFAULT,
            control=_control(obj, w),
            camera=_camera_state(obj, w),
        )


CAMERA_STATES = ("running", "failed")
"""What a car's status may say of its camera (besides null: none)."""


def _camera_state(obj: dict[str, Any], what: str) -> str | None:
    v = obj.get("camera")
    if v is None or v in CAMERA_STATES:
        return v
    raise WireError("malformed", f"{what}: camera must be one of {CAMERA_STATES} or null")


def _control(obj: dict[str, Any], what: str) -> dict[str, Any] | None:
    try:
        return parse_control_state(obj.get("control"))
    except ValueError as e:
        raise WireError("malformed", f"{what}: {e}") from None


STATION_NAME_MAX_LEN = 64
"""Longest station name a :class:`ControlMessage` may carry."""


def _station_name(obj: dict[str, Any], key: str, what: str) -> str:
    v = _string(obj, key, what)
    if not 1 <= len(v) <= STATION_NAME_MAX_LEN or not v.isprintable():
        raise WireError(
            "malformed", f"{what}: {key} must be 1 to {STATION_NAME_MAX_LEN} printable characters"
        )
    return v


@dataclass(frozen=True)
class ControlMessage:
    """Station -> vehicle on key ``control`` (JSON), about who drives the car.

    ``{"schema": 1, "vehicle_id": "car0", "session": 305419896, "station": "lab-pc:8000",
    "identity": "station", "request": false, "release": false}``

    Every station sends one at its configuration rate and at once on a change: ``session`` is the
    station session its commands carry, ``station`` the name it is shown by, ``identity`` the
    common name of its certificate (``""`` without one). ``request``: an observer asks the owner
    for the car. ``release``: the owner lets the car go to a requesting station; the car hands
    over only while disarmed and standing still, and the new owner must arm.
    """

    vehicle_id: str
    session: int
    station: str
    identity: str = ""
    request: bool = False
    release: bool = False

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        _uint("session", self.session, 32)
        if self.session == 0:
            raise ValueError("require session != 0")
        for name in ("station", "identity"):
            v = getattr(self, name)
            if not isinstance(v, str) or len(v) > STATION_NAME_MAX_LEN or not v.isprintable():
                raise ValueError(f"require {name} of at most {STATION_NAME_MAX_LEN} characters")
        if not self.station:
            raise ValueError("require a station name")

    def to_json(self) -> bytes:
        return json.dumps(
            {
                "schema": JSON_SCHEMA,
                "vehicle_id": self.vehicle_id,
                "session": self.session,
                "station": self.station,
                "identity": self.identity,
                "request": self.request,
                "release": self.release,
            }
        ).encode()

    @staticmethod
    def from_json(data: bytes | str, vehicle_id: str | None = None) -> ControlMessage:
        """Parse and validate; raises :class:`WireError`. Unknown keys are malformed."""
        w = "control"
        obj = _load_object(data, w)
        known = {"schema", "vehicle_id", "session", "station", "identity", "request", "release"}
        _exact_keys(obj, known, w)
        session = _integer(obj, "session", w)
        if session == 0:
            raise WireError("malformed", f"{w}: session must not be 0")
        identity = _string(obj, "identity", w)
        if identity:
            identity = _station_name(obj, "identity", w)
        return ControlMessage(
            vehicle_id=_vehicle(obj, w, vehicle_id),
            session=session,
            station=_station_name(obj, "station", w),
            identity=identity,
            request=_boolean(obj, "request", w),
            release=_boolean(obj, "release", w),
        )


def parse_control_state(obj: object) -> dict[str, Any] | None:
    """Validate a :attr:`Status.control` object (``None`` if absent); raises ValueError."""
    if obj is None:
        return None
    if not isinstance(obj, dict) or not isinstance(obj.get("free"), bool):
        raise ValueError("control must be an object with a boolean free")
    owner = obj.get("owner")
    requests = obj.get("requests", [])
    if not isinstance(requests, list):
        raise ValueError("control.requests must be a list")
    for entry in ([owner] if owner is not None else []) + requests:
        if not (
            isinstance(entry, dict)
            and isinstance(entry.get("session"), int)
            and isinstance(entry.get("station"), str)
            and isinstance(entry.get("since_s"), int | float)
            and math.isfinite(entry["since_s"])
        ):
            raise ValueError("control entries need session, station and a finite since_s")
    return obj


TRACK_MAX_BYTES = 4 << 20
"""Longest :class:`TrackMessage` accepted (about 50 000 vertices written exactly)."""
TRACK_NAME_MAX_LEN = 64


@dataclass(frozen=True)
class TrackMessage:
    """Vehicle -> station, the reply of the car's ``track`` queryable (JSON): the track the car
    drives on, so that a station draws and drives any track, not only those it ships.

    ``{"schema": 1, "vehicle_id": "car0", "name": "oval", "csv": "# x_m, y_m, ...\\n..."}``:
    ``csv`` is the track CSV format (:func:`teleop_core.track.track_csv_text`, each float
    exact). :meth:`track` parses it; a malformed one raises :class:`WireError`.
    """

    vehicle_id: str
    name: str
    csv: str

    def __post_init__(self) -> None:
        validate_vehicle_id(self.vehicle_id)
        if not 1 <= len(self.name) <= TRACK_NAME_MAX_LEN or not self.name.isprintable():
            raise ValueError(
                f"require a track name of 1 to {TRACK_NAME_MAX_LEN} printable characters"
            )

    def to_json(self) -> bytes:
        return json.dumps(
            {"schema": JSON_SCHEMA, "vehicle_id": self.vehicle_id, "name": self.name,
             "csv": self.csv}
        ).encode()  # fmt: skip

    @staticmethod
    def from_json(data: bytes | str, vehicle_id: str | None = None) -> TrackMessage:
        """Parse and validate the message (not yet the CSV: :meth:`track`)."""
        w = "track"
        if len(data) > TRACK_MAX_BYTES:
            raise WireError("malformed", f"{w}: {len(data)} bytes, at most {TRACK_MAX_BYTES}")
        obj = _load_object(data, w)
        known = {"schema", "vehicle_id", "name", "csv"}
        _exact_keys(obj, known, w)
        try:
            return TrackMessage(
                vehicle_id=_vehicle(obj, w, vehicle_id),
                name=_string(obj, "name", w),
                csv=_string(obj, "csv", w),
            )
        except WireError:
            raise
        except ValueError as e:
            raise WireError("malformed", f"{w}: {e}") from None

    def track(self) -> Track:
        """The track; :class:`WireError` naming the line when the CSV is malformed."""
        try:
            return parse_track_csv(self.csv, self.name, f"track {self.name!r}")
        except ValueError as e:
            raise WireError("malformed", f"track: {e}") from None
