"""The station's video feed in-process, on real time and threads but without zenoh: frames
through its link emulator (delay, outage fault, malformed input), and the recordings' rate."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from station.runtime import StationRuntime
from station.settings import StationSettings
from station.video import ShownFrame, VideoFeed
from teleop_core.faults import Fault, FaultKind
from teleop_core.wire import VideoFrame, encode_video
from tests.station.live import wait_until

JPEG = b"\xff\xd8" + bytes(64) + b"\xff\xd9"


def frame(seq: int, captured_s: float) -> bytes:
    return encode_video(VideoFrame("car0", seq, captured_s, 0.001, 8, 8, JPEG))


def feed(timeout_s: float = 0.3) -> VideoFeed:
    return VideoFeed("car0", np.random.default_rng(0), lambda: 0.0, lambda: 0.0, timeout_s)


def test_frames_fall_due_after_the_configured_delay_and_bad_ones_are_counted() -> None:
    f = feed()
    f.configure(0.2, 0.0, 0.0)
    f.start()
    try:
        t0 = time.monotonic()
        f.submit(frame(0, t0))
        f.submit(b"TW\x02\x04\x04car0 garbage")
        f.submit(frame(1, t0 + 0.01))
        time.sleep(0.1)
        assert f.latest is None  # still in flight
        wait_until(lambda: f.latest is not None and f.latest.frame.seq == 1, 2, "frame 1")
        shown = f.latest
        assert shown is not None
        assert shown.released_s - shown.captured_s >= 0.2
        assert shown.released_s - shown.captured_s < 0.2 + 0.1
        assert f.dropped["malformed"] == 1 and f.received == 2
        # a stale frame (older than the one shown) is dropped by the emulator
        f.submit(frame(0, t0))
        wait_until(lambda: f.link.counters.stale + f.link.counters.duplicate >= 1, 2, "stale")
    finally:
        f.stop()


def test_an_outage_fault_stops_the_frames_until_it_is_cleared() -> None:
    f = feed(timeout_s=0.2)
    f.start()
    try:
        f.submit(frame(0, time.monotonic()))
        wait_until(lambda: f.latest is not None, 2, "the first frame")
        f.set_faults([Fault(id=1, kind=FaultKind.OUTAGE)])
        time.sleep(0.05)
        for k in range(1, 6):
            f.submit(frame(k, time.monotonic()))
            time.sleep(0.05)
        assert f.latest is not None and f.latest.frame.seq == 0
        assert f.link.counters.faulted == 5
        assert f.outage(time.monotonic())
        state = f.state(time.monotonic())
        assert state["outage"] and state["faulted"] == 5
        f.set_faults([])
        time.sleep(0.05)
        f.submit(frame(6, time.monotonic()))
        wait_until(lambda: f.latest is not None and f.latest.frame.seq == 6, 2, "frame 6")
        assert not f.outage(time.monotonic())
    finally:
        f.stop()


def test_recordings_keep_every_nth_frame(tmp_path: Path) -> None:
    rt = StationRuntime(
        StationSettings(record_dir=tmp_path, record_video_every=3, viser=False, seed=0)
    )
    path = rt.start_session_recording()
    t = time.monotonic()
    for k in range(9):
        vf = VideoFrame("car0", k, t + k / 30, 0.001, 8, 8, JPEG)
        rt._record_frame(ShownFrame(vf, t + k / 30, t + k / 30, t + k / 30))
    rt.stop_session_recording()
    with path.open("rb") as stream:
        images = list(make_reader(stream).iter_messages(topics=["/camera/image"]))
    assert len(images) == 3
