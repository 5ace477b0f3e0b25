"""station.ownership: the role from the car's status and feedback, and the refusal text."""

from __future__ import annotations

import math
from typing import Any

from station.ownership import ownership
from teleop_core.modes import Encoder, Mode
from teleop_core.wire import FeedbackFlags, VehicleFeedback

ME, OTHER = 5, 9


def _fb(session: int | None) -> VehicleFeedback:
    ack = session is not None
    return VehicleFeedback(
        vehicle_id="car0", session=session or 0, seq=1, stamp_s=1.0, u_r=(0, 0), y_r=(0, 0),
        energy=(0, 0), ack_seq=1 if ack else 0, ack_stamp_s=1.0 if ack else math.nan,
        forward_delay_s=0.0 if ack else math.nan, mode=Mode.WAVE, encoder=Encoder.MATCHED,
        config_version=0, flags=FeedbackFlags.HAS_ACK if ack else FeedbackFlags.NONE,
    )  # fmt: skip


def _status(owner: int | None, free: bool = False, stamp: float = 50.0) -> dict[str, Any]:
    entry = None if owner is None else {"session": owner, "station": "st-b", "identity": "station",
                                        "since_s": 40.0}  # fmt: skip
    return {"stamp_s": stamp, "control": {"owner": entry, "free": free, "release": False,
                                          "requests": []}}  # fmt: skip


def test_roles() -> None:
    assert ownership("car0", ME, False, None, 0.0, None, 0.0).role == "unknown"
    assert ownership("car0", ME, True, _status(None, True), 0.0, _fb(None), 0.0).role == "free"
    assert ownership("car0", ME, True, _status(ME), 0.0, _fb(ME), 0.0).role == "owner"
    obs = ownership("car0", ME, True, _status(OTHER), 0.5, _fb(OTHER), 1000.0)
    assert obs.role == "observer"
    # the owner took the car 10 s (car clock) before the status, which is 0.5 s old
    assert obs.owner_since_unix_s == 1000.0 - 0.5 - 10.0
    assert obs.refusal() == "car0 is driven by st-b (station) since 1970-01-01 00:16:29 UTC"
    # the owner silent for the watchdog time: free, and this station's commands take the car
    assert ownership("car0", ME, True, _status(OTHER, True), 0.0, _fb(OTHER), 0.0).role == "free"


def test_the_feedback_decides_between_statuses_and_for_a_car_that_does_not_say() -> None:
    # a handover shows in the feedback first
    assert ownership("car0", ME, True, _status(OTHER), 0.0, _fb(ME), 0.0).role == "owner"
    no_control = {"stamp_s": 1.0}
    assert ownership("car0", ME, True, no_control, 0.0, _fb(OTHER), 0.0).role == "observer"
    assert ownership("car0", ME, True, no_control, 0.0, _fb(None), 0.0).role == "free"
    assert ownership("car0", ME, True, _status(ME), 0.0, None, 0.0).refusal() is None
