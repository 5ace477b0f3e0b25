"""The car in its world, for the live views (viser's scene, the dashboard's map).

The car's pose comes from its status (``pose``, ``track``, ``progress_m``, ``off_track``: the
sim backend on a track, docs/course.md); the track's geometry from the car itself (its
``track`` queryable, asked once per track name it reports), and until it answers (or from a car
that does not) from the shipped track of that name. The ghost is
the Smith correction on poses (:mod:`teleop_core.seen`, at batch 1, every station tick): the
car's pose composed with the Smith model's motion over the measured forward delay, i.e. where
the car will be when the command sent now arrives. The status is not delayed by the station's
emulated delay (only by the real network), hence the forward delay rather than the round
trip. Without the Smith predictor there is no ghost.

Thread-safe: the zenoh thread delivers statuses, the control loop ticks, the views read.
"""

from __future__ import annotations

import itertools
import math
import threading
from collections import deque
from typing import Any

import numpy as np

from station.operator import Snapshot
from teleop_core.law import entry_for
from teleop_core.seen import reset_seen, seen_state, seen_steps
from teleop_core.track import SHIPPED, Track, load_track
from teleop_core.wire import Status

TRAIL_POINTS = 600
"""Poses kept for the trail (a minute of statuses at 10 Hz)."""
TRAIL_STEP_M = 0.05
"""A status pose joins the trail once the car moved this far from the last point, m."""
GEOMETRY_STEP_M = 0.25
"""The track's polylines for drawing are decimated to about this spacing, m."""


def track_geometry(track: Track) -> dict[str, Any]:
    """The centreline and both borders as ``[[x, y], ...]`` (m), about every
    :data:`GEOMETRY_STEP_M`, plus the lap length (m) and the start pose."""
    spacing = float(np.median(track.seg_len))
    every = max(1, round(GEOMETRY_STEP_M / spacing))
    right, left = track.borders()

    def pts(a: np.ndarray) -> list[list[float]]:
        return [[round(float(x), 3), round(float(y), 3)] for x, y in a[::every]]

    return {
        "name": track.name,
        "length_m": track.length,
        "centre": pts(track.xy),
        "left": pts(left),
        "right": pts(right),
    }


def surface_mesh(geometry: dict[str, Any], z: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The track's surface as a triangle strip between its borders: vertices ``(2N, 3)``
    (left, right alternating) and faces ``(2N, 3)`` (closed around the loop)."""
    left = np.asarray(geometry["left"], dtype=np.float64)
    right = np.asarray(geometry["right"], dtype=np.float64)
    n = left.shape[0]
    v = np.empty((2 * n, 3))
    v[0::2, :2], v[1::2, :2], v[:, 2] = left, right, z
    i = np.arange(n)
    a, b, c, d = 2 * i, 2 * i + 1, (2 * i + 2) % (2 * n), (2 * i + 3) % (2 * n)
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)]).astype(np.int32)
    return v, faces


def polyline_segments(points: Any, closed: bool, z: float = 0.0) -> np.ndarray:
    """``(M, 2, 3)`` line segments through ``points`` ``[[x, y], ...]`` (joined back to the first
    if ``closed``), at height ``z``."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    q = np.concatenate([p, p[:1]]) if closed else p
    seg = np.zeros((max(q.shape[0] - 1, 0), 2, 3))
    seg[:, 0, :2], seg[:, 1, :2], seg[:, :, 2] = q[:-1], q[1:], z
    return seg


class WorldView:
    """The latest car pose, its trail, the ghost and the track, for drawing."""

    def __init__(self, history_steps: int) -> None:
        """``history_steps``: station ticks the ghost's history covers (the longest forward
        delay)."""
        self._lock = threading.Lock()
        self.track_name: str | None = None
        self.track: Track | None = None
        self.track_source: str | None = None
        """Where the track's geometry came from: ``car``, ``shipped`` or None (unknown)."""
        self.track_errors = 0
        """Malformed track replies from the car (dropped)."""
        self._wanted: str | None = None
        self._geometry: dict[str, Any] | None = None
        self.pose: tuple[float, float, float] | None = None
        self.progress_m: float | None = None
        self.off_track: bool | None = None
        self.trail: deque[tuple[float, float]] = deque(maxlen=TRAIL_POINTS)
        self.trail_end = 0
        """The number the next trail point gets: points are numbered from the station's start
        and never renumbered, so a client that has the trail up to ``n`` asks for what came
        after (:meth:`state`); the held points are ``trail_end - len(trail)`` onwards."""
        self.ghost: tuple[float, float, float] | None = None
        self._seen = seen_state(np.zeros((1, 3)), history_steps)
        self._last_t: float | None = None
        self._received = np.zeros(1, dtype=bool)
        self._pose = np.zeros((1, 3))
        # the step's inputs, refilled every tick, and its compiled entry for them
        self._smith = np.zeros(1, dtype=bool)
        self._y_o = np.zeros((1, 2))
        self._yhat = np.zeros((1, 2))
        self._lag = np.zeros(1)
        self._args = (
            self._seen, self._smith, self._y_o, self._yhat, self._received, self._pose, self._lag,
        )  # fmt: skip
        self._step = entry_for(seen_steps, *self._args, 0.01)

    def on_status(self, status: Status) -> None:
        """Take a status (the zenoh thread); statuses without a pose are ignored."""
        if status.pose is None:
            return
        with self._lock:
            changed = status.track != self.track_name
            if changed:
                self.track_name = status.track
                self.track = None
                self.track_source = None
                self._geometry = None
                self._wanted = status.track
                if status.track in SHIPPED:
                    self.track = load_track(status.track)
                    self.track_source = "shipped"
                    self._geometry = track_geometry(self.track)
                self.trail.clear()
            if changed or not self._received[0]:
                reset_seen(self._seen, np.array([status.pose]))
            self.pose = status.pose
            self.progress_m = status.progress_m
            self.off_track = status.off_track
            x, y, _ = status.pose
            if not self.trail or math.dist(self.trail[-1], (x, y)) >= TRAIL_STEP_M:
                self.trail.append((x, y))
                self.trail_end += 1
            self._pose[0] = status.pose
            self._received[0] = True

    def take_wanted(self) -> str | None:
        """The track name to ask the car for, once per name it reports (then None)."""
        with self._lock:
            name, self._wanted = self._wanted, None
            return name

    def set_track(self, name: str, track: Track) -> bool:
        """The car's own track for ``name``; ignored (False) if the car reports another by now."""
        geometry = track_geometry(track)
        with self._lock:
            if name != self.track_name:
                return False
            self.track, self._geometry, self.track_source = track, geometry, "car"
            return True

    def track_refused(self) -> None:
        """Count a malformed track answer from the car (dropped)."""
        with self._lock:
            self.track_errors += 1

    def reset(self) -> None:
        """Forget the car (the station switched cars): pose, trail, ghost and track."""
        with self._lock:
            self.track_name = self.track = self.track_source = self._geometry = None
            self._wanted = None
            self.pose = self.progress_m = self.off_track = self.ghost = None
            self.trail.clear()
            self._received[0] = False

    def on_tick(self, s: Snapshot, smith_on: bool) -> None:
        """Advance the ghost by one station tick (the control loop's thread)."""
        dt = 0.0 if self._last_t is None else max(s.t - self._last_t, 0.0)
        self._last_t = s.t
        with self._lock:
            if not self._received[0] or dt <= 0.0:
                return
            fwd = s.measured.delay_forward_s
            self._smith[0] = smith_on
            self._y_o[0] = s.y_o
            self._yhat[0] = s.yhat
            self._lag[0] = math.nan if fwd is None else fwd
            self._step(*self._args, dt)
            p = self._seen.seen[0]
            self.ghost = (float(p[0]), float(p[1]), float(p[2])) if smith_on else None

    def state(self, trail_since: int | None = None) -> dict[str, Any]:
        """What the map draws (``GET /api/world``). ``trail`` holds the points numbered
        ``trail_from`` up to ``trail_end`` (exclusive): from ``trail_since`` on when it lies
        within the held points (``trail_start`` to ``trail_end``), else all of them (a new
        client, one that fell behind the trail's length, or one that counted beyond it: the
        station restarted). A client keeps its points numbered ``trail_start`` up to
        ``trail_from`` and appends ``trail``."""
        with self._lock:
            end = self.trail_end
            start = end - len(self.trail)
            since = start if trail_since is None or not start <= trail_since <= end else trail_since
            return {
                "track": self.track_name,
                "track_known": self._geometry is not None,
                "track_source": self.track_source,
                "track_errors": self.track_errors,
                "pose": None if self.pose is None else list(self.pose),
                "progress_m": self.progress_m,
                "off_track": self.off_track,
                "ghost": None if self.ghost is None else list(self.ghost),
                "trail_start": start,
                "trail_from": since,
                "trail_end": end,
                "trail": [list(p) for p in itertools.islice(self.trail, since - start, None)],
            }

    def geometry(self) -> dict[str, Any] | None:
        """The track's polylines (``GET /api/world/track``), None before a known track."""
        with self._lock:
            return self._geometry
