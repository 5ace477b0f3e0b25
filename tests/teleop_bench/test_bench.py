"""teleop-bench end to end: the paper matrix reproduces BENCH.md's claims, outputs have the
documented shape, and bad case files exit 2 naming the case and the field."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from matplotlib import image

from teleop_bench.cases import PAPER_CASES, builtin_cases
from teleop_bench.cli import run

ROOT = Path(__file__).resolve().parents[2]
SHARED_CASES = ROOT.parent / "shared" / "bench" / "paper_cases.json"


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("bench")
    assert run(["--out", str(out), "--no-plots"]) == 0
    doc: dict[str, Any] = json.loads((out / "results.json").read_text())
    doc["_out"] = out
    return doc


def test_every_claim_holds_on_the_paper_matrix(paper_run: dict[str, Any]) -> None:
    claims = paper_run["claims"]
    assert [c["id"] for c in claims] == [str(i) for i in range(1, 14)]
    for c in claims:
        assert c["passed"] is True, f"claim {c['id']}: {c['details']}"


def _summary(markdown: str) -> str:
    """The summary table between the report's '## Summary' and the next heading."""
    m = re.search(r"## Summary\n\n(.*?)\n\n?##", markdown, flags=re.S)
    assert m is not None, "no summary table"
    return m.group(1).strip()


def test_the_readme_table_is_the_report_of_this_run(paper_run: dict[str, Any]) -> None:
    """README.md's results table is generated from the report (between its markers) and must
    match what the model gives now; docs/bench-report.md is that run's report."""
    fresh = _summary((paper_run["_out"] / "report.md").read_text())
    readme = (ROOT / "README.md").read_text()
    m = re.search(r"<!-- bench-summary -->\n(.*?)\n<!-- /bench-summary -->", readme, flags=re.S)
    assert m is not None, "README.md has no bench-summary block"
    assert m.group(1).strip() == fresh, "README's table differs: regenerate it (docs/bench.md)"
    assert _summary((ROOT / "docs" / "bench-report.md").read_text()) == fresh


def test_results_json_has_the_documented_shape(paper_run: dict[str, Any]) -> None:
    cases = paper_run["cases"]
    paper = builtin_cases(PAPER_CASES)
    assert [c["name"] for c in cases[: len(paper)]] == [p.name for p in paper]
    assert isinstance(paper_run["sim_wall_s"], float)
    metric_keys = {
        "final",
        "settled",
        "settling_time_s",
        "overshoot_pct",
        "steady_state_error_pct",
        "iae",
    }
    for c in cases:
        assert set(c) >= {
            "name",
            "case",
            "vehicle",
            "operator",
            "channel_energy_min",
            "port_dissipation_min",
            "prediction_rms",
            "prediction_max_abs",
            "wall_s",
        }
        assert set(c["vehicle"]) == metric_keys and set(c["operator"]) == metric_keys
        assert c["case"]["dt_s"] == 0.001 and "b" in c["case"]  # defaults filled in
        raw = c["case"]["mode"] in ("raw", "raw+tdpa")
        assert (c["port_dissipation_min"] is None) == raw
        assert (c["prediction_rms"] is None) == (c["case"]["scenario"] != "maneuver")
        if not c["vehicle"]["settled"]:
            assert c["vehicle"]["settling_time_s"] is None


def test_report_lists_claims_and_cases(paper_run: dict[str, Any]) -> None:
    report = (paper_run["_out"] / "report.md").read_text()
    assert "## The paper's claims" in report
    for c in paper_run["cases"]:
        assert f"| {c['name']} |" in report


def test_packaged_matrix_is_the_shared_one() -> None:
    assert SHARED_CASES.exists(), "shared/ must be beside the checkout (as on CI)"
    ours = json.loads((ROOT / "teleop_bench" / "cases" / PAPER_CASES).read_text())
    assert ours == json.loads(SHARED_CASES.read_text())


def test_plots_one_png_per_scenario_and_delay(tmp_path: Path) -> None:
    cases = {
        "cases": [
            {
                "name": "a",
                "scenario": "step",
                "mode": "wave",
                "delay_s": 0.5,
                "duration_s": 3.0,
                "dt_s": 0.005,
            },
            {
                "name": "b",
                "scenario": "step",
                "mode": "wave+smith",
                "delay_s": 0.5,
                "duration_s": 3.0,
                "dt_s": 0.005,
            },
            {
                "name": "c",
                "scenario": "maneuver",
                "mode": "wave+mj",
                "delay_s": 0.2,
                "duration_s": 3.0,
                "dt_s": 0.005,
            },
        ]
    }
    f = tmp_path / "cases.json"
    f.write_text(json.dumps(cases))
    assert run([str(f), "--out", str(tmp_path / "o"), "--workers", "1"]) == 0
    pngs = sorted(p.name for p in (tmp_path / "o").glob("*.png"))
    assert pngs == ["maneuver-0p2s.png", "step-0p5s.png"]
    img = image.imread(tmp_path / "o" / "step-0p5s.png")
    assert img.shape[0] > 300 and img.std() > 0.01  # a real picture, not a blank canvas
    assert "![step-0p5s.png](step-0p5s.png)" in (tmp_path / "o" / "report.md").read_text()


BAD = [
    ({"name": "x", "colour": 1}, "field 'colour'"),
    ({"name": "x", "delay_s": "1"}, "field 'delay_s'"),
    ({"name": "x", "delay_s": -0.5}, "field 'delay_s'"),
    ({"name": "x", "b": 0}, "field 'b'"),
    ({"name": "x", "vehicle": {"v_max": -1}}, "field 'vehicle.v_max'"),
    ({"name": "x", "mode": "wave+smith", "encoder": "reflecting"}, "encoder 'matched'"),
    ({"name": "x", "scenario": "tracking", "encoder": "reflecting"}, "scenario 'tracking'"),
    ({"name": "x", "delay_trace": "no-such-trace"}, "field 'delay_trace'"),
    ({"name": "x", "delay_ramp": {"from_s": 9.0, "to_s": 0.1}}, "field 'delay_ramp.from_s'"),
    ({"name": "x", "mode": "warp"}, "field 'mode'"),
    ({"delay_s": 1.0}, "field 'name'"),
    ({"name": "x", "step": 0.0}, "field 'step'"),
    ({"name": "x", "maneuver": {"min_rest_s": 2.0, "max_rest_s": 1.0}}, "field 'maneuver'"),
    ({"name": "x", "scenario": "maneuver", "step": 0.0}, "field 'step'"),
    ({"name": "x", "scenario": "tracking", "target_speed": 0.0}, "field 'target_speed'"),
]


@pytest.mark.parametrize(("case", "message"), BAD)
def test_bad_case_exits_2_naming_case_and_field(
    tmp_path: Path, case: dict[str, Any], message: str
) -> None:
    f = tmp_path / "bad.json"
    f.write_text(json.dumps({"cases": [{"name": "fine"}, case]}))
    proc = subprocess.run(
        [sys.executable, "-m", "teleop_bench", str(f), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "case 1" in proc.stderr and message in proc.stderr
    assert not (tmp_path / "o" / "results.json").exists()


def test_nan_is_refused(tmp_path: Path) -> None:
    f = tmp_path / "nan.json"
    f.write_text('{"cases": [{"name": "n", "delay_s": NaN}]}')
    proc = subprocess.run(
        [sys.executable, "-m", "teleop_bench", str(f)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2 and "NaN" in proc.stderr


def test_check_flag_fails_when_a_claim_fails(tmp_path: Path) -> None:
    # raw tracking settling at 0.5 s contradicts claim 1: make the loop slow enough to be stable
    cases = {
        "cases": [
            {
                "name": "r0",
                "scenario": "tracking",
                "mode": "raw",
                "duration_s": 20.0,
                "dt_s": 0.005,
                "operator": {"kp": 0.02, "ki": 0.02},
            },
            {
                "name": "r5",
                "scenario": "tracking",
                "mode": "raw",
                "delay_s": 0.5,
                "duration_s": 20.0,
                "dt_s": 0.005,
                "operator": {"kp": 0.02, "ki": 0.02},
            },
        ]
    }
    f = tmp_path / "cases.json"
    f.write_text(json.dumps(cases))
    assert run([str(f), "--out", str(tmp_path / "o"), "--no-plots", "--workers", "1"]) == 0
    assert (
        run([str(f), "--out", str(tmp_path / "o"), "--no-plots", "--workers", "1", "--check"]) == 1
    )


def test_the_comparators_ranking_lists_each_mode_once_at_the_default_b() -> None:
    """A b sweep in a case file does not turn the per-delay ranking into a list of its cases."""
    from teleop_bench.claims import claim_comparators
    from teleop_core.modes import Mode
    from teleop_core.sim import SimCase, simulate

    cases = [
        SimCase(name=f"{m}-b{b}", scenario="tracking", mode=m, delay_s=0.0, duration_s=4.0, b=b)
        for m, b in ((Mode.WAVE, 7.5), (Mode.WAVE, 3.0), (Mode.WAVE, 12.0), (Mode.WAVE_FILTER, 7.5))
    ]
    ranking = claim_comparators(simulate(cases)).details.split("ranking: ")[1]
    assert ranking.startswith("0 s: ")
    assert ranking.count("wave ") == 1 and ranking.count("wave+filter ") == 1, ranking
