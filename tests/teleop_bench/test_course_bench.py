"""The bench's course scenario end to end: laps through each mode's law and channel, the
metrics in results.json, the claims, the driven-path plots, and bad course fields refused."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from matplotlib import image

from teleop_bench.cases import (
    COURSE_CASES,
    CaseError,
    builtin_cases,
    course_case_file,
    parse_cases,
)
from teleop_bench.cli import run

ROOT = Path(__file__).resolve().parents[2]
METRICS = {"lap_time_s", "completed", "lateral_rms_m", "lateral_max_m", "off_track_s",
           "heading_rms_rad", "lap_length_m"}  # fmt: skip


@pytest.fixture(scope="module")
def course_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A slice of the course matrix: the oval, Smith alone and the two contrasts, 0 and 1 s."""
    wanted = {"course-oval-wave+smith-0s", "course-oval-wave+smith-1s", "course-oval-raw-0s",
              "course-oval-raw-1s", "course-oval-wave-0s", "course-oval-wave-1s"}  # fmt: skip
    cases = [c for c in course_case_file()["cases"] if c["name"] in wanted]
    out = tmp_path_factory.mktemp("course")
    f = out / "cases.json"
    f.write_text(json.dumps({"cases": cases}))
    assert run([str(f), "--out", str(out), "--workers", "1"]) == 0
    doc: dict[str, Any] = json.loads((out / "results.json").read_text())
    doc["_out"] = out
    return doc


def test_the_shipped_course_matrix_is_the_generated_one() -> None:
    shipped = json.loads((ROOT / "teleop_bench" / "cases" / COURSE_CASES).read_text())
    assert shipped == course_case_file()
    specs = builtin_cases(COURSE_CASES)
    assert len(specs) == 7 * 5 * 3
    assert {(s.track, s.delay_s) for s in specs} == {
        (t, d) for t in ("oval", "figure_eight", "circuit") for d in (0, 0.25, 0.5, 1, 2)
    }


def test_course_metrics_in_results(course_run: dict[str, Any]) -> None:
    by = {c["name"]: c["course"] for c in course_run["cases"]}
    assert all(set(m) == METRICS for m in by.values())
    zero = by["course-oval-wave+smith-0s"]
    assert zero["completed"] and zero["off_track_s"] == 0
    assert 15.0 < zero["lap_time_s"] < 22.0  # the driver's speed plan takes 17.2 s
    assert zero["lateral_max_m"] < 1.1 - 0.15
    # raw at zero delay is the harness's case: the car steers the angle the driver commands
    assert by["course-oval-raw-0s"]["completed"]
    assert by["course-oval-raw-1s"]["completed"] is False
    assert by["course-oval-raw-1s"]["lap_time_s"] is None
    assert by["course-oval-raw-1s"]["lateral_max_m"] > 4.0


def test_course_claims(course_run: dict[str, Any]) -> None:
    claims = {c["id"]: c for c in course_run["claims"]}
    assert claims["15"]["passed"] is True, claims["15"]["details"]  # wave+smith at 1 s
    assert claims["16"]["passed"] is True, claims["16"]["details"]  # raw and wave do not
    assert claims["14"]["passed"] is None  # no wave+predictors cases in this slice
    assert "## Course laps" in (course_run["_out"] / "report.md").read_text()


def test_driven_paths_are_plotted_over_the_track(course_run: dict[str, Any]) -> None:
    out = course_run["_out"]
    for delay in ("0s", "1s"):
        png = image.imread(str(out / f"course-oval-{delay}.png"))
        assert png.shape[0] > 400 and png.shape[1] > 400
        # the track surface, borders and several coloured paths: not a blank figure
        assert np.unique(png.reshape(-1, png.shape[-1])[:, :3].round(2), axis=0).shape[0] > 20


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ({"scenario": "course", "track": "nowhere"}, "field 'track'"),
        ({"scenario": "course", "driver": {"reaction_s": -1.0}}, "reaction_s"),
        ({"scenario": "course", "driver": {"blink": 1.0}}, "field 'driver.blink'"),
        ({"scenario": "course", "seen_pose": "psychic"}, "field 'seen_pose'"),
    ],
)
def test_bad_course_fields_name_the_field(case: dict[str, Any], message: str) -> None:
    with pytest.raises(CaseError, match="case 0") as exc:
        parse_cases({"cases": [{"name": "bad", **case}]})
    assert message in str(exc.value)


@pytest.fixture(scope="module")
def default_mode_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The figure-eight in the default mode at 0 and 1 s, and at 1 s with the minimum-jerk
    predictor on the steering channel too."""
    base = {c["name"]: c for c in course_case_file()["cases"]}
    cases = [base[f"course-figure_eight-wave+predictors-{d}"] for d in ("0s", "1s")]
    cases.append({**cases[1], "name": "steering-mj-1s", "steering_predictor": "mj"})
    out = tmp_path_factory.mktemp("course-default")
    f = out / "cases.json"
    f.write_text(json.dumps({"cases": cases}))
    assert run([str(f), "--out", str(out), "--workers", "1", "--no-plots"]) == 0
    doc: dict[str, Any] = json.loads((out / "results.json").read_text())
    return doc


def test_the_default_mode_meets_the_course_goal(default_mode_run: dict[str, Any]) -> None:
    """The goal is claim 14 (default predictors only); extrapolating the driver's steering over
    the forward delay, as the minimum-jerk predictor would, loses it."""
    claims = {c["id"]: c for c in default_mode_run["claims"]}
    assert claims["14"]["passed"] is True, claims["14"]["details"]
    assert "steering-mj" not in claims["14"]["details"]
    by = {c["name"]: c["course"] for c in default_mode_run["cases"]}
    zero, mj = by["course-figure_eight-wave+predictors-0s"], by["steering-mj-1s"]
    met = (
        mj["completed"] and mj["off_track_s"] == 0 and mj["lap_time_s"] <= 1.15 * zero["lap_time_s"]
    )
    assert not met, mj
