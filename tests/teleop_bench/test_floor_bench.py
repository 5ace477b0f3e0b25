"""``teleop-bench floor`` with real processes: two zenoh peers on loopback exchange the live
traffic at the loop rate, and each reports its CPU, split by thread; bad arguments exit 2
naming the argument. The floor itself is a benchmark figure (docs/performance.md), not asserted
here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from teleop_bench.floor import main as floor_main
from teleop_core.wire import Kind, encoded_size

BENCH = [sys.executable, "-c", "from teleop_bench.cli import entry; entry()", "floor"]
RATE_HZ = 200


def test_both_ends_exchange_the_traffic_and_report_their_cpu(tmp_path: Path) -> None:
    out = tmp_path / "floor.json"
    proc = subprocess.run(
        [*BENCH, "--duration", "2", "--rate", str(RATE_HZ), "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr
    fig = json.loads(out.read_text())
    assert fig["rate_hz"] == RATE_HZ and fig["duration_s"] == 2
    for end, kind in (("station", Kind.COMMAND), ("vehicle", Kind.FEEDBACK)):
        f = fig[end]
        assert f["payload_bytes"] == encoded_size(kind, "car0")
        # the other end publishes through the whole window (it lingers after its own)
        assert f["received_per_s"] == pytest.approx(RATE_HZ, rel=0.1), f
        assert 0 < f["cpu_pct"] < 100
        # each sample carries its sender's clock: its age on this machine is positive and far
        # below a second on loopback (a missing or wrong stamp gives nonsense either way)
        lat = f["latency_ms"]
        assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] < 1000, lat
        threads = f["threads_pct"]
        assert threads["loop"] > 0, threads  # the loop thread was found and ticked
        # the threads' shares add up to the process's: each thread's time is the scheduler's
        # (nanoseconds), and no thread of the floor's ends inside the window
        assert sum(threads.values()) == pytest.approx(f["cpu_pct"], abs=1.0), threads
    assert f"{RATE_HZ} Hz each way" in proc.stdout


@pytest.mark.parametrize(
    ("argv", "named"),
    [
        (["--rate", "0"], "--rate"),
        (["--duration", "x"], "--duration"),
        (["--rate", "9e9"], "--rate"),
    ],
)
def test_bad_arguments_exit_2_naming_them(
    argv: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        floor_main(argv)
    assert exc.value.code == 2
    assert named in capsys.readouterr().err


def test_a_json_path_in_a_missing_directory_exits_2(tmp_path: Path) -> None:
    assert floor_main(["--duration", "1", "--json", str(tmp_path / "no" / "f.json")]) == 2
