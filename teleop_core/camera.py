"""A synthetic forward camera: the track world as the car's camera would see it (pure: numpy and
numba, no clocks, no I/O).

The world is flat: grass, the track's asphalt between its borders (:meth:`Track.borders`), red
and white kerbs along both borders, a white start line at ``s = 0``, and traffic cones standing
beside the borders every :attr:`SceneStyle.cone_spacing_m`. The camera is a pinhole
(:class:`Intrinsics`) mounted ``mount_forward_m`` ahead of the car's reference point,
``height_m`` above the ground and pitched down by ``pitch_rad``.

The ground is drawn by inverse perspective mapping: every pixel below the horizon sees one point
of the ground plane at a fixed offset from the car (forward, left), computed once in
:func:`prepare_scene`. A frame rotates and shifts those offsets by the car's pose and looks the
points up in a top-down texture of the track rasterized once (``texel_m`` per texel); beyond the
texture the grass's 1 m checker is computed from the coordinates. Distant ground fades into the
haze colour (linear in distance up to ``max_range_m``), which hides the aliasing of far texels.
Cones are the only things standing up: each is projected (apex and base) and filled as a
triangle, far ones first.

``render(scene, x, y, heading)`` gives an ``(H, W, 3)`` ``uint8`` RGB image; its kernels are
compiled with numba (``nogil``: a frame never holds the interpreter lock the control loop needs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from teleop_core.jit import jit
from teleop_core.track import Track

Image = NDArray[np.uint8]
_jit = jit

SKY_TOP = (96, 150, 215)
SKY_HORIZON = (190, 212, 232)
HAZE = (182, 200, 214)
GRASS = ((70, 128, 52), (78, 138, 58))
ASPHALT = (92, 92, 96)
KERB = ((200, 30, 30), (235, 235, 235))
START_LINE = (245, 245, 245)
CONE = (245, 120, 20)
CONE_STRIPE = (250, 250, 250)


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera on the car: image ``width`` x ``height`` pixels, horizontal field of
    view ``hfov_rad`` (square pixels, principal point at the centre), mounted ``height_m``
    above the ground and ``mount_forward_m`` ahead of the car's reference point (the rear axle),
    its optical axis pitched ``pitch_rad`` below the horizontal."""

    width: int = 640
    height: int = 480
    hfov_rad: float = math.radians(90.0)
    height_m: float = 0.25
    mount_forward_m: float = 0.3
    pitch_rad: float = math.radians(8.0)

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ValueError(f"require 16 <= width, height <= 4096, got {self.width}x{self.height}")
        if not 0.1 < self.hfov_rad < math.pi - 0.1:
            raise ValueError(f"require 0.1 < hfov_rad < pi - 0.1, got {self.hfov_rad!r}")
        if not (math.isfinite(self.height_m) and self.height_m > 0):
            raise ValueError(f"require height_m > 0, got {self.height_m!r}")
        if not math.isfinite(self.mount_forward_m):
            raise ValueError("require a finite mount_forward_m")
        if not -0.5 * math.pi < self.pitch_rad < 0.5 * math.pi:
            raise ValueError(f"require |pitch_rad| < pi/2, got {self.pitch_rad!r}")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (both axes)."""
        return 0.5 * self.width / math.tan(0.5 * self.hfov_rad)


@dataclass(frozen=True)
class SceneStyle:
    """What the world looks like: texel size, kerb width and stripe length, cone size and
    spacing, the margin of grass texture around the track, the haze distance (all m)."""

    texel_m: float = 0.04
    kerb_width_m: float = 0.12
    kerb_stripe_m: float = 0.5
    start_line_m: float = 0.3
    cone_spacing_m: float = 4.0
    cone_offset_m: float = 0.35
    cone_height_m: float = 0.3
    cone_radius_m: float = 0.1
    margin_m: float = 10.0
    max_range_m: float = 40.0


@dataclass(frozen=True, eq=False)
class CameraScene:
    """Everything a frame needs that does not depend on the pose (:func:`prepare_scene`)."""

    intrinsics: Intrinsics
    style: SceneStyle
    ground_fwd: NDArray[np.float32]
    """``(H, W)`` forward offset of the ground point each pixel sees, from the car's reference
    point, m (NaN above the horizon)."""
    ground_left: NDArray[np.float32]
    """``(H, W)`` its leftward offset, m."""
    haze: NDArray[np.float32]
    """``(H, W)`` haze weight in [0, 1] (1: the sky's or the horizon's colour)."""
    background: Image
    """``(H, W, 3)`` what pixels without a ground point show: the sky gradient above the
    horizon, the haze colour below it."""
    texture: Image
    """``(Ty, Tx, 3)`` top-down texture of the track, texel ``(j, i)`` at world
    ``(x0 + (i + 0.5) texel, y0 + (j + 0.5) texel)``."""
    origin: tuple[float, float]
    """``(x0, y0)`` of the texture's corner, m."""
    cones: NDArray[np.float64]
    """``(K, 2)`` world positions of the cones' bases, m."""


def _ground_rays(cam: Intrinsics, max_range_m: float) -> tuple[NDArray[np.float32], ...]:
    """Per pixel: the car-frame ground point it sees (forward, left, m) and the haze weight."""
    f = cam.focal_px
    u = (np.arange(cam.width) + 0.5 - 0.5 * cam.width) / f
    v = (np.arange(cam.height) + 0.5 - 0.5 * cam.height) / f
    xr, yr = np.meshgrid(u, v)
    cp, sp = math.cos(cam.pitch_rad), math.sin(cam.pitch_rad)
    # ray = xr * right + yr * down + optical, in the car frame (x forward, y left, z up):
    # right = (0, -1, 0), down = (-sin p, 0, -cos p), optical = (cos p, 0, -sin p)
    rx = -yr * sp + cp
    ry = -xr
    rz = -yr * cp - sp
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rz < 0, cam.height_m / -rz, np.nan)
    fwd = cam.mount_forward_m + t * rx
    left = t * ry
    dist = t * np.sqrt(rx * rx + ry * ry)
    far = ~(dist < max_range_m)
    haze = np.where(far, 1.0, np.clip(dist / max_range_m, 0.0, 1.0))
    fwd = np.where(far, np.nan, fwd)
    left = np.where(far, np.nan, left)
    return fwd.astype(np.float32), left.astype(np.float32), haze.astype(np.float32)


def _background(cam: Intrinsics) -> Image:
    """Above the horizon a vertical gradient from the sky's top colour to the horizon's; below
    it the haze colour (where the ground is too far to draw)."""
    f = cam.focal_px
    v = (np.arange(cam.height) + 0.5 - 0.5 * cam.height) / f
    elevation = np.arctan(-v) - cam.pitch_rad  # angle of each row's centre above the horizon
    w = np.clip(elevation / math.radians(40.0), 0.0, 1.0)[:, None]
    top, hor = np.array(SKY_TOP, float), np.array(SKY_HORIZON, float)
    row = np.where(elevation[:, None] > 0, hor * (1 - w) + top * w, np.array(HAZE, float))
    out: Image = np.ascontiguousarray(
        np.repeat(np.round(row).astype(np.uint8)[:, None, :], cam.width, axis=1)
    )
    return out


@_jit(allocates=True)
def _fill_quad(
    tex: Image, x0: float, y0: float, res: float, q: NDArray[np.float64], color: NDArray[np.uint8]
) -> None:
    """Fill the convex quadrilateral ``q`` (4, 2) (either winding) into ``tex``."""
    ny, nx = tex.shape[0], tex.shape[1]
    i0 = max(int((q[:, 0].min() - x0) / res), 0)
    i1 = min(int((q[:, 0].max() - x0) / res) + 1, nx)
    j0 = max(int((q[:, 1].min() - y0) / res), 0)
    j1 = min(int((q[:, 1].max() - y0) / res) + 1, ny)
    for j in range(j0, j1):
        py = y0 + (j + 0.5) * res
        for i in range(i0, i1):
            px = x0 + (i + 0.5) * res
            pos = 0
            neg = 0
            for k in range(4):
                ax, ay = q[k, 0], q[k, 1]
                bx, by = q[(k + 1) % 4, 0], q[(k + 1) % 4, 1]
                c = (bx - ax) * (py - ay) - (by - ay) * (px - ax)
                if c > 0:
                    pos += 1
                elif c < 0:
                    neg += 1
            if pos == 0 or neg == 0:
                tex[j, i, 0] = color[0]
                tex[j, i, 1] = color[1]
                tex[j, i, 2] = color[2]


@_jit(allocates=True)
def _fill_strip(
    tex: Image,
    x0: float,
    y0: float,
    res: float,
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    colors: NDArray[np.uint8],
    which: NDArray[np.int64],
) -> None:
    """Fill quads ``(a[k], a[k+1], b[k+1], b[k])`` for each ``k`` (closed), quad ``k`` in
    ``colors[which[k]]``."""
    n = a.shape[0]
    q = np.empty((4, 2))
    for k in range(n):
        m = (k + 1) % n
        q[0] = a[k]
        q[1] = a[m]
        q[2] = b[m]
        q[3] = b[k]
        _fill_quad(tex, x0, y0, res, q, colors[which[k]])


def _normals(line: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit left normals of a closed polyline at its vertices (mean of adjacent segments)."""
    d = np.roll(line, -1, axis=0) - np.roll(line, 1, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.stack([-d[:, 1], d[:, 0]], axis=1)


def _texture(track: Track, style: SceneStyle) -> tuple[Image, tuple[float, float]]:
    res = style.texel_m
    right, left = track.borders()
    lo = np.minimum(right.min(0), left.min(0)) - style.margin_m
    hi = np.maximum(right.max(0), left.max(0)) + style.margin_m
    nx, ny = (math.ceil(v) for v in (hi - lo) / res)
    xs = lo[0] + (np.arange(nx) + 0.5) * res
    ys = lo[1] + (np.arange(ny) + 0.5) * res
    checker = (np.floor(xs)[None, :] + np.floor(ys)[:, None]).astype(np.int64) % 2
    tex = np.array(GRASS, dtype=np.uint8)[checker]
    x0, y0 = float(lo[0]), float(lo[1])
    asphalt = np.array([ASPHALT], dtype=np.uint8)
    _fill_strip(tex, x0, y0, res, right, left, asphalt, np.zeros(len(track), dtype=np.int64))
    # a little per-texel noise on the asphalt, seeded, so that motion shows on the road
    noise = np.random.default_rng(0).integers(-5, 6, size=(ny, nx, 1))
    road = np.all(tex == asphalt[0], axis=2, keepdims=True)
    tex = np.where(road, np.clip(tex.astype(np.int64) + noise, 0, 255), tex).astype(np.uint8)
    stripes = (track.s // style.kerb_stripe_m).astype(np.int64) % 2
    kerbs = np.array(KERB, dtype=np.uint8)
    half = 0.5 * style.kerb_width_m
    for border in (right, left):
        n = _normals(border)
        _fill_strip(tex, x0, y0, res, border - half * n, border + half * n, kerbs, stripes)
    p0, h0 = track.xy[0], float(track.tangent[0])
    along = np.array([math.cos(h0), math.sin(h0)]) * 0.5 * style.start_line_m
    across = np.array([-math.sin(h0), math.cos(h0)])
    wl, wr = float(track.w_left[0]), float(track.w_right[0])
    line = np.array(
        [
            p0 - along - wr * across,
            p0 + along - wr * across,
            p0 + along + wl * across,
            p0 - along + wl * across,
        ]
    )
    _fill_quad(tex, x0, y0, res, line, np.array(START_LINE, dtype=np.uint8))
    return np.ascontiguousarray(tex), (x0, y0)


def _cones(track: Track, style: SceneStyle) -> NDArray[np.float64]:
    n = max(3, int(track.length // style.cone_spacing_m))
    s = np.arange(n) * (track.length / n)
    p = track.point_at(s)
    h = track.heading_at(s)
    wr, wl = track.widths_at(s)
    normal = np.stack([-np.sin(h), np.cos(h)], axis=1)
    outside = style.cone_offset_m
    return np.concatenate(
        [p + (wl + outside)[:, None] * normal, p - (wr + outside)[:, None] * normal]
    )


def prepare_scene(
    track: Track, intrinsics: Intrinsics | None = None, style: SceneStyle | None = None
) -> CameraScene:
    """Precompute the per-pixel ground rays, the sky and the track's texture (a fraction of a
    second for the shipped tracks)."""
    cam = intrinsics or Intrinsics()
    st = style or SceneStyle()
    fwd, left, haze = _ground_rays(cam, st.max_range_m)
    tex, origin = _texture(track, st)
    return CameraScene(cam, st, fwd, left, haze, _background(cam), tex, origin, _cones(track, st))


@_jit(allocates=True)
def _ground(
    out: Image,
    fwd: NDArray[np.float32],
    left: NDArray[np.float32],
    haze: NDArray[np.float32],
    background: Image,
    tex: Image,
    x0: float,
    y0: float,
    res: float,
    x: float,
    y: float,
    heading: float,
    grass: NDArray[np.uint8],
    hazec: NDArray[np.uint8],
) -> None:
    h, w = out.shape[0], out.shape[1]
    ny, nx = tex.shape[0], tex.shape[1]
    c, s = math.cos(heading), math.sin(heading)
    for r in range(h):
        for q in range(w):
            f = fwd[r, q]
            if f != f:  # NaN: sky, or ground beyond the haze distance
                for k in range(3):
                    out[r, q, k] = background[r, q, k]
                continue
            lft = left[r, q]
            wx = x + c * f - s * lft
            wy = y + s * f + c * lft
            i = math.floor((wx - x0) / res)
            j = math.floor((wy - y0) / res)
            a = haze[r, q]
            b = 1.0 - a
            if 0 <= i < nx and 0 <= j < ny:
                for k in range(3):
                    out[r, q, k] = np.uint8(tex[j, i, k] * b + hazec[k] * a)
            else:
                g = (math.floor(wx) + math.floor(wy)) & 1
                for k in range(3):
                    out[r, q, k] = np.uint8(grass[g, k] * b + hazec[k] * a)


@_jit(allocates=True)
def _cone_pass(
    out: Image,
    cones: NDArray[np.float64],
    x: float,
    y: float,
    heading: float,
    f: float,
    cx: float,
    cy: float,
    cam_fwd: float,
    cam_h: float,
    pitch: float,
    cone_h: float,
    cone_r: float,
    max_range: float,
    color: NDArray[np.uint8],
    stripe: NDArray[np.uint8],
) -> None:
    h, w = out.shape[0], out.shape[1]
    c, s = math.cos(heading), math.sin(heading)
    cp, sp = math.cos(pitch), math.sin(pitch)
    n = cones.shape[0]
    depth = np.full(n, np.inf)
    for k in range(n):
        dx, dy = cones[k, 0] - x, cones[k, 1] - y
        px = c * dx + s * dy - cam_fwd  # forward of the camera
        py = -s * dx + c * dy  # left
        if 0.2 < px < max_range and abs(py) < 2.0 * px + 1.0:
            depth[k] = px
    order = np.argsort(-depth)
    for idx in range(n):
        k = order[idx]
        if not depth[k] < np.inf:
            continue
        dx, dy = cones[k, 0] - x, cones[k, 1] - y
        px = c * dx + s * dy - cam_fwd
        py = -s * dx + c * dy
        # camera coordinates of base centre (z = 0) and apex (z = cone_h), relative height
        zb = -cam_h
        za = cone_h - cam_h
        xc = -py
        yb = -sp * px - cp * zb
        ya = -sp * px - cp * za
        zcb = cp * px - sp * zb
        zca = cp * px - sp * za
        if zcb <= 0.05 or zca <= 0.05:
            continue
        ub = cx + f * xc / zcb
        vb = cy + f * yb / zcb
        ua = cx + f * xc / zca
        va = cy + f * ya / zca
        half = f * cone_r / zcb
        r0 = max(math.floor(va), 0)
        r1 = min(math.ceil(vb), h - 1)
        span = max(vb - va, 1e-6)
        for r in range(r0, r1 + 1):
            t = (r + 0.5 - va) / span
            if t < 0.0 or t > 1.0:
                continue
            uc = ua + (ub - ua) * t
            hw = half * t
            q0 = max(math.floor(uc - hw), 0)
            q1 = min(math.ceil(uc + hw), w - 1)
            col = stripe if 0.45 < t < 0.6 else color
            for q in range(q0, q1 + 1):
                out[r, q, 0] = col[0]
                out[r, q, 1] = col[1]
                out[r, q, 2] = col[2]


def render(
    scene: CameraScene, x: float, y: float, heading: float, out: Image | None = None
) -> Image:
    """The camera image at the car's pose ``(x, y)`` (m) and ``heading`` (rad): ``(H, W, 3)``
    ``uint8`` RGB, written into ``out`` when given (same shape) and returned."""
    cam, st = scene.intrinsics, scene.style
    if out is None:
        out = np.empty((cam.height, cam.width, 3), dtype=np.uint8)
    elif out.shape != (cam.height, cam.width, 3) or out.dtype != np.uint8:
        raise ValueError(f"require out of shape {(cam.height, cam.width, 3)} and dtype uint8")
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(heading)):
        raise ValueError(f"require a finite pose, got {(x, y, heading)!r}")
    _ground(
        out,
        scene.ground_fwd,
        scene.ground_left,
        scene.haze,
        scene.background,
        scene.texture,
        scene.origin[0],
        scene.origin[1],
        st.texel_m,
        x,
        y,
        heading,
        np.array(GRASS, dtype=np.uint8),
        np.array(HAZE, dtype=np.uint8),
    )
    _cone_pass(
        out,
        scene.cones,
        x,
        y,
        heading,
        cam.focal_px,
        0.5 * cam.width,
        0.5 * cam.height,
        cam.mount_forward_m,
        cam.height_m,
        cam.pitch_rad,
        st.cone_height_m,
        st.cone_radius_m,
        st.max_range_m,
        np.array(CONE, dtype=np.uint8),
        np.array(CONE_STRIPE, dtype=np.uint8),
    )
    return out
