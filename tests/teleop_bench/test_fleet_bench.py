"""``teleop-bench fleet``: its settings are checked before anything starts (exit 2 naming the
setting), and a tiny run (two cars and two stations through an in-process router, one second
measured) gives figures for both directions and both loops."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from teleop_bench.fleet import main


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--cars", "0"], "--cars"),
        (["--cars", "65"], "--cars"),
        (["--duration", "0"], "--duration"),
        (["--rate", "nan"], "--rate"),
        (["--warmup", "-1"], "--warmup"),
        (["--json", "/nonexistent/dir/x.json"], "--json"),
    ],
)
def test_bad_settings_exit_2_naming_them(
    argv: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    assert named in capsys.readouterr().err


def test_two_cars_through_the_router(tmp_path: Path) -> None:
    out = tmp_path / "fleet.json"
    assert main(["--cars", "2", "--duration", "1", "--warmup", "1", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    (run,) = doc["runs"]
    assert run["cars"] == 2 and run["topology"] == "router" and run["cars_armed"] == 2
    for key in ("command_arrival_ms", "feedback_arrival_ms"):
        # 50 Hz for 1 s from each of 2 senders (100), give or take the edges of the window
        assert run[key]["n"] >= 80 and 0 < run[key]["p50"] < 50, (key, run[key])
    for side in ("vehicle", "station"):
        assert math.isfinite(run["loop_jitter_ms"][side]["p99"])
    assert doc["command"].startswith("teleop-bench fleet --cars 2")
