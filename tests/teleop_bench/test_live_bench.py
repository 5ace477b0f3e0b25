"""``teleop-bench live`` end to end with real processes: a short run writes every documented
figure as a finite number with the run's settings; bad arguments exit 2 naming the argument;
SIGTERM stops the station and vehicle it started.

The performance goals themselves are measured by the benchmark (docs/performance.md), not
asserted here."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from teleop_bench import live

BENCH = [sys.executable, "-c", "from teleop_bench.cli import entry; entry()", "live"]
PAIRS = {
    "loop_jitter_p99_ms": ("station", "vehicle"),
    "added_latency_ms": ("p50", "p99"),
    "zenoh_baseline_ms": ("p50", "p99"),
    "delay_error_ms": ("p50", "p99"),
    "cpu_pct": ("station", "vehicle"),
    "rss_growth_mb": ("station", "vehicle"),
}


def test_short_live_run_writes_every_figure(tmp_path: Path) -> None:
    out = tmp_path / "out.json"
    proc = subprocess.run(
        [*BENCH, "--duration", "5", "--flood", "300", "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "added latency" in proc.stdout
    fig = json.loads(out.read_text())
    for key, fields in PAIRS.items():
        assert set(fig[key]) == set(fields), key
        for f in fields:
            assert isinstance(fig[key][f], float) and math.isfinite(fig[key][f]), (key, f)
    for loop in ("station", "vehicle"):
        assert set(fig["loop_jitter_ms"][loop]) == {"p50", "p99", "max"}
        assert fig["cpu_pct"][loop] > 0
    s = fig["settings"]
    assert s["duration_s"] == 5.0 and s["rate_hz"] == 200.0
    assert s["delays_s"] == [0.5, 1.0]
    assert s["payload_bytes"] > 0 and s["machine"]["python"]
    assert fig["samples"]["baseline"] > 0 and fig["samples"]["delay"] > 0
    for loop in ("station", "vehicle"):
        series = fig["rss_mb"]["every_30_s"][loop]
        assert series[0][0] == 0.0 and series[0][1] > 10  # MB of a Python process
        assert "SCHED" in fig["settings"]["scheduling"][loop]
    assert set(fig["rss_growth_by_phase_mb"]) == {"0", "0.5", "1"}
    for phase in fig["rss_growth_by_phase_mb"].values():
        assert set(phase) == {"station", "vehicle"}
        assert all(math.isfinite(v) for v in phase.values())
    for loop in ("station", "vehicle"):
        threads = fig["threads_pct"][loop]
        assert threads["loop"] > 0, threads  # each probe named its loop thread
        # the threads' shares add up to the process's (each thread's time the scheduler's, in
        # nanoseconds; the process's in 10 ms clock ticks, over the whole driven window)
        assert sum(threads.values()) == pytest.approx(fig["cpu_pct"][loop], abs=1.0), threads
    assert fig["threads_pct"]["station"]["main"] > 0  # the REST and WebSocket server
    over = fig["ticks_over_period"]
    for kind in ("station", "vehicle", "vehicle_fit_ticks"):
        assert 0 <= over[kind]["over"] <= over[kind]["ticks"], kind
    # the sine sweeps keep the minimum-jerk predictor fitting: some of the vehicle's ticks fit
    assert 0 < over["vehicle_fit_ticks"]["ticks"] < over["vehicle"]["ticks"]
    assert 0 < fig["fit_busy_ms"]["p50"] <= fig["fit_busy_ms"]["max"]
    fits = over["vehicle_fit_ticks"]
    assert fits["fit_cost_ms"] >= 0 and 0 <= fits["over_by_the_fit"] <= fits["over"]
    flood = fig["flood"]
    assert flood["rate_hz_asked"] == 300.0 and flood["rate_hz"] > 75  # a quarter: see test 9
    assert set(flood["status"]) == {"200"}
    for phase in ("before", "during"):
        assert math.isfinite(flood["station_loop_jitter_p99_ms"][phase])
    assert "flood" in proc.stdout


def _is_stack(p: psutil.Process) -> bool:
    """``p`` is the bench's station or vehicle. A child that has ended meanwhile (a zombie
    until the bench reaps it, or gone) is neither."""
    try:
        cmdline = " ".join(p.cmdline())
    except psutil.NoSuchProcess:  # ZombieProcess is one
        return False
    return any(m in cmdline for m in ("vehicle_agent.cli", "-m station"))


def test_sigterm_stops_the_stack_it_started() -> None:
    """``timeout 600 teleop-bench live ...`` ending early must not leave the station and the
    vehicle running (they did: SIGTERM skipped the bench's cleanup)."""
    proc = subprocess.Popen(
        [*BENCH, "--duration", "600"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    stack: list[psutil.Process] = []
    try:
        bench = psutil.Process(proc.pid)
        deadline = time.monotonic() + 60.0
        while len(stack) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
            stack = [c for c in bench.children() if _is_stack(c)]
        assert len(stack) == 2, "the bench did not start its station and vehicle in 60 s"
        time.sleep(2.0)  # both up and driven
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30.0) == 128 + signal.SIGTERM
        _, alive = psutil.wait_procs(stack, timeout=5.0)
        assert not alive, [p.cmdline() for p in alive]
    finally:
        for p in [proc_ for proc_ in stack if proc_.is_running()]:
            p.kill()  # a failed run must not leave its stack behind for the rest of the suite
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_growth_by_phase_sees_a_leak_and_not_a_step_between_phases() -> None:
    mb = 2**20
    # 1 sample/s: flat at 80 MB, a 2 MB step at t = 100 (more samples in flight), flat again
    step = [(float(t), 80 * mb + (2 * mb if t >= 100 else 0)) for t in range(200)]
    # the same, plus 10 kB/s from t = 100 on (a leak in the second phase)
    leak = [(t, r + (10_000 * int(t - 100) if t >= 100 else 0)) for t, r in step]
    windows = {"0": (10.0, 95.0), "0.5": (105.0, 199.0)}
    out = live.phase_growth({"station": step, "vehicle": leak}, windows, warmup_s=20.0)
    assert abs(out["0"]["station"]) < 1e-9 and abs(out["0.5"]["station"]) < 1e-9
    assert abs(out["0"]["vehicle"]) < 1e-9
    assert math.isclose(out["0.5"]["vehicle"], 94 * 10_000 / mb, rel_tol=1e-6)
    assert live.growth_mb(step, 20.0) > 1.0  # the whole-run figure counts the step


def test_rss_series_keeps_one_sample_per_spacing() -> None:
    samples = [(100.0 + 0.5 * i, (80 + i // 20) * 2**20) for i in range(200)]
    assert live.rss_series(samples, 30.0) == [[0.0, 80.0], [30.0, 83.0], [60.0, 86.0], [90.0, 89.0]]
    assert live.rss_series([], 30.0) == []


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["--duration", "0"], "--duration"),
        (["--duration", "soon"], "--duration"),
        (["--rate", "-5"], "--rate"),
        (["--rate", "nan"], "--rate"),
        (["--rate", "5000"], "--rate"),
        (["--flood", "0"], "--flood"),
        (["--flood", "many"], "--flood"),
        (["--json", "/nonexistent-dir/x.json"], "--json"),
        (["--bogus"], "--bogus"),
    ],
)
def test_bad_arguments_exit_2_naming_the_argument(
    args: list[str], named: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(live.main(args))
    assert exc.value.code == 2
    assert named in capsys.readouterr().err


def test_a_fitting_tick_counts_as_overrun_by_its_fit_only_within_the_fit_cost() -> None:
    period = 1e-3
    # all ticks: median 0.2 ms; the fitting ticks: median 0.25 ms, so the fit costs 0.05 ms
    every = [0.2e-3] * 9 + [0.25e-3] * 3
    fits = [0.25e-3, 0.25e-3, 0.25e-3, 1.03e-3, 1.2e-3]
    got = live.overrun_by_the_fit(fits, every, period)
    assert got["fit_cost_ms"] == pytest.approx(0.05)
    # 1.03 ms would have been 0.98 ms without its fit; 1.2 ms would have overrun anyway
    assert got["over_by_the_fit"] == 1
    assert live.overrun_by_the_fit([], every, period)["over_by_the_fit"] == 0
    # a fit that costs nothing (fitting ticks no busier than the rest) overruns nothing
    assert live.overrun_by_the_fit([1.03e-3], [2e-3] * 5, period) == {
        "fit_cost_ms": 0.0,
        "over_by_the_fit": 0,
    }
