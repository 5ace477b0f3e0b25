"""The simulator backend in the world: the car's pose on its track, the ``--track`` setting,
and the status fields that carry the pose (optional on the wire)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pydantic import ValidationError

from teleop_core.track import load_track, write_track_csv
from teleop_core.wire import Status, WireError
from vehicle_agent.backends import SimBackend
from vehicle_agent.cli import load_settings
from vehicle_agent.settings import VehicleSettings

DT = 0.005


def test_the_car_starts_on_the_track_and_its_progress_is_the_distance_driven() -> None:
    sim = SimBackend()
    assert sim.track.name == "oval"
    assert sim.pose == pytest.approx((0.0, -6.0, 0.0))
    distance = 0.0
    for _ in range(600):  # 3 s at 3 m/s setpoint, straight along the lower straight
        m = sim.apply(3.0, 0.0, DT)
        distance += m.speed_mps * DT
    x, y, h = sim.pose
    assert y == pytest.approx(-6.0) and h == 0.0
    assert x == pytest.approx(distance, rel=0.01)
    assert sim.progress_m == pytest.approx(x, abs=1e-6)
    assert not sim.off_track
    w = sim.world()
    assert w.pose == sim.pose and w.track == "oval" and w.progress_m == sim.progress_m


def test_steering_off_the_road_is_off_track() -> None:
    sim = SimBackend()
    for _ in range(400):  # full lock to the right from the start: off the 1.1 m half width
        sim.apply(2.0, -0.4, DT)
    assert sim.off_track
    assert sim.pose[2] < -0.5  # it turned right (clockwise)
    sim.reset_pose()
    assert sim.pose == pytest.approx((0.0, -6.0, 0.0)) and not sim.off_track


def test_track_setting_takes_a_name_or_a_file(tmp_path: pytest.TempPathFactory) -> None:
    f = tmp_path / "mine.csv"  # type: ignore[operator]
    write_track_csv(load_track("figure_eight"), f)
    assert VehicleSettings(track=str(f)).track == str(f)
    assert VehicleSettings().track == "oval"
    with pytest.raises(ValidationError, match="no track 'nowhere'"):
        VehicleSettings(track="nowhere")


def test_a_bad_track_exits_2_naming_the_setting(
    tmp_path: pytest.TempPathFactory, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.csv"  # type: ignore[operator]
    bad.write_text("# x_m, y_m, w_tr_right_m, w_tr_left_m\n0, 0, 1, 1\n1, x, 1, 1\n")
    with pytest.raises(SystemExit) as exc:
        load_settings(["--track", str(bad)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "track" in err and "bad.csv:3" in err


def _status(**kw: object) -> Status:
    base = Status.from_json(
        json.dumps(
            {
                "schema": 1, "vehicle_id": "car0", "stamp_s": 1.0, "speed": 0.0,
                "yaw_rate": 0.0, "steering": 0.0, "armed": False, "estop": False,
                "watchdog_tripped": False, "link_ok": False, "delay_forward_s": None,
                "mode": "wave", "encoder": "matched", "predictor": "mj", "energy_guard": True,
                "b": {"speed": 7.5, "steering": 5.0}, "seq": 0, "backend": "sim",
                "config_version": 0, "received": 0, "dropped": {}, "overruns": 0,
                **kw,
            }
        )
    )  # fmt: skip
    return base


def test_status_carries_the_pose_and_old_peers_stay_decodable() -> None:
    old = _status()  # a peer from before these fields
    assert old.pose is None and old.progress_m is None and old.off_track is None
    assert old.track is None
    new = _status(pose=[1.5, -6.0, 0.25], progress_m=81.0, off_track=True, track="oval")
    back = Status.from_json(new.to_json())
    assert back.pose == (1.5, -6.0, 0.25) and back.progress_m == 81.0
    assert back.off_track is True and back.track == "oval"
    assert json.loads(old.to_json())["pose"] is None


@pytest.mark.parametrize(
    "pose", [[1.0, 2.0], [1.0, "2", 3.0], [1.0, 2.0, True], "here", [1.0, 2.0, math.inf]]
)
def test_a_malformed_pose_is_refused(pose: object) -> None:
    doc = json.loads(_status().to_json())
    doc["pose"] = pose
    text = json.dumps(doc).replace("Infinity", "1e999")
    with pytest.raises(WireError, match="pose"):
        Status.from_json(text)


def test_pose_matches_the_bench_integration() -> None:
    """The backend's pose is the bench's Euler from the measurement before the plant step."""
    from teleop_core.world import Pose, pose_step

    sim = SimBackend()
    pose = Pose.of(0.0, -6.0, 0.0)
    for k in range(300):
        m0 = sim.measurement()
        sim.apply(2.0, 0.2 * math.sin(k * 0.05), DT)
        pose = pose_step(pose, m0.speed_mps, m0.yaw_rate_rps, DT)
    np.testing.assert_allclose(sim.pose, pose.as_array()[0], rtol=0, atol=1e-12)
