"""``teleop-bench live --video``: its figures from the frames read and both runs."""

from __future__ import annotations

from teleop_bench.live import compare_video, video_figures


def test_the_benchs_video_figures() -> None:
    windows = {"0": (0.0, 10.0), "0.5": (20.0, 30.0)}
    frames = [(1.0 + k / 30, 0.004) for k in range(30)] + [(21.0 + k / 30, 0.51) for k in range(30)]
    v = video_figures(frames, windows, {}, 0.08)
    assert v["by_delay"]["0"]["age_minus_delay_ms"]["p50"] == 4.0
    assert abs(v["by_delay"]["0.5"]["age_minus_delay_ms"]["p99"] - 10.0) < 1e-6
    assert v["by_delay"]["0"]["fps_served"] == 3.0 and v["camera_cpu_pct"] == 8.0
    base = {
        "loop_jitter_p99_ms": {"station": 0.2, "vehicle": 0.3},
        "added_latency_ms": {"p99": 1.0},
        "delay_error_ms": {"p99": 0.5},
        "cpu_pct": {"station": 10.0, "vehicle": 10.0},
    }
    with_video = {**base, "loop_jitter_p99_ms": {"station": 0.25, "vehicle": 0.3}, "video": v,
                  "cpu_pct": {"station": 11.0, "vehicle": 18.0}}  # fmt: skip
    c = compare_video(base, with_video)
    assert abs(c["control_change"]["loop_jitter_p99_ms"]["station"] - 0.05) < 1e-9
    assert c["video"]["vehicle_cpu_rise_pct"] == 8.0
