"""The car's camera sources: settings and their errors, the V4L2 path against a fake PyAV at
the hardware boundary, the sim backend's pose, and the streamer's frames and size cap."""

from __future__ import annotations

import logging
import time
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import simplejpeg

from teleop_core.camera import Intrinsics
from teleop_core.wire import decode_video
from vehicle_agent.backends import SimBackend, make_backend
from vehicle_agent.camera import (
    CameraError,
    CameraStreamer,
    Shot,
    SimCamera,
    V4l2Camera,
    open_camera,
)
from vehicle_agent.cli import _camera, camera_args, load_settings, main


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--camera", "webcam"], "camera"),
        (["--camera", "sim", "--backend", "vesc"], "camera"),
        (["--camera-fps", "0"], "camera-fps"),
        (["--camera-width", "99999"], "camera-width"),
        (["--video-max-frame-bytes", "10"], "video-max-frame-bytes"),
        (["--camera-priority", "high"], "camera-priority"),
    ],
)
def test_bad_camera_settings_exit_2_naming_the_setting(
    argv: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as e:
        load_settings(argv)
    assert e.value.code == 2
    assert named in capsys.readouterr().err


def test_a_missing_v4l2_device_exits_1_naming_it(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.ERROR, logger="vehicle_agent"):
        assert main(["--camera", "/dev/video-does-not-exist", "--log-level", "ERROR"]) == 1
    assert "cannot open camera /dev/video-does-not-exist" in caplog.text


class FakeAv:
    """PyAV's ``av.open`` for a V4L2 device: records its arguments; ``mjpeg`` says whether
    the camera accepts MJPEG (else it offers raw YUYV, decoded to RGB)."""

    def __init__(self, mjpeg: bool) -> None:
        self.mjpeg = mjpeg
        self.calls: list[tuple[str, str, dict[str, str]]] = []

    def open(self, device: str, format: str, options: dict[str, str]) -> Any:
        self.calls.append((device, format, options))
        if options.get("input_format") == "mjpeg" and not self.mjpeg:
            raise OSError(22, "Invalid argument")
        codec = "mjpeg" if self.mjpeg else "rawvideo"
        ctx = SimpleNamespace(name=codec, width=64, height=48)
        stream = SimpleNamespace(codec_context=ctx)
        rgb = np.full((48, 64, 3), 200, dtype=np.uint8)
        jpeg = simplejpeg.encode_jpeg(rgb, colorspace="RGB")

        class Packet:
            size = len(jpeg)

            def __bytes__(self) -> bytes:
                return jpeg

            def decode(self) -> list[Any]:
                return [SimpleNamespace(to_ndarray=lambda format: rgb)]

        return SimpleNamespace(
            streams=SimpleNamespace(video=[stream]),
            demux=lambda s: iter([Packet(), Packet()]),
            close=lambda: None,
        )


@pytest.mark.parametrize("mjpeg", [True, False])
def test_v4l2_asks_for_size_rate_and_mjpeg_and_falls_back(
    monkeypatch: pytest.MonkeyPatch, mjpeg: bool
) -> None:
    import av

    fake = FakeAv(mjpeg)
    monkeypatch.setattr(av, "open", fake.open)
    cam = V4l2Camera("/dev/video7", 640, 480, 30.0, 80)
    options = {"video_size": "640x480", "framerate": "30"}
    expected = [("/dev/video7", "v4l2", {**options, "input_format": "mjpeg"})]
    if not mjpeg:
        expected.append(("/dev/video7", "v4l2", options))
    assert fake.calls == expected
    shot = cam.grab()
    assert (shot.width, shot.height) == (64, 48)
    assert simplejpeg.decode_jpeg(shot.jpeg).shape == (48, 64, 3)
    cam.grab()
    with pytest.raises(CameraError, match="the stream ended"):
        cam.grab()
    cam.close()


def test_v4l2_failure_names_the_device_and_the_cause(monkeypatch: pytest.MonkeyPatch) -> None:
    import av

    def refuse(device: str, format: str, options: dict[str, str]) -> Any:
        raise PermissionError(13, "Permission denied", device)

    monkeypatch.setattr(av, "open", refuse)
    with pytest.raises(CameraError, match=r"cannot open camera /dev/video3: .*Permission denied"):
        open_camera("/dev/video3", 640, 480, 30, 80, None)
    with pytest.raises(CameraError, match="no simulated pose"):
        open_camera("sim", 640, 480, 30, 80, None)
    assert open_camera("none", 640, 480, 30, 80, None) is None


def test_the_sim_camera_looks_at_the_backends_track_from_its_pose() -> None:
    settings, _ = load_settings(["--camera", "sim", "--track", "figure_eight"])
    backend = make_backend(settings)
    assert isinstance(backend, SimBackend)
    args = camera_args(settings)
    assert args.track == "figure_eight" and args.priority == "idle"
    camera = _camera(settings)
    assert camera is not None
    frames: list[bytes] = []
    try:
        camera.wait_open()
        camera.start(frames.append)

        def frame_at(pose: tuple[float, float, float], offset: float) -> np.ndarray:
            camera.write_pose(*pose, offset)
            time.sleep(0.2)  # frames rendered before the new pose have passed
            n = len(frames)
            deadline = time.monotonic() + 30
            while len(frames) < n + 2 and time.monotonic() < deadline:
                time.sleep(0.02)
            assert len(frames) >= n + 2, "the camera process sends frames"
            f = decode_video(frames[-1], "car0")
            assert abs(f.capture_stamp_s - offset - time.monotonic()) < 5  # the shared offset
            return simplejpeg.decode_jpeg(f.jpeg)

        first = frame_at(backend.pose, 0.0)
        for _ in range(400):
            backend.apply(2.0, 0.2, 0.005)
        assert backend.pose[2] != 0.0
        moved = frame_at(backend.pose, 100.0)
        assert first.shape == moved.shape == (480, 640, 3)
        assert np.abs(first.astype(int) - moved.astype(int)).mean() > 5  # it moved with the car
        direct = SimCamera(backend.track, Intrinsics(640, 480), lambda: backend.pose, 80)
        same = simplejpeg.decode_jpeg(direct.grab().jpeg)
        assert np.abs(same.astype(int) - moved.astype(int)).mean() < 2  # the pose it was given
    finally:
        camera.stop()


class Source:
    name = "test"

    def __init__(self, size: int) -> None:
        self.size = size
        self.closed = False

    def grab(self) -> Shot:
        return Shot(b"\xff\xd8" + bytes(self.size), 8, 8, time.monotonic())

    def close(self) -> None:
        self.closed = True


def test_the_streamer_stamps_numbers_and_caps_frames() -> None:
    sent: list[bytes] = []
    small = CameraStreamer("car0", Source(100), 100.0, 1024, sent.append, lambda: 5.0)
    small.start()
    deadline = time.monotonic() + 5
    while len(sent) < 5 and time.monotonic() < deadline:
        time.sleep(0.01)
    small.stop()
    frames = [decode_video(d, "car0") for d in sent[:5]]
    assert [f.seq for f in frames] == list(range(5))
    assert all(abs(f.capture_stamp_s - 5.0 - time.monotonic()) < 5 for f in frames)
    assert small.source.closed  # type: ignore[attr-defined]
    big: list[bytes] = []
    capped = CameraStreamer("car0", Source(5000), 100.0, 1024, big.append)
    capped.start()
    deadline = time.monotonic() + 5
    while capped.oversize < 3 and time.monotonic() < deadline:
        time.sleep(0.01)
    capped.stop()
    assert capped.oversize >= 3 and big == [] and capped.stats()["sent"] == 0
