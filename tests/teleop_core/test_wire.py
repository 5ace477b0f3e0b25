import json
import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core import params
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.track import generate_circuit, track_csv_text
from teleop_core.wire import (
    DROP_REASONS,
    MAX_JITTER_S,
    TRACK_MAX_BYTES,
    WIRE_VERSION,
    CommandFlags,
    FeedbackFlags,
    Kind,
    LinkConfig,
    OperatorCommand,
    Status,
    TimeReply,
    TrackMessage,
    VehicleFeedback,
    WireError,
    decode,
    decode_command,
    decode_feedback,
    decode_time_reply,
    encode,
    encoded_size,
    unchecked,
)

fin = st.floats(-1e9, 1e9, allow_nan=False)
pos = st.floats(1e-6, params.B_SPEED.upper)  # the wire refuses b outside the parameter table
nonneg = st.floats(0, 1e9)
pair = st.tuples(fin, fin)
ids = st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)

commands = st.builds(
    OperatorCommand,
    vehicle_id=ids,
    session=st.integers(1, 2**32 - 1),
    seq=st.integers(0, 2**64 - 1),
    stamp_s=fin,
    clock_offset_s=fin,
    u_o=pair,
    energy=st.tuples(nonneg, nonneg),
    mode=st.sampled_from(Mode),
    encoder=st.sampled_from(Encoder),
    b=st.tuples(pos, pos),
    flags=st.integers(0, 7).map(CommandFlags),
)


@st.composite
def feedbacks(draw: st.DrawFn) -> VehicleFeedback:
    flags = FeedbackFlags(draw(st.integers(0, 15)))
    has = FeedbackFlags.HAS_ACK in flags
    return VehicleFeedback(
        vehicle_id=draw(ids),
        session=draw(st.integers(0, 2**32 - 1)),
        seq=draw(st.integers(0, 2**64 - 1)),
        stamp_s=draw(fin),
        u_r=draw(pair),
        y_r=draw(pair),
        energy=draw(st.tuples(nonneg, nonneg)),
        ack_seq=draw(st.integers(0, 2**64 - 1)),
        ack_stamp_s=draw(fin) if has else math.nan,
        forward_delay_s=draw(fin) if has else math.nan,
        mode=draw(st.sampled_from(Mode)),
        encoder=draw(st.sampled_from(Encoder)),
        config_version=draw(st.integers(0, 2**32 - 1)),
        flags=flags,
        x_r=draw(pair),
        v_r=draw(pair),
        energy_received=draw(st.tuples(nonneg, nonneg)),
        energy_delivered=draw(st.tuples(nonneg, nonneg)),
        dissipation=draw(pair),
        termination=draw(pair),
    )


def _same(a: object, b: object) -> bool:
    """Dataclass equality treating NaN fields as equal."""
    return repr(a) == repr(b)


@given(commands)
def test_command_round_trip(cmd: OperatorCommand) -> None:
    data = encode(cmd)
    assert decode_command(data, cmd.vehicle_id) == cmd
    assert len(data) == 5 + len(cmd.vehicle_id) + 79 == encoded_size(Kind.COMMAND, cmd.vehicle_id)


@given(feedbacks())
def test_feedback_round_trip(fb: VehicleFeedback) -> None:
    data = encode(fb)
    assert _same(decode_feedback(data, fb.vehicle_id), fb)
    assert len(data) == 5 + len(fb.vehicle_id) + 195 == encoded_size(Kind.FEEDBACK, fb.vehicle_id)


@given(commands, feedbacks())
def test_unchecked_messages_are_the_checked_ones(cmd: OperatorCommand, fb: VehicleFeedback) -> None:
    """What the loops build without the checks is the same message, field for field and byte for
    byte, as the checked constructor builds from the same values."""
    for msg in (cmd, fb):
        fields = {k: getattr(msg, k) for k in msg.__dataclass_fields__}
        built = unchecked(type(msg), **fields)
        assert type(built) is type(msg)
        assert _same(built, msg)
        assert encode(built) == encode(msg)


def test_unchecked_refuses_missing_and_unknown_fields() -> None:
    cmd = OperatorCommand(
        vehicle_id="car0",
        session=7,
        seq=3,
        stamp_s=1.5,
        clock_offset_s=0.0,
        u_o=(0.1, -0.2),
        energy=(0.01, 0.0),
        mode=Mode.WAVE,
        encoder=Encoder.MATCHED,
        b=(7.5, 5.0),
    )
    fields = {k: getattr(cmd, k) for k in cmd.__dataclass_fields__}
    with pytest.raises(TypeError, match="missing \\['flags'\\]"):
        unchecked(OperatorCommand, **{k: v for k, v in fields.items() if k != "flags"})
    with pytest.raises(TypeError, match="unknown \\['speed'\\]"):
        unchecked(OperatorCommand, speed=1.0, **fields)


@given(ids, fin)
def test_time_reply_round_trip(vid: str, t: float) -> None:
    data = encode(TimeReply(vid, t))
    assert decode_time_reply(data) == TimeReply(vid, t)
    assert len(data) == encoded_size(Kind.TIME, vid)
    with pytest.raises(ValueError, match="no fixed size"):
        encoded_size(Kind.VIDEO, vid)


@settings(max_examples=200)
@given(commands, st.data())
def test_any_corruption_raises_only_wire_error(cmd: OperatorCommand, data: st.DataObject) -> None:
    raw = bytearray(encode(cmd))
    how = data.draw(st.sampled_from(["truncate", "extend", "flip", "garbage"]))
    if how == "truncate":
        raw = raw[: data.draw(st.integers(0, len(raw) - 1))]
    elif how == "extend":
        raw += data.draw(st.binary(min_size=1, max_size=8))
    elif how == "flip":
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
    else:
        raw = bytearray(data.draw(st.binary(max_size=200)))
    reason = None
    try:
        msg = decode(bytes(raw))
    except WireError as e:
        reason = e.reason
    else:
        assert isinstance(msg, OperatorCommand | VehicleFeedback | TimeReply)
    assert reason in (None, "malformed", "version", "vehicle")


def _cmd(**kw: object) -> OperatorCommand:
    base: dict[str, object] = dict(
        vehicle_id="car0", session=7, seq=1, stamp_s=1.0, clock_offset_s=0.0, u_o=(1.0, 0.0),
        energy=(0.0, 0.0), mode=Mode.WAVE, encoder=Encoder.MATCHED, b=(7.5, 5.0),
    )  # fmt: skip
    base.update(kw)
    return OperatorCommand(**base)  # type: ignore[arg-type]


def test_wrong_version_foreign_vehicle_and_kind_are_told_apart() -> None:
    data = bytearray(encode(_cmd()))
    data[2] = WIRE_VERSION + 1
    with pytest.raises(WireError) as e:
        decode(bytes(data))
    assert e.value.reason == "version"
    with pytest.raises(WireError) as e:
        decode_command(encode(_cmd()), "car1")
    assert e.value.reason == "vehicle"
    with pytest.raises(WireError) as e:
        decode_command(encode(TimeReply("car0", 1.0)), "car0")
    assert e.value.reason == "malformed"
    assert isinstance(e.value, ValueError)


def _patched(field_offset: int, fmt: str, value: object) -> bytes:
    data = bytearray(encode(_cmd()))
    struct.pack_into(fmt, data, 5 + 4 + field_offset, value)
    return bytes(data)


@pytest.mark.parametrize(
    ("offset", "fmt", "value"),
    [
        (12, "<d", math.nan),  # stamp_s
        (28, "<d", math.inf),  # u_o[0]
        (44, "<d", -1.0),  # energy[0] < 0
        (62, "<d", 0.0),  # b[0] = 0
        (70, "<d", -2.0),  # b[1] < 0
        (60, "<B", 9),  # unknown mode
        (61, "<B", 5),  # unknown encoder
        (78, "<B", 0x80),  # unknown flag bit
        (0, "<I", 0),  # session 0
    ],
)
def test_invalid_fields_are_malformed(offset: int, fmt: str, value: object) -> None:
    with pytest.raises(WireError) as e:
        decode_command(_patched(offset, fmt, value), "car0")
    assert e.value.reason == "malformed"


def test_constructors_validate() -> None:
    with pytest.raises(ValueError, match="b > 0"):
        _cmd(b=(0.0, 1.0))
    with pytest.raises(ValueError, match="vehicle id"):
        _cmd(vehicle_id="a/b")
    with pytest.raises(ValueError, match="NaN"):
        VehicleFeedback("car0", 0, 0, 0.0, (0, 0), (0, 0), (0, 0), 0, 1.0, 1.0, Mode.RAW,
                        Encoder.MATCHED, 0)  # fmt: skip


configs = st.builds(
    LinkConfig,
    vehicle_id=ids,
    version=st.integers(0, 2**32 - 1),
    delay_s=st.floats(0, 5),
    jitter_s=st.floats(0, MAX_JITTER_S),
    loss=st.floats(0, params.LOSS.upper),
    mode=st.sampled_from(Mode),
    encoder=st.sampled_from(Encoder),
    b=st.tuples(pos, pos),
    energy_guard=st.booleans(),
    predictor=st.sampled_from(Predictor),
    steering_predictor=st.sampled_from(Predictor),
)


@given(configs)
def test_link_config_round_trip(cfg: LinkConfig) -> None:
    assert LinkConfig.from_json(cfg.to_json(), cfg.vehicle_id) == cfg


@pytest.mark.parametrize(
    ("patch", "reason"),
    [
        ({"schema": 2}, "version"),
        ({"vehicle_id": "car1"}, "vehicle"),
        ({"delay_s": -0.1}, "malformed"),
        ({"delay_s": 6.0}, "malformed"),
        ({"loss": 1.0}, "malformed"),
        ({"mode": "warp"}, "malformed"),
        ({"b": {"speed": 0.0, "steering": 5.0}}, "malformed"),
        ({"b": [7.5, 5.0]}, "malformed"),
        ({"energy_guard": 1}, "malformed"),
        ({"version": -1}, "malformed"),
        ({"extra": 1}, "malformed"),
        ({"delay_s": "0.5"}, "malformed"),
        ({"steering_predictor": "oracle"}, "malformed"),
        ({"steering_predictor": None}, "malformed"),
    ],
)
def test_bad_link_configs(patch: dict[str, object], reason: str) -> None:
    obj = json.loads(LinkConfig("car0").to_json())
    obj.update(patch)
    with pytest.raises(WireError) as e:
        LinkConfig.from_json(json.dumps(obj), "car0")
    assert e.value.reason == reason


def test_a_config_without_the_steering_predictor_holds_steering() -> None:
    """A station that does not send ``steering_predictor`` gets the default on that channel."""
    obj = json.loads(LinkConfig("car0", steering_predictor=Predictor.MJ).to_json())
    assert obj["steering_predictor"] == "mj"
    del obj["steering_predictor"]
    assert LinkConfig.from_json(json.dumps(obj), "car0").steering_predictor is Predictor.ZOH


@pytest.mark.parametrize("text", [b"", b"\xff\xfe", b"[1, 2]", b"{", b"null", b'{"schema": 1}'])
def test_garbage_json_is_malformed_or_version(text: bytes) -> None:
    with pytest.raises(WireError):
        LinkConfig.from_json(text)
    with pytest.raises(WireError):
        Status.from_json(text)


def test_status_round_trip_and_issue_fields() -> None:
    st_ = Status(
        vehicle_id="car0", stamp_s=1.0, speed=2.0, yaw_rate=0.1, steering=-0.2, armed=True,
        estop=False, watchdog_tripped=False, link_ok=True, delay_forward_s=None, mode=Mode.WAVE,
        encoder=Encoder.MATCHED, predictor=Predictor.MJ, energy_guard=False, b=(7.5, 5.0), seq=3,
        backend="sim",
    )  # fmt: skip
    obj = json.loads(st_.to_json())
    for key in ("speed", "yaw_rate", "steering", "armed", "estop", "watchdog_tripped", "link_ok",
                "delay_forward_s", "mode", "b", "seq", "backend"):  # fmt: skip
        assert key in obj
    assert set(obj["dropped"]) == set(DROP_REASONS)
    assert Status.from_json(st_.to_json(), "car0") == st_
    # the setpoint the car was given rides along, and is optional when parsing
    moved = Status(**{**st_.__dict__, "setpoint": (1.5, -0.2)})
    assert Status.from_json(moved.to_json(), "car0").setpoint == (1.5, -0.2)
    del obj["setpoint"]
    assert Status.from_json(json.dumps(obj), "car0").setpoint == (0.0, 0.0)
    # each channel's predictor; the steering one optional when parsing
    both = Status(**{**st_.__dict__, "steering_predictor": Predictor.LINEAR})
    assert Status.from_json(both.to_json(), "car0").steering_predictor is Predictor.LINEAR
    del obj["steering_predictor"]
    assert Status.from_json(json.dumps(obj), "car0").steering_predictor is Predictor.ZOH


HEADER = "# x_m, y_m, w_tr_right_m, w_tr_left_m\n"


def test_track_message_round_trip_is_exact() -> None:
    track = generate_circuit(seed=5)
    msg = TrackMessage("car0", "backyard", track_csv_text(track))
    back = TrackMessage.from_json(msg.to_json(), "car0")
    assert back == msg
    got = back.track()
    assert got.name == "backyard"
    assert np.array_equal(got.xy, track.xy) and np.array_equal(got.w_left, track.w_left)


@pytest.mark.parametrize(
    ("patch", "reason", "text"),
    [
        ({"schema": 2}, "version", "schema"),
        ({"vehicle_id": "car1"}, "vehicle", "car1"),
        ({"name": ""}, "malformed", "track name"),
        ({"name": "a\nb"}, "malformed", "track name"),
        ({"csv": 3}, "malformed", "csv"),
        ({"extra": 1}, "malformed", "keys"),
    ],
)
def test_bad_track_messages(patch: dict[str, object], reason: str, text: str) -> None:
    obj = json.loads(
        TrackMessage("car0", "oval", "# x_m, y_m, w_tr_right_m, w_tr_left_m\n").to_json()
    )
    obj.update(patch)
    with pytest.raises(WireError, match=text) as e:
        TrackMessage.from_json(json.dumps(obj), "car0")
    assert e.value.reason == reason


def test_a_track_message_with_a_bad_csv_names_the_line() -> None:
    msg = TrackMessage(
        "car0", "bent", "# x_m, y_m, w_tr_right_m, w_tr_left_m\n0, 0, 1, 1\n1, x, 1, 1\n"
    )
    with pytest.raises(WireError, match=r"track 'bent':3: y_m is not a number") as e:
        msg.track()
    assert e.value.reason == "malformed"
    with pytest.raises(WireError, match="bytes"):
        TrackMessage.from_json(b" " * (TRACK_MAX_BYTES + 1), "car0")


def test_a_header_seen_before_is_still_checked_against_the_vehicle_and_the_body() -> None:
    data = encode(_cmd())
    assert decode_command(data, "car0") == _cmd()  # the header is now known
    with pytest.raises(WireError) as e:
        decode_command(data, "car1")
    assert e.value.reason == "vehicle"
    for cut in (len(data) - 1, 9, 8, 5):  # body short, no body, the vehicle id cut
        with pytest.raises(WireError) as e:
            decode_command(data[:cut], "car0")
        assert e.value.reason == "malformed", cut
    with pytest.raises(WireError) as e:  # the same header, another kind's body
        decode_feedback(data, "car0")
    assert e.value.reason == "malformed"
