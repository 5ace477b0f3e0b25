"""Race tracks: a closed centreline with left and right widths, and the geometry a driver and a
lap metric need (docs/course.md).

A :class:`Track` is a closed polyline of ``N`` vertices ``(x, y)`` in metres, not repeating the
first vertex at the end, with the track's width to the right and to the left of each vertex (m,
perpendicular to the direction of travel). Between vertices everything is linear in arc length.

File format: the CSV layout of the TUM global raceline tools and the F1TENTH racetracks
(``# x_m, y_m, w_tr_right_m, w_tr_left_m`` as a comment header, one vertex a line, the loop
closed implicitly); see :func:`read_track_csv`.

Projection (:func:`project`) of ``B`` poses gives the progress ``s`` along the centreline
(m, unwrapped across laps), the signed lateral error (m, positive left of the centreline), the
heading error (rad, wrapped to ``[-π, π)``), the curvature at ``s`` (1/m, positive turning left)
and the off-track flag. Given the previous progress it searches only the segments within
``window_m`` of it, so on a self-crossing track (the figure-eight) the projection follows the
branch the car is on instead of jumping to the nearer vertex of the other branch.

Shipped tracks (``teleop_core/tracks/*.csv``, :func:`load_track` by name): ``oval`` (a stadium),
``figure_eight`` (a lemniscate of Gerono) and ``circuit`` (:func:`generate_circuit` with seed 18).
The files are written by :func:`write_shipped_tracks` (``python -m teleop_core.track``).
"""

from __future__ import annotations

import math
import pathlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

TRACKS_DIR = pathlib.Path(__file__).resolve().parent / "tracks"
CSV_COLUMNS = ("x_m", "y_m", "w_tr_right_m", "w_tr_left_m")


def wrap_angle(a: ArrayLike) -> Array:
    """Angle wrapped to ``[-π, π)``, rad."""
    out: Array = np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    return out


@dataclass(frozen=True, eq=False)
class Track:
    """A closed centreline with widths. ``xy`` ``(N, 2)`` m, ``w_right`` and ``w_left`` ``(N,)`` m.

    Derived on construction: ``s`` ``(N,)`` arc length at each vertex (``s[0] = 0``, m),
    ``length`` (m), ``seg_len`` ``(N,)`` length of the segment from vertex ``i`` to ``i + 1`` (m),
    ``seg_dir`` ``(N, 2)`` its unit direction,
    ``tangent`` ``(N,)`` heading of the centreline at each vertex (rad, the mean direction of the
    two adjacent segments), ``curvature`` ``(N,)`` at each vertex (1/m, the heading change across
    the vertex over the mean of the two adjacent segment lengths).
    """

    name: str
    xy: Array
    w_right: Array
    w_left: Array
    s: Array = field(init=False, repr=False)
    length: float = field(init=False)
    seg_len: Array = field(init=False, repr=False)
    seg_dir: Array = field(init=False, repr=False)
    tangent: Array = field(init=False, repr=False)
    curvature: Array = field(init=False, repr=False)

    def __post_init__(self) -> None:
        xy = np.array(self.xy, dtype=np.float64)
        wr = np.array(self.w_right, dtype=np.float64)
        wl = np.array(self.w_left, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"require xy of shape (N, 2), got {xy.shape}")
        n = xy.shape[0]
        if n < 3:
            raise ValueError(f"require at least 3 vertices, got {n}")
        if wr.shape != (n,) or wl.shape != (n,):
            raise ValueError(f"require widths of shape ({n},), got {wr.shape} and {wl.shape}")
        if not (np.isfinite(xy).all() and np.isfinite(wr).all() and np.isfinite(wl).all()):
            raise ValueError("require finite coordinates and widths")
        if (wr <= 0).any() or (wl <= 0).any():
            raise ValueError("require widths > 0")
        d = np.roll(xy, -1, axis=0) - xy
        seg_len = np.hypot(d[:, 0], d[:, 1])
        if (seg_len <= 1e-9).any():
            i = int(np.argmax(seg_len <= 1e-9))
            raise ValueError(f"require distinct consecutive vertices, vertex {i} repeats")
        seg_dir = d / seg_len[:, None]
        tangent_vec = seg_dir + np.roll(seg_dir, 1, axis=0)
        heading_seg = np.arctan2(seg_dir[:, 1], seg_dir[:, 0])
        turn = wrap_angle(heading_seg - np.roll(heading_seg, 1))
        s = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
        for name, value in (
            ("xy", xy),
            ("w_right", wr),
            ("w_left", wl),
            ("s", s),
            ("seg_len", seg_len),
            ("seg_dir", seg_dir),
            ("tangent", np.arctan2(tangent_vec[:, 1], tangent_vec[:, 0])),
            ("curvature", turn / (0.5 * (seg_len + np.roll(seg_len, 1)))),
        ):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "length", float(seg_len.sum()))

    def __len__(self) -> int:
        return int(self.xy.shape[0])

    def _locate(self, s: ArrayLike) -> tuple[IntArray, Array]:
        """Segment index ``(B,)`` and fraction ``(B,)`` in [0, 1) of progress ``s`` (m, any lap)."""
        sl = np.mod(np.asarray(s, dtype=np.float64), self.length)
        i = np.clip(np.searchsorted(self.s, sl, side="right") - 1, 0, len(self) - 1)
        return i, np.clip((sl - self.s[i]) / self.seg_len[i], 0.0, 1.0)

    def _interp(self, values: Array, s: ArrayLike) -> Array:
        i, f = self._locate(s)
        out: Array = values[i] * (1 - f) + values[(i + 1) % len(self)] * f
        return out

    def point_at(self, s: ArrayLike) -> Array:
        """Centreline point at progress ``s`` (m, any shape, any lap): shape ``s.shape + (2,)``."""
        i, f = self._locate(s)
        out: Array = self.xy[i] + (f * self.seg_len[i])[..., None] * self.seg_dir[i]
        return out

    def heading_at(self, s: ArrayLike) -> Array:
        """Centreline heading at ``s`` (rad, in ``[-π, π)``), interpolated between vertices."""
        i, f = self._locate(s)
        a = self.tangent[i]
        return wrap_angle(a + f * wrap_angle(self.tangent[(i + 1) % len(self)] - a))

    def curvature_at(self, s: ArrayLike) -> Array:
        """Centreline curvature at ``s``, 1/m (positive turning left)."""
        return self._interp(self.curvature, s)

    def widths_at(self, s: ArrayLike) -> tuple[Array, Array]:
        """``(w_right, w_left)`` at ``s``, m."""
        return self._interp(self.w_right, s), self._interp(self.w_left, s)

    def borders(self) -> tuple[Array, Array]:
        """Right and left border polylines ``(N, 2)`` each, m (for drawing)."""
        n = np.stack([-np.sin(self.tangent), np.cos(self.tangent)], axis=-1)
        return self.xy - self.w_right[:, None] * n, self.xy + self.w_left[:, None] * n

    def resampled(self, spacing_m: float) -> Track:
        """The same track with vertices every ``spacing_m`` of arc length (rounded so that the
        lap divides evenly), widths interpolated."""
        if not (math.isfinite(spacing_m) and spacing_m > 0):
            raise ValueError(f"require spacing_m > 0, got {spacing_m!r}")
        n = max(3, round(self.length / spacing_m))
        s = np.arange(n) * (self.length / n)
        wr, wl = self.widths_at(s)
        return Track(self.name, self.point_at(s), wr, wl)


@dataclass(frozen=True)
class Projection:
    """Poses projected on a track, each field ``(B,)``.

    ``s``: progress along the centreline, m, unwrapped (continues past ``length`` on the next
    lap, negative behind the start); ``lateral``: signed distance from the centreline, m,
    positive left; ``heading_error``: pose heading minus centreline heading, rad in ``[-π, π)``;
    ``curvature``: centreline curvature at ``s``, 1/m; ``off_track``: the pose is beyond the
    left or right width at ``s`` (less ``margin_m``); ``segment``: index of the nearest segment.
    """

    s: Array
    lateral: Array
    heading_error: Array
    curvature: Array
    off_track: BoolArray
    segment: IntArray


def project(
    track: Track,
    x: ArrayLike,
    y: ArrayLike,
    heading: ArrayLike,
    s_prev: ArrayLike | None = None,
    window_m: float = 4.0,
    margin_m: float = 0.0,
) -> Projection:
    """Project ``B`` poses (``x``, ``y`` m, ``heading`` rad, each ``(B,)``) onto ``track``.

    With ``s_prev`` ``(B,)`` (the previous unwrapped progress of each pose, m) only the segments
    within ``window_m`` of arc length of it are searched and the result is unwrapped relative to
    it (the nearest lap); without it every segment is searched and ``s`` is in ``[0, length)``.
    The window must be shorter than the arc length between the branches of a self-crossing track
    (half the figure-eight's lap) and longer than a pose moves between calls.
    ``margin_m`` (m, >= 0) narrows the track for the off-track test (half the car's width).
    """
    px = np.atleast_1d(np.asarray(x, dtype=np.float64))
    py = np.atleast_1d(np.asarray(y, dtype=np.float64))
    ph = np.atleast_1d(np.asarray(heading, dtype=np.float64))
    n = len(track)
    if not (math.isfinite(window_m) and 0 < window_m < track.length / 2):
        raise ValueError(f"require 0 < window_m < length/2 = {track.length / 2:.3f}")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise ValueError(f"require margin_m >= 0, got {margin_m!r}")
    if s_prev is None:
        seg = np.broadcast_to(np.arange(n), (px.shape[0], n))
    else:
        sp = np.atleast_1d(np.asarray(s_prev, dtype=np.float64))
        i0, _ = track._locate(sp)
        k = min(math.ceil(window_m / float(track.seg_len.min())), (n - 1) // 2)
        seg = np.mod(i0[:, None] + np.arange(-k, k + 1), n)
        # On unevenly spaced vertices the index window can reach further than window_m.
        ahead = np.mod(track.s[seg] - np.mod(sp, track.length)[:, None], track.length)
        behind = track.length - ahead
        beyond = np.minimum(ahead, np.maximum(behind - track.seg_len[seg], 0.0)) > window_m
    ux, uy = track.seg_dir[seg, 0], track.seg_dir[seg, 1]
    rx = px[:, None] - track.xy[seg, 0]
    ry = py[:, None] - track.xy[seg, 1]
    along = np.clip(rx * ux + ry * uy, 0.0, track.seg_len[seg])
    dist2 = (rx - along * ux) ** 2 + (ry - along * uy) ** 2
    if s_prev is not None:
        dist2 = np.where(beyond, np.inf, dist2)
    best = np.argmin(dist2, axis=1)
    rows = np.arange(px.shape[0])
    i = seg[rows, best]
    s_local = track.s[i] + along[rows, best]
    # Signed distance to the nearest foot point: its sign from the segment's left normal.
    side = np.sign(ux[rows, best] * ry[rows, best] - uy[rows, best] * rx[rows, best])
    lateral = np.where(side == 0, 1.0, side) * np.sqrt(dist2[rows, best])
    if s_prev is None:
        s_out = s_local
    else:
        s_out = sp + np.mod(s_local - sp + track.length / 2, track.length) - track.length / 2
    wr, wl = track.widths_at(s_local)
    off = (lateral > wl - margin_m) | (-lateral > wr - margin_m)
    return Projection(
        s=s_out,
        lateral=lateral,
        heading_error=wrap_angle(ph - track.heading_at(s_local)),
        curvature=track.curvature_at(s_local),
        off_track=off,
        segment=i.astype(np.int64),
    )


def segments_intersect(track: Track, skip: int = 1) -> bool:
    """True if two centreline segments more than ``skip`` apart along the loop cross."""
    a = track.xy
    b = np.roll(a, -1, axis=0)
    n = len(track)

    def orient(p: Array, q: Array, r: Array) -> Array:
        out: Array = (q[..., 0] - p[..., 0]) * (r[..., 1] - p[..., 1]) - (q[..., 1] - p[..., 1]) * (
            r[..., 0] - p[..., 0]
        )
        return out

    A, B = a[:, None, :], b[:, None, :]
    C, D = a[None, :, :], b[None, :, :]
    cross = (orient(A, B, C) * orient(A, B, D) < 0) & (orient(C, D, A) * orient(C, D, B) < 0)
    gap = np.abs(np.arange(n)[:, None] - np.arange(n)[None, :])
    gap = np.minimum(gap, n - gap)
    return bool((cross & (gap > skip)).any())


def min_clearance_m(track: Track, arc_m: float) -> float:
    """Smallest distance between two centreline vertices more than ``arc_m`` apart along the
    loop, minus both vertices' half of the track (the larger side width), m. Negative: the
    track surface overlaps another part of itself."""
    d = track.xy[:, None, :] - track.xy[None, :, :]
    dist = np.hypot(d[..., 0], d[..., 1])
    ds = np.abs(track.s[:, None] - track.s[None, :])
    ds = np.minimum(ds, track.length - ds)
    w = np.maximum(track.w_left, track.w_right)
    gap = dist - w[:, None] - w[None, :]
    far = ds > arc_m
    return float(gap[far].min()) if far.any() else math.inf


# --- CSV ---------------------------------------------------------------------------------------


def read_track_csv(path: str | pathlib.Path, name: str | None = None) -> Track:
    """Read the TUM / F1TENTH track CSV: one vertex a line as ``x_m, y_m, w_tr_right_m,
    w_tr_left_m`` (comma separated, metres). Lines starting with ``#`` are comments; a comment
    naming the columns, if present, must name these four in this order. A last vertex equal to
    the first (an explicitly closed loop) is dropped. Malformed files raise ``ValueError`` naming
    the file, the line and the field."""
    p = pathlib.Path(path)
    return parse_track_csv(p.read_text(encoding="utf-8-sig"), name or p.stem, str(p))


def parse_track_csv(text: str, name: str, source: str) -> Track:
    """:func:`read_track_csv` of the text of such a file; errors name ``source`` and the line."""
    rows: list[list[float]] = []
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            cols = [c.strip() for c in line.lstrip("#").split(",")]
            if len(cols) > 1 and any(c.endswith("_m") for c in cols) and tuple(cols) != CSV_COLUMNS:
                raise ValueError(
                    f"{source}:{lineno}: require header columns {', '.join(CSV_COLUMNS)}, got "
                    f"{', '.join(cols)}"
                )
            continue
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != len(CSV_COLUMNS):
            raise ValueError(
                f"{source}:{lineno}: require {len(CSV_COLUMNS)} fields ({', '.join(CSV_COLUMNS)}), "
                f"got {len(cells)}"
            )
        row = []
        for col, cell in zip(CSV_COLUMNS, cells, strict=True):
            try:
                v = float(cell)
            except ValueError:
                raise ValueError(f"{source}:{lineno}: {col} is not a number: {cell!r}") from None
            if not math.isfinite(v):
                raise ValueError(f"{source}:{lineno}: require finite {col}, got {cell!r}")
            if col.startswith("w_") and v <= 0:
                raise ValueError(f"{source}:{lineno}: require {col} > 0, got {cell!r}")
            row.append(v)
        rows.append(row)
    if len(rows) >= 2 and rows[-1][:2] == rows[0][:2]:
        rows.pop()
    if len(rows) < 3:
        raise ValueError(f"{source}: require at least 3 vertices, got {len(rows)}")
    data = np.array(rows)
    xy = data[:, :2]
    rep = np.flatnonzero(np.hypot(*(np.roll(xy, -1, axis=0) - xy).T) <= 1e-9)
    if rep.size:
        raise ValueError(
            f"{source}: require distinct consecutive vertices, vertex {rep[0]} repeats"
        )
    return Track(name, xy, data[:, 2], data[:, 3])


def track_csv_text(track: Track, decimals: int | None = None) -> str:
    """``track`` in the format :func:`read_track_csv` reads. ``decimals`` rounds the values
    (4 gives 0.1 mm); ``None`` writes each float exactly (``repr``), so reading it back gives the
    same track bit for bit."""

    def fmt(v: float) -> str:
        return repr(float(v)) if decimals is None else f"{v:.{decimals}f}"

    lines = ["# " + ", ".join(CSV_COLUMNS)]
    for (x, y), wr, wl in zip(track.xy, track.w_right, track.w_left, strict=True):
        lines.append(", ".join(fmt(v) for v in (x, y, wr, wl)))
    return "\n".join(lines) + "\n"


def write_track_csv(track: Track, path: str | pathlib.Path, decimals: int | None = None) -> None:
    """Write :func:`track_csv_text` of ``track`` into ``path``."""
    pathlib.Path(path).write_text(track_csv_text(track, decimals))


# --- Shipped tracks ----------------------------------------------------------------------------


def oval(
    straight_m: float = 20.0, radius_m: float = 6.0, width_m: float = 2.2, spacing_m: float = 0.1
) -> Track:
    """A stadium: two straights of ``straight_m`` joined by half circles of ``radius_m``, driven
    counter-clockwise from the middle of the lower straight; ``width_m`` total, centred."""
    if min(straight_m, radius_m, width_m, spacing_m) <= 0 or width_m / 2 >= radius_m:
        raise ValueError("require positive dimensions and width_m / 2 < radius_m")
    length = 2 * straight_m + 2 * math.pi * radius_m
    n = max(8, round(length / spacing_m))
    s = np.arange(n) * (length / n)
    half, arc = straight_m / 2, math.pi * radius_m
    bounds = np.cumsum([half, arc, straight_m, arc])
    x, y = np.empty(n), np.empty(n)
    seg = np.searchsorted(bounds, s, side="right")
    # lower straight (right half), right arc, upper straight, left arc, lower straight (left half)
    m0 = seg == 0
    x[m0], y[m0] = s[m0], -radius_m
    m1 = seg == 1
    a = (s[m1] - bounds[0]) / radius_m - math.pi / 2
    x[m1], y[m1] = half + radius_m * np.cos(a), radius_m * np.sin(a)
    m2 = seg == 2
    x[m2], y[m2] = half - (s[m2] - bounds[1]), radius_m
    m3 = seg == 3
    a = (s[m3] - bounds[2]) / radius_m + math.pi / 2
    x[m3], y[m3] = -half + radius_m * np.cos(a), radius_m * np.sin(a)
    m4 = seg >= 4
    x[m4], y[m4] = -half + (s[m4] - bounds[3]), -radius_m
    w = np.full(n, width_m / 2)
    return Track("oval", np.stack([x, y], axis=-1), w, w)


def figure_eight(a_m: float = 12.0, width_m: float = 2.0, spacing_m: float = 0.1) -> Track:
    """A lemniscate of Gerono ``x = a sin t``, ``y = (a/2) sin 2t``: two lobes ``a`` long and
    ``a`` high, crossing at the origin at right angles. Turn radius ``a`` at the tips and about
    ``a / 4.8`` (2.5 m by default) where each lobe turns back towards the crossing. Starts at the
    tip of the right lobe, ``(a, 0)``, heading down, far from the crossing."""
    if min(a_m, width_m, spacing_m) <= 0:
        raise ValueError("require positive dimensions")
    t = np.linspace(0, 2 * np.pi, 20001)
    pts = np.stack([a_m * np.sin(t + np.pi / 2), (a_m / 2) * np.sin(2 * t + np.pi)], axis=-1)
    w = np.full(len(t) - 1, width_m / 2)
    dense = Track("figure_eight", pts[:-1], w, w)
    return dense.resampled(spacing_m)


def _periodic_bspline(ctrl: Array, samples: int) -> Array:
    """Closed uniform cubic B-spline of the control polygon ``ctrl`` ``(M, 2)`` (it approximates
    the polygon, passing near but not through the points): ``samples`` points per span, uniform
    cubic basis (de Boor 1978). Curvature is continuous."""
    u = np.arange(samples) / samples
    basis = (
        np.stack(
            [(1 - u) ** 3, 3 * u**3 - 6 * u**2 + 4, -3 * u**3 + 3 * u**2 + 3 * u + 1, u**3], axis=-1
        )
        / 6.0
    )
    m = ctrl.shape[0]
    idx = (np.arange(m)[:, None] + np.arange(-1, 3)[None, :]) % m
    spans = np.einsum("uk,mkd->mud", basis, ctrl[idx])
    out: Array = spans.reshape(-1, 2)
    return out


def generate_circuit(
    seed: int,
    n_control: int = 14,
    radius_m: float = 12.0,
    radial_jitter: float = 0.35,
    angle_jitter: float = 0.35,
    width_range_m: tuple[float, float] = (1.6, 2.4),
    min_turn_radius_m: float = 2.5,
    spacing_m: float = 0.1,
    max_tries: int = 200,
) -> Track:
    """A random F1TENTH-scale circuit, reproducible from ``seed``.

    1. ``n_control`` control points on a perturbed circle: angles ``2πk/n`` each moved by up to
       ``angle_jitter`` of the spacing, radii ``radius_m (1 + U(-radial_jitter, radial_jitter))``.
    2. A closed uniform cubic B-spline of the control polygon (smooth, curvature continuous),
       resampled every ``spacing_m`` of arc length.
    3. Total width varying smoothly (a periodic spline of random values in ``width_range_m``,
       split evenly left and right).
    4. Accepted if the centreline does not cross itself, no turn is tighter than
       ``min_turn_radius_m`` (the car's kinematic limit is L / tan δ_max = 0.74 m; the driver
       needs room), the inner border does not fold (width side < turn radius), and no two parts
       of the track further than 3 track widths apart along the loop come within a track width of
       each other. Otherwise draw again from the same generator, at most ``max_tries`` times.

    The circuit is translated so that it starts at ``s = 0`` at the origin (the middle of its
    straightest stretch, so the car starts on a straight) and is driven counter-clockwise.
    With the defaults the lap is about 70–90 m, like the F1TENTH racetracks.
    """
    lo, hi = width_range_m
    if not (0 < lo <= hi) or n_control < 5 or min(radius_m, spacing_m, min_turn_radius_m) <= 0:
        raise ValueError("require 0 < width min <= max, n_control >= 5, positive radius")
    rng = np.random.default_rng(seed)
    for _ in range(max_tries):
        k = np.arange(n_control)
        ang = (k + rng.uniform(-angle_jitter, angle_jitter, n_control)) * (2 * np.pi / n_control)
        rad = radius_m * (1 + rng.uniform(-radial_jitter, radial_jitter, n_control))
        ctrl = np.stack([rad * np.cos(ang), rad * np.sin(ang)], axis=-1)
        pts = _periodic_bspline(ctrl, 200)
        wctrl = rng.uniform(lo, hi, (n_control, 1))
        wdense = _periodic_bspline(np.concatenate([wctrl, wctrl], axis=1), 200)[:, 0]
        dense = Track("circuit", pts, wdense / 2, wdense / 2)
        track = dense.resampled(spacing_m)
        if segments_intersect(track):
            continue
        kmax = float(np.abs(track.curvature).max())
        w_side = float(np.maximum(track.w_left, track.w_right).max())
        if kmax * min_turn_radius_m > 1 or kmax * w_side >= 0.8:
            continue
        if min_clearance_m(track.resampled(0.5), arc_m=3 * hi) < 0:
            continue
        # Start in the middle of the straightest 10 m.
        window = max(1, round(10.0 / spacing_m))
        kabs = np.abs(track.curvature)
        mean_k = np.convolve(np.concatenate([kabs, kabs[:window]]), np.ones(window), "valid")
        start = (int(np.argmin(mean_k[: len(track)])) + window // 2) % len(track)
        xy = np.roll(track.xy, -start, axis=0)
        return Track(
            "circuit",
            xy - xy[0],
            np.roll(track.w_right, -start),
            np.roll(track.w_left, -start),
        )
    raise ValueError(f"no acceptable circuit in {max_tries} tries for seed {seed}")


SHIPPED: dict[str, Callable[[], Track]] = {
    "oval": oval,
    "figure_eight": figure_eight,
    "circuit": lambda: generate_circuit(seed=18),
}
"""Builders of the shipped tracks; the CSV files under ``tracks/`` are their output."""


def load_track(name_or_path: str | pathlib.Path) -> Track:
    """A shipped track by name (``oval``, ``figure_eight``, ``circuit``) or a CSV file by path."""
    key = str(name_or_path)
    if key in SHIPPED:
        return read_track_csv(TRACKS_DIR / f"{key}.csv", name=key)
    p = pathlib.Path(name_or_path)
    if not p.is_file():
        raise ValueError(f"no track {key!r}: not one of {', '.join(SHIPPED)} and not a file")
    return read_track_csv(p)


def start_pose(track: Track) -> Array:
    """``(3,)`` the lap's start: the centreline at ``s = 0``, heading along it [x m, y m, rad]."""
    xy = track.point_at(np.zeros(1))[0]
    return np.array([xy[0], xy[1], float(track.heading_at(np.zeros(1))[0])])


def write_shipped_tracks(directory: str | pathlib.Path = TRACKS_DIR) -> None:
    """Write the shipped tracks' CSV files into ``directory``, 6 decimals (1 µm: the rounding
    changes the vertex curvature by about 0.1%; 4 decimals would change it by 10%)."""
    d = pathlib.Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for name, build in SHIPPED.items():
        write_track_csv(build(), d / f"{name}.csv", decimals=6)


if __name__ == "__main__":
    write_shipped_tracks(sys.argv[1] if len(sys.argv) > 1 else TRACKS_DIR)
