"""The station's world for the views: the car's status pose, its trail, the ghost, the track."""

from __future__ import annotations

import numpy as np
import pytest

from station.operator import Measured, Snapshot
from station.world import TRAIL_POINTS, WorldView, polyline_segments, surface_mesh
from teleop_core.modes import Encoder, Mode, Predictor
from teleop_core.wire import Status


def _status(pose: tuple[float, float, float] | None, track: str | None = "oval") -> Status:
    return Status(
        vehicle_id="car0", stamp_s=0.0, speed=0.0, yaw_rate=0.0, steering=0.0, armed=True,
        estop=False, watchdog_tripped=False, link_ok=True, delay_forward_s=0.0, mode=Mode.WAVE,
        encoder=Encoder.MATCHED, predictor=Predictor.MJ, energy_guard=True, b=(7.5, 5.0),
        seq=0, backend="sim", pose=pose, progress_m=0.0, off_track=False, track=track,
    )  # fmt: skip


def test_the_track_the_trail_and_no_ghost_without_smith() -> None:
    w = WorldView(history_steps=400)
    assert w.state()["pose"] is None and w.geometry() is None
    w.on_status(_status(None))  # a backend without a world: nothing changes
    assert w.state()["track"] is None
    for k in range(5):
        w.on_status(_status((0.1 * k, -6.0, 0.0)))
    st = w.state()
    assert st["track"] == "oval" and st["track_known"] and st["pose"] == [0.4, -6.0, 0.0]
    assert len(st["trail"]) == 5
    w.on_status(_status((0.41, -6.0, 0.0)))  # 1 cm: not a new trail point
    assert len(w.state()["trail"]) == 5
    g = w.geometry()
    assert g is not None and g["name"] == "oval" and abs(g["length_m"] - 77.7) < 0.1
    assert len(g["left"]) == len(g["right"]) > 100
    w.on_tick(Snapshot(t=0.0, tick=0), smith_on=False)
    w.on_tick(Snapshot(t=0.005, tick=1), smith_on=False)
    assert w.state()["ghost"] is None
    w.on_status(_status((1.0, 2.0, 0.0), track="my_file_track"))  # unknown track: no geometry
    assert w.geometry() is None and w.state()["trail"] == [[1.0, 2.0]]


def test_the_trail_is_numbered_and_sent_from_where_the_client_is() -> None:
    """A client that holds the trail up to ``trail_end`` gets only the newer points; one whose
    number the station no longer holds (fell behind the trail's length, or counted beyond it)
    gets the whole trail. The numbering goes on across a new track, so a client drops the old
    track's points."""
    w = WorldView(history_steps=400)
    points = [(float(k), 0.0, 0.0) for k in range(TRAIL_POINTS + 10)]
    for p in points[:5]:
        w.on_status(_status(p))
    st = w.state()
    assert (st["trail_start"], st["trail_from"], st["trail_end"]) == (0, 0, 5)
    assert w.state(3)["trail"] == [[3.0, 0.0], [4.0, 0.0]] and w.state(3)["trail_from"] == 3
    assert w.state(5)["trail"] == [] and w.state(5)["trail_from"] == 5
    assert len(w.state(6)["trail"]) == 5 and w.state(6)["trail_from"] == 0  # beyond the end
    for p in points[5:]:
        w.on_status(_status(p))
    st = w.state(2)  # points 0-9 dropped: the whole trail the station holds
    assert (st["trail_start"], st["trail_from"], st["trail_end"]) == (10, 10, TRAIL_POINTS + 10)
    assert st["trail"][0] == [10.0, 0.0] and len(st["trail"]) == TRAIL_POINTS
    assert w.state(TRAIL_POINTS + 9)["trail"] == [[float(TRAIL_POINTS + 9), 0.0]]
    w.on_status(_status((0.0, 0.0, 0.0), track="other"))  # a new track: the trail starts again
    st = w.state(TRAIL_POINTS + 10)
    assert st["trail_start"] == st["trail_from"] == TRAIL_POINTS + 10
    assert st["trail"] == [[0.0, 0.0]] and st["trail_end"] == TRAIL_POINTS + 11


def test_the_ghost_leads_the_car_by_the_models_motion_over_the_forward_delay() -> None:
    """Smith on: the model moving at 2 m/s straight ahead, a forward delay of 0.5 s: the ghost
    is 1 m ahead of the reported pose (heading along +x)."""
    w = WorldView(history_steps=400)
    w.on_status(_status((0.0, -6.0, 0.0)))
    m = Measured(delay_forward_s=0.5)
    for k in range(200):  # 1 s at 5 ms
        w.on_tick(Snapshot(t=k * 0.005, tick=k, yhat=(2.0, 0.0), measured=m), smith_on=True)
    ghost = w.state()["ghost"]
    assert ghost is not None
    assert ghost[0] == pytest.approx(1.0, abs=0.02) and ghost[1] == pytest.approx(-6.0)


def test_surface_and_borders_for_drawing() -> None:
    g = {"left": [[0, 1], [1, 1], [1, 2]], "right": [[0, -1], [1, -1], [2, 2]]}
    v, f = surface_mesh(g)
    assert v.shape == (6, 3) and f.shape == (6, 3) and f.min() == 0 and f.max() == 5
    seg = polyline_segments(g["left"], closed=True, z=0.5)
    assert seg.shape == (3, 2, 3)
    np.testing.assert_allclose(seg[-1], [[1, 2, 0.5], [0, 1, 0.5]])
    assert polyline_segments(g["left"], closed=False).shape == (2, 2, 3)
