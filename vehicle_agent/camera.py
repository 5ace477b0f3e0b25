"""The car's camera: a source (the simulator's synthetic camera or a V4L2 device) and the
streamer that captures, encodes and publishes its frames on ``teleop/<id>/video``.

The streamer is its own fixed-rate loop thread (``camera_fps``), never the control loop's: the
synthetic camera renders with the GIL released (numba ``nogil``), the JPEG encoder
(``simplejpeg``, libjpeg-turbo) releases it too, and the frames go out on a publisher of lower
priority than control traffic that drops them on congestion
(:func:`teleop_runtime.zenoh_io.declare_video_publisher`). A frame larger than
``video_max_frame_bytes`` is dropped and counted, never sent.

V4L2 cameras are read through PyAV (FFmpeg's ``v4l2`` input, the ``camera`` extra). A camera
that delivers MJPEG is passed through as it comes (no decode, no re-encode); any other pixel
format is converted to RGB and encoded here.
"""

from __future__ import annotations

import importlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from teleop_core.camera import CameraScene, Intrinsics, prepare_scene, render
from teleop_core.track import Track
from teleop_core.wire import VideoFrame, encode_video
from teleop_runtime.loop import FixedRateLoop
from teleop_runtime.perf import SampleRing

log = logging.getLogger(__name__)

Pose = tuple[float, float, float]


class CameraError(RuntimeError):
    """The camera cannot be opened or read; the message names the device and the cause."""


@dataclass(frozen=True)
class Shot:
    """One captured frame: the JPEG, its size in pixels, and when it was captured
    (``time.monotonic``, s)."""

    jpeg: bytes
    width: int
    height: int
    captured_s: float


class CameraSource(Protocol):
    """Captures one JPEG per :meth:`grab`, from the streamer's thread."""

    name: str

    def grab(self) -> Shot: ...

    def close(self) -> None: ...


def encode_jpeg(image: NDArray[np.uint8], quality: int) -> bytes:
    """RGB ``(H, W, 3)`` -> JPEG (libjpeg-turbo, 4:2:0, fast DCT)."""
    simplejpeg = importlib.import_module("simplejpeg")
    data: bytes = simplejpeg.encode_jpeg(
        image, quality=quality, colorspace="RGB", colorsubsampling="420", fastdct=True
    )
    return data


class SimCamera:
    """The synthetic forward camera (:mod:`teleop_core.camera`) at the simulated car's pose.

    ``pose`` is read once per frame (the sim backend's ``pose``: a tuple swapped whole by the
    control loop, so a read never sees half an update). The scene is prepared on the first
    grab, in the streamer's thread, so it never delays the agent's start.
    """

    name = "sim"

    def __init__(
        self, track: Track, intrinsics: Intrinsics, pose: Callable[[], Pose], quality: int
    ) -> None:
        self.track = track
        self.intrinsics = intrinsics
        self.pose = pose
        self.quality = quality
        self._scene: CameraScene | None = None
        self._image = np.empty((intrinsics.height, intrinsics.width, 3), dtype=np.uint8)

    def grab(self) -> Shot:
        if self._scene is None:
            self._scene = prepare_scene(self.track, self.intrinsics)
        captured = time.monotonic()
        x, y, heading = self.pose()
        render(self._scene, x, y, heading, self._image)
        jpeg = encode_jpeg(self._image, self.quality)
        return Shot(jpeg, self.intrinsics.width, self.intrinsics.height, captured)

    def close(self) -> None:
        self._scene = None


class V4l2Camera:
    """A V4L2 device (``/dev/videoN``) through PyAV, asked for ``width`` x ``height`` at
    ``fps`` in MJPEG (passed through) or, if the device cannot, any format it offers (encoded
    here)."""

    name = "v4l2"

    def __init__(self, device: str, width: int, height: int, fps: float, quality: int) -> None:
        self.device = device
        self.quality = quality
        try:
            av = importlib.import_module("av")
        except ImportError:
            raise CameraError(
                f"cannot open camera {device}: PyAV is not installed "
                "(pip install 'teleop-wave[camera]')"
            ) from None
        options = {"video_size": f"{width}x{height}", "framerate": f"{fps:g}"}
        self._container: Any = None
        last: Exception | None = None
        for extra in ({"input_format": "mjpeg"}, {}):
            try:
                self._container = av.open(device, format="v4l2", options={**options, **extra})
                break
            except (OSError, ValueError) as e:  # PyAV's errors derive from OSError
                last = e
        if self._container is None:
            raise CameraError(f"cannot open camera {device}: {last}") from None
        self._stream = self._container.streams.video[0]
        self._passthrough = self._stream.codec_context.name == "mjpeg"
        self._packets = self._container.demux(self._stream)
        log.info(
            "camera %s: %s %dx%d, %s",
            device,
            self._stream.codec_context.name,
            self._stream.codec_context.width,
            self._stream.codec_context.height,
            "MJPEG passed through" if self._passthrough else "encoded here",
        )

    def grab(self) -> Shot:
        try:
            for packet in self._packets:
                if packet.size == 0:
                    continue
                captured = time.monotonic()
                ctx = self._stream.codec_context
                if self._passthrough:
                    return Shot(bytes(packet), ctx.width, ctx.height, captured)
                for frame in packet.decode():
                    rgb = frame.to_ndarray(format="rgb24")
                    jpeg = encode_jpeg(rgb, self.quality)
                    return Shot(jpeg, rgb.shape[1], rgb.shape[0], captured)
        except (OSError, ValueError) as e:
            raise CameraError(f"camera {self.device}: {e}") from None
        raise CameraError(f"camera {self.device}: the stream ended")

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None


def open_camera(
    camera: str,
    width: int,
    height: int,
    fps: float,
    quality: int,
    pose: Callable[[], Pose] | None,
    track: Track | None = None,
) -> CameraSource | None:
    """The source ``camera`` names (``none``, ``sim``, a V4L2 device path); ``pose`` and
    ``track`` are the simulated car's (required for ``sim``). CameraError when it cannot be
    opened."""
    if camera == "none":
        return None
    if camera == "sim":
        if pose is None or track is None:
            raise CameraError("camera sim: the drive backend has no simulated pose")
        return SimCamera(track, Intrinsics(width=width, height=height), pose, quality)
    return V4l2Camera(camera, width, height, fps, quality)


class CameraStreamer:
    """Captures from ``source`` at ``fps`` in its own thread and hands each frame, encoded, to
    ``send`` (the video publisher's ``put``).

    ``clock`` is the vehicle clock the frames are stamped with (``time.monotonic`` plus an
    injected clock offset, like the feedback's stamps); it is read right after the capture.
    """

    def __init__(
        self,
        vehicle_id: str,
        source: CameraSource,
        fps: float,
        max_frame_bytes: int,
        send: Callable[[bytes], None],
        clock_offset_s: Callable[[], float] = lambda: 0.0,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.source = source
        self.max_frame_bytes = max_frame_bytes
        self.send = send
        self.clock_offset_s = clock_offset_s
        self.seq = 0
        self.sent = 0
        self.oversize = 0
        """Frames dropped for exceeding ``max_frame_bytes``."""
        self.errors = 0
        self.last_bytes = 0
        self.encode_s = SampleRing(1 << 12)
        """Capture -> JPEG ready, s, per frame (for the live benchmark)."""
        self.cpu_s = 0.0
        """CPU time of the streamer's thread so far (capture, encode, publish), s."""
        self.failed = threading.Event()
        self.error: str | None = None
        self._loop = FixedRateLoop(1.0 / fps, self._step, self._on_error, name="camera")

    def start(self) -> None:
        self._loop.start()

    def stop(self) -> None:
        self._loop.stop(timeout_s=2.0)
        self.source.close()

    @property
    def running(self) -> bool:
        return self._loop.running

    def _step(self, now_s: float) -> None:
        shot = self.source.grab()
        ready = time.monotonic()
        frame = VideoFrame(
            vehicle_id=self.vehicle_id,
            seq=self.seq,
            capture_stamp_s=shot.captured_s + self.clock_offset_s(),
            encode_s=max(ready - shot.captured_s, 0.0),
            width=shot.width,
            height=shot.height,
            jpeg=shot.jpeg,
        )
        self.seq += 1
        self.encode_s.add(frame.encode_s)
        self.last_bytes = len(shot.jpeg)
        if len(shot.jpeg) > self.max_frame_bytes:
            self.oversize += 1
        else:
            try:
                self.send(encode_video(frame))
                self.sent += 1
            except Exception as e:  # a failed put loses one frame, never the stream
                self.errors += 1
                log.warning("video publish failed: %s", e)
        self.cpu_s = time.thread_time()

    def _on_error(self, exc: BaseException) -> None:
        self.error = str(exc)
        log.error("camera stopped: %s (driving is not affected)", exc)
        self.failed.set()

    def stats(self) -> dict[str, Any]:
        return {
            "source": self.source.name,
            "frames": self.seq,
            "sent": self.sent,
            "oversize": self.oversize,
            "errors": self.errors,
            "last_bytes": self.last_bytes,
            "thread_cpu_s": self.cpu_s,
            "overruns": self._loop.overruns,
            "error": self.error,
        }
