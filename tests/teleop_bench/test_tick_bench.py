"""``teleop-bench tick``: the in-process tick benchmark drives the car and reports its parts."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teleop_bench.cli import main
from teleop_bench.tick import main as tick_main

TICKS = 200
RATE_HZ = 200.0


def test_a_short_run_drives_the_car_and_writes_every_figure(tmp_path: Path) -> None:
    out = tmp_path / "tick.json"
    with pytest.raises(SystemExit) as done:
        main(["tick", "--ticks", str(TICKS), "--rate", str(RATE_HZ), "--json", str(out)])
    assert done.value.code == 0
    fig = json.loads(out.read_text())
    assert fig["driven"]["armed"] and fig["driven"]["speed_mps"] > 0.1
    for phase in ("warm", "paced"):
        for end in ("station", "vehicle"):
            f = fig[phase][end]
            # the hand-off is part of its tick, so no quantile of it can exceed the tick's
            assert 0 < f["handoff_us"]["p50"] <= f["tick_us"]["p50"]
            assert f["handoff_us"]["p50"] <= f["handoff_us"]["p90"]
    # the paced phase sleeps a period before each tick, the warm one does not
    assert fig["paced"]["wall_s"] >= TICKS / RATE_HZ > fig["warm"]["wall_s"]
    for end in ("station", "vehicle"):
        law = fig["law"][end]
        assert 0 < law["call_floor_us"]["p50"] < law["step_us"]["p50"]
        # the step alone after a pause still makes the call, whose warm cost is the floor
        for after in ("after_sleep_us", "after_spin_us"):
            alone = fig["law_paced"][end][after]
            assert law["call_floor_us"]["p50"] < alone["p50"] <= alone["p90"]
    # every part the breakdown names is still called once a tick (a renamed or moved part
    # would show no calls, a part called twice twice the ticks), and is part of its tick
    for end in ("station", "vehicle"):
        pp = fig["pieces_paced"][end]
        for name, part in pp["pieces"].items():
            assert part["calls"] == TICKS, (end, name, part["calls"])
            assert 0 < part["p50"] < pp["tick_us"]["p50"], (end, name)


@pytest.mark.parametrize(
    ("argv", "named"),
    [(["--ticks", "5"], "--ticks"), (["--ticks", "x"], "--ticks"), (["--rate", "0"], "--rate")],
)
def test_bad_arguments_exit_2_naming_the_option(
    argv: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        tick_main(argv)
    assert done.value.code == 2
    assert named in capsys.readouterr().err


def test_json_into_a_missing_directory_exits_2(tmp_path: Path) -> None:
    assert tick_main(["--ticks", "100", "--json", str(tmp_path / "no" / "f.json")]) == 2
