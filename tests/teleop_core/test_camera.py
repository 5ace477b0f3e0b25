"""The synthetic camera (teleop_core.camera) and the video frame's wire format."""

from __future__ import annotations

import math

import numpy as np
import pytest

from teleop_core.camera import (
    ASPHALT,
    CONE,
    GRASS,
    CameraScene,
    Intrinsics,
    prepare_scene,
    render,
)
from teleop_core.track import Track, load_track
from teleop_core.wire import (
    MAX_VIDEO_FRAME_BYTES,
    VideoFrame,
    WireError,
    decode_video,
    encode_video,
)

SMALL = Intrinsics(width=160, height=120)


@pytest.fixture(scope="module")
def oval_scene() -> tuple[Track, CameraScene]:
    track = load_track("oval")
    return track, prepare_scene(track, SMALL)


def start(track: Track) -> tuple[float, float, float]:
    return float(track.xy[0, 0]), float(track.xy[0, 1]), float(track.tangent[0])


def near(pixel: np.ndarray, color: tuple[int, int, int], tol: int = 12) -> bool:
    return bool(np.all(np.abs(pixel.astype(int) - np.array(color)) <= tol))


def test_the_camera_on_the_start_line_sees_road_ahead_and_sky_above(
    oval_scene: tuple[Track, CameraScene],
) -> None:
    track, scene = oval_scene
    img = render(scene, *start(track))
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    # the bottom centre is the asphalt under the car, the top row is sky (blue dominant)
    assert near(img[-1, 80], ASPHALT, tol=8), img[-1, 80]
    top = img[0].astype(int)
    assert np.all(top[:, 2] > top[:, 0] + 50)
    # the road narrows toward the horizon: fewer asphalt-grey columns near the horizon than at
    # the bottom
    grey = np.abs(img.astype(int) - np.array(ASPHALT)).max(axis=2) <= 10
    horizon = int(60 - SMALL.focal_px * math.tan(SMALL.pitch_rad))
    assert grey[-1].sum() > grey[horizon + 8].sum() > 0


def test_off_the_track_the_camera_sees_grass_and_turning_round_changes_the_view(
    oval_scene: tuple[Track, CameraScene],
) -> None:
    track, scene = oval_scene
    x, y, h = start(track)
    # 8 m to the right of the start line, looking away from the track: grass only below
    off = render(scene, x + 8 * math.sin(h), y - 8 * math.cos(h), h - math.pi / 2)
    bottom = off[-1, 80]
    assert any(near(bottom, g, tol=10) for g in GRASS), bottom
    ahead = render(scene, x, y, h)
    behind = render(scene, x, y, h + math.pi)
    assert not np.array_equal(ahead, behind)
    # the same pose renders the same image (pure), into a given buffer too
    out = np.zeros_like(ahead)
    assert render(scene, x, y, h, out) is out
    assert np.array_equal(out, ahead)


def test_cones_stand_beside_the_track(oval_scene: tuple[Track, CameraScene]) -> None:
    track, scene = oval_scene
    assert len(scene.cones) > 20
    # cone positions lie outside the borders, never on the road: distance to the centreline
    # beyond the half width
    d = np.min(np.linalg.norm(scene.cones[:, None, :] - track.xy[None], axis=2), axis=1)
    assert np.all(d > track.w_left.min())
    big = prepare_scene(track, Intrinsics(width=320, height=240))
    img = render(big, *start(track))
    orange = np.abs(img.astype(int) - np.array(CONE)).max(axis=2) <= 20
    assert orange.sum() > 10  # some cone is in view from the start line


def test_render_refuses_bad_arguments(oval_scene: tuple[Track, CameraScene]) -> None:
    _track, scene = oval_scene
    with pytest.raises(ValueError, match="finite pose"):
        render(scene, math.nan, 0.0, 0.0)
    with pytest.raises(ValueError, match="shape"):
        render(scene, 0.0, 0.0, 0.0, np.zeros((10, 10, 3), dtype=np.uint8))
    with pytest.raises(ValueError, match="width"):
        Intrinsics(width=8)
    with pytest.raises(ValueError, match="hfov"):
        Intrinsics(hfov_rad=3.2)


JPEG = b"\xff\xd8" + bytes(range(200)) + b"\xff\xd9"


def test_video_frames_round_trip_and_malformed_ones_are_refused() -> None:
    f = VideoFrame("car0", 7, 123.25, 0.004, 640, 480, JPEG)
    data = encode_video(f)
    assert decode_video(data, "car0") == f
    with pytest.raises(WireError) as e:
        decode_video(data, "car1")
    assert e.value.reason == "vehicle"
    for bad in (data[:10], data[: -len(JPEG)] + b"not a jpeg", b"XX" + data[2:]):
        with pytest.raises(WireError) as e:
            decode_video(bad, "car0")
        assert e.value.reason == "malformed"
    # a command is not a frame
    from teleop_core.wire import TimeReply, encode

    with pytest.raises(WireError, match="expected a video frame"):
        decode_video(encode(TimeReply("car0", 1.0)), "car0")
    with pytest.raises(ValueError, match="at most"):
        VideoFrame("car0", 0, 0.0, 0.0, 1, 1, b"\xff\xd8" + bytes(MAX_VIDEO_FRAME_BYTES))
    with pytest.raises(ValueError, match="finite"):
        VideoFrame("car0", 0, math.inf, 0.0, 1, 1, JPEG)
