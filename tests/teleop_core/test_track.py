"""Tracks: CSV format, shipped tracks, the generator and the projection (docs/course.md)."""

from __future__ import annotations

import math
import pathlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop_core.track import (
    SHIPPED,
    TRACKS_DIR,
    Track,
    figure_eight,
    generate_circuit,
    load_track,
    min_clearance_m,
    oval,
    project,
    read_track_csv,
    segments_intersect,
    write_track_csv,
)

OVAL = oval()
EIGHT = figure_eight()


def circle(radius: float, n: int, w_right: float = 1.0, w_left: float = 1.0) -> Track:
    a = np.arange(n) * (2 * np.pi / n)
    xy = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=-1)
    return Track("circle", xy, np.full(n, w_right), np.full(n, w_left))


# --- CSV ---------------------------------------------------------------------------------------


@settings(max_examples=25, deadline=None)
@given(
    st.floats(2.0, 50.0),
    st.integers(8, 300),
    st.floats(0.2, 3.0),
    st.floats(0.2, 3.0),
    st.floats(-1e3, 1e3),
)
def test_csv_round_trip_is_exact(
    tmp_path_factory: pytest.TempPathFactory,
    radius: float,
    n: int,
    wr: float,
    wl: float,
    offset: float,
) -> None:
    tr = circle(radius, n, wr, wl)
    tr = Track("t", tr.xy + offset, tr.w_right, tr.w_left)
    path = tmp_path_factory.mktemp("csv") / "t.csv"
    write_track_csv(tr, path)
    back = read_track_csv(path)
    assert back.name == "t"
    np.testing.assert_array_equal(back.xy, tr.xy)
    np.testing.assert_array_equal(back.w_right, tr.w_right)
    np.testing.assert_array_equal(back.w_left, tr.w_left)


def test_csv_layout_and_rounding(tmp_path: pathlib.Path) -> None:
    path = tmp_path / "oval.csv"
    write_track_csv(OVAL, path, decimals=4)
    lines = path.read_text().splitlines()
    assert lines[0] == "# x_m, y_m, w_tr_right_m, w_tr_left_m"
    assert len(lines) == len(OVAL) + 1
    back = read_track_csv(path)
    assert np.abs(back.xy - OVAL.xy).max() <= 0.5e-4 + 1e-12
    assert back.length == pytest.approx(OVAL.length, rel=1e-5)


def test_csv_tum_variants_read(tmp_path: pathlib.Path) -> None:
    """A byte-order mark, no spaces, extra comment lines, blank lines and an explicitly closed
    loop."""
    path = tmp_path / "t.csv"
    path.write_text(
        "\ufeff# a track from somewhere\n#x_m,y_m,w_tr_right_m,w_tr_left_m\n"
        "0,0,1,1.5\n\n10,0,1,1.5\n10,10,1.2,1.5\n0,10,1,1.5\n0,0,1,1.5\n"
    )
    tr = read_track_csv(path)
    assert len(tr) == 4
    assert tr.length == pytest.approx(40.0)
    assert tr.w_right[2] == 1.2 and tr.w_left[0] == 1.5


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("0,0,1,1\n1,0,1\n", r":2: require 4 fields"),
        ("0,0,1,1\n1,0,1,1\n1,x,1,1\n", r":3: y_m is not a number: 'x'"),
        ("0,0,1,1\n1,0,-1,1\n1,1,1,1\n", r":2: require w_tr_right_m > 0"),
        ("0,0,1,1\n1,0,1,0\n1,1,1,1\n", r":2: require w_tr_left_m > 0"),
        ("0,0,1,1\n1,nan,1,1\n1,1,1,1\n", r":2: require finite y_m"),
        ("# x_m, y_m, w_tr_left_m, w_tr_right_m\n0,0,1,1\n", r":1: require header columns"),
        ("0,0,1,1\n1,0,1,1\n", r"require at least 3 vertices, got 2"),
        ("0,0,1,1\n1,0,1,1\n1,0,1,1\n1,1,1,1\n", r"vertex 1 repeats"),
        ("", r"require at least 3 vertices, got 0"),
    ],
)
def test_csv_malformed_names_line_and_field(
    tmp_path: pathlib.Path, body: str, message: str
) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(ValueError, match=message) as err:
        read_track_csv(path)
    assert "bad.csv" in str(err.value)


def test_track_validates_arrays() -> None:
    xy = OVAL.xy
    with pytest.raises(ValueError, match="require xy of shape"):
        Track("t", xy[:, :1], OVAL.w_right, OVAL.w_left)
    with pytest.raises(ValueError, match="require widths of shape"):
        Track("t", xy, OVAL.w_right[:-1], OVAL.w_left)
    with pytest.raises(ValueError, match="require widths > 0"):
        Track("t", xy, -OVAL.w_right, OVAL.w_left)
    with pytest.raises(ValueError, match="require at least 3 vertices"):
        Track("t", xy[:2], OVAL.w_right[:2], OVAL.w_left[:2])


# --- shipped tracks and the generator ----------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_csv_is_the_builder_output(name: str) -> None:
    shipped = load_track(name)
    built = SHIPPED[name]()
    assert shipped.name == name and len(shipped) == len(built)
    assert np.abs(shipped.xy - built.xy).max() <= 0.5e-6 + 1e-12
    assert np.abs(shipped.w_left - built.w_left).max() <= 0.5e-6 + 1e-12
    np.testing.assert_allclose(shipped.curvature, built.curvature, atol=1e-3 * 0.5)
    assert load_track(TRACKS_DIR / f"{name}.csv").length == shipped.length


def test_load_track_unknown() -> None:
    with pytest.raises(ValueError, match="no track 'monza'"):
        load_track("monza")


def test_oval_geometry() -> None:
    r, straight = 6.0, 20.0
    assert OVAL.length == pytest.approx(2 * straight + 2 * math.pi * r, rel=1e-3)
    on_arc = np.abs(OVAL.xy[:, 0]) > straight / 2 + 0.2
    on_straight = np.abs(OVAL.xy[:, 0]) < straight / 2 - 0.2
    # A polygon inscribed in the arc: the turn over the chord, not the arc, 1e-5 off.
    np.testing.assert_allclose(OVAL.curvature[on_arc], 1 / r, rtol=1e-4)
    np.testing.assert_allclose(OVAL.curvature[on_straight], 0.0, atol=1e-9)
    assert not segments_intersect(OVAL)
    # Counter-clockwise: the heading turns by +2π over a lap.
    assert np.sum(OVAL.curvature * 0.5 * (OVAL.seg_len + np.roll(OVAL.seg_len, 1))) == (
        pytest.approx(2 * math.pi)
    )


def test_figure_eight_crosses_itself_once_with_zero_net_turn() -> None:
    assert segments_intersect(EIGHT)
    turn = np.sum(EIGHT.curvature * 0.5 * (EIGHT.seg_len + np.roll(EIGHT.seg_len, 1)))
    assert turn == pytest.approx(0.0, abs=1e-9)
    # The start is the tip of a lobe, far from the crossing at the origin.
    assert np.hypot(*EIGHT.xy[0]) > 10.0


def check_circuit(tr: Track) -> None:
    total = tr.w_left + tr.w_right
    assert total.min() >= 1.6 - 1e-9 and total.max() <= 2.4 + 1e-9
    assert 50.0 < tr.length < 120.0
    assert not segments_intersect(tr)
    assert np.abs(tr.curvature).max() <= 1 / 2.5
    assert min_clearance_m(tr.resampled(0.5), arc_m=3 * 2.4) >= 0
    np.testing.assert_array_equal(tr.xy[0], [0.0, 0.0])
    np.testing.assert_allclose(tr.seg_len, 0.1, rtol=1e-3)


@pytest.mark.parametrize("seed", [0, 1, 7, 18])
def test_generated_circuit_is_a_valid_f1tenth_track(seed: int) -> None:
    check_circuit(generate_circuit(seed))


@settings(max_examples=5, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_any_seed_gives_a_valid_track(seed: int) -> None:
    check_circuit(generate_circuit(seed))


def test_generator_is_reproducible_from_its_seed() -> None:
    a, b, c = generate_circuit(5), generate_circuit(5), generate_circuit(6)
    np.testing.assert_array_equal(a.xy, b.xy)
    assert len(a) != len(c) or not np.array_equal(a.xy, c.xy)


def test_min_clearance_sees_overlap() -> None:
    """A figure-eight's surface overlaps itself at the crossing: negative clearance."""
    assert min_clearance_m(EIGHT.resampled(0.5), arc_m=3 * 2.0) < 0
    assert min_clearance_m(OVAL.resampled(0.5), arc_m=3 * 2.2) > 0


# --- projection --------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-200.0, 200.0), min_size=1, max_size=20), st.sampled_from(["o", "8"]))
def test_point_on_centreline_projects_to_itself(s: list[float], which: str) -> None:
    tr = OVAL if which == "o" else EIGHT
    sa = np.array(s)
    p = tr.point_at(sa)
    pr = project(tr, p[:, 0], p[:, 1], tr.heading_at(sa), s_prev=sa)
    np.testing.assert_allclose(pr.lateral, 0.0, atol=1e-9)
    np.testing.assert_allclose(pr.s, sa, atol=1e-9)
    np.testing.assert_allclose(pr.heading_error, 0.0, atol=1e-9)
    assert not pr.off_track.any()


@settings(max_examples=50, deadline=None)
@given(st.floats(0.0, 77.0), st.floats(-2.0, 2.0), st.floats(-3.0, 3.0))
def test_lateral_offset_and_heading_error(s: float, d: float, dh: float) -> None:
    """A point moved ``d`` along the left normal has lateral error ``d`` (the oval's arcs have
    radius 6 > |d|), and the off-track flag is ``|d|`` beyond the 1.1 m half width."""
    sa = np.array([s])
    h = OVAL.heading_at(sa)
    p = OVAL.point_at(sa)[0] + d * np.array([-np.sin(h[0]), np.cos(h[0])])
    pr = project(OVAL, p[:1], p[1:], h + dh, s_prev=sa)
    assert pr.lateral[0] == pytest.approx(d, abs=2e-3)
    # the centreline is a polyline: off the line, the projection's heading is that of the
    # nearest segment, up to half a segment's turn away from heading_at(s)
    turn = np.abs(np.angle(np.exp(1j * np.diff(np.r_[OVAL.tangent, OVAL.tangent[0]]))))
    assert pr.heading_error[0] == pytest.approx(dh, abs=float(turn.max()) + 1e-9)
    if abs(abs(d) - 1.1) > 3e-3:
        assert bool(pr.off_track[0]) == (abs(d) > 1.1)
    margin = project(OVAL, p[:1], p[1:], h, s_prev=sa, margin_m=0.15)
    if abs(abs(d) - 0.95) > 3e-3:
        assert bool(margin.off_track[0]) == (abs(d) > 0.95)


def test_curvature_on_a_circle() -> None:
    n, r = 400, 5.0
    tr = circle(r, n)
    pr = project(tr, [0.0, 4.0], [5.0, 0.0], [math.pi, math.pi / 2])
    # The turn at each vertex, 2π/n, over the chord 2 r sin(π/n).
    np.testing.assert_allclose(pr.curvature, (2 * np.pi / n) / (2 * r * np.sin(np.pi / n)))
    assert pr.curvature[0] == pytest.approx(1 / r, rel=1e-4)
    assert pr.lateral[1] == pytest.approx(1.0, abs=1e-3)  # inside a CCW circle: left


@pytest.mark.parametrize("tr", [OVAL, EIGHT], ids=["oval", "figure_eight"])
def test_progress_is_monotone_and_unwrapped_over_laps(tr: Track) -> None:
    """Walking 2.5 laps along the centreline with a lateral wobble inside the track, each pose
    projected with the previous progress as hint: progress rises every step and ends at the
    distance walked (it counts laps)."""
    s = np.linspace(0.0, 2.5 * tr.length, 5000)
    h = tr.heading_at(s)
    wobble = 0.6 * np.sin(s / 3.0)
    p = tr.point_at(s) + wobble[:, None] * np.stack([-np.sin(h), np.cos(h)], axis=-1)
    prev = np.array([0.0])
    out = []
    for k in range(len(s)):
        prev = project(tr, p[k : k + 1, 0], p[k : k + 1, 1], h[k : k + 1], s_prev=prev).s
        out.append(prev[0])
    prog = np.array(out)
    assert (np.diff(prog) > 0).all()
    assert prog[-1] == pytest.approx(s[-1], abs=0.7)


def uneven(tr: Track) -> Track:
    """``tr`` with an extra vertex 1 mm after the first: a tiny segment makes the index window
    span the whole loop, so only the arc-length limit keeps the search local."""
    extra = tr.xy[0] + 1e-3 * tr.seg_dir[0]
    xy = np.concatenate([tr.xy[:1], extra[None], tr.xy[1:]])
    wr = np.concatenate([tr.w_right[:1], tr.w_right])
    wl = np.concatenate([tr.w_left[:1], tr.w_left])
    return Track(tr.name, xy, wr, wl)


@pytest.mark.parametrize("tr", [EIGHT, uneven(EIGHT)], ids=["even", "uneven"])
def test_figure_eight_crossing_does_not_jump_branches(tr: Track) -> None:
    """Through the crossing, 0.8 m left of the centreline (on the track): the windowed projection
    follows the branch driven; the global nearest-point search jumps to the other branch there,
    which is why the hint exists."""
    s_cross = np.array(
        [s for s in np.arange(0, tr.length, 0.05) if np.hypot(*tr.point_at(s)) < 0.05]
    )
    s0 = float(s_cross[0])
    s = np.linspace(s0 - 3.0, s0 + 3.0, 241)
    h = tr.heading_at(s)
    p = tr.point_at(s) + 0.8 * np.stack([-np.sin(h), np.cos(h)], axis=-1)
    prev = np.array([s[0]])
    windowed = []
    for k in range(len(s)):
        prev = project(tr, p[k : k + 1, 0], p[k : k + 1, 1], h[k : k + 1], s_prev=prev).s
        windowed.append(prev[0])
    step = s[1] - s[0]
    assert np.abs(np.diff(windowed)).max() < 3 * step
    assert np.abs(np.array(windowed) - s).max() < 0.5
    global_s = project(tr, p[:, 0], p[:, 1], h).s
    gap = np.abs(np.mod(global_s - s + tr.length / 2, tr.length) - tr.length / 2)
    assert gap.max() > 10.0


def test_project_refuses_a_window_that_spans_branches() -> None:
    with pytest.raises(ValueError, match="require 0 < window_m < length/2"):
        project(EIGHT, [0.0], [0.0], [0.0], s_prev=[0.0], window_m=EIGHT.length / 2)
    with pytest.raises(ValueError, match="require margin_m >= 0"):
        project(EIGHT, [0.0], [0.0], [0.0], margin_m=-0.1)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_borders_are_at_the_widths(name: str) -> None:
    tr = load_track(name)
    right, left = tr.borders()
    for border, want in ((left, tr.w_left), (right, -tr.w_right)):
        pr = project(tr, border[:, 0], border[:, 1], tr.tangent, s_prev=tr.s)
        np.testing.assert_allclose(pr.lateral, want, atol=2e-3)


def test_resampled_keeps_the_shape() -> None:
    coarse = OVAL.resampled(0.5)
    assert coarse.length == pytest.approx(OVAL.length, rel=1e-3)
    pr = project(OVAL, coarse.xy[:, 0], coarse.xy[:, 1], coarse.tangent)
    assert np.abs(pr.lateral).max() < 1e-9
