"""World -> camera -> pixels for one frame, polygon clipping and filling.

Every polygon is clipped in camera coordinates against the near plane and a widened frustum before
projection (Sutherland-Hodgman), so geometry crossing the camera plane is cut, never mirrored. Points are
transformed element by element (never by a BLAS matrix product), so a point's pixel is the same whatever
batch it is projected in: the batched passes rely on it to draw exactly what one polygon at a time draws.
"""

from __future__ import annotations

import functools
import math
from typing import cast

import cv2
import numpy as np

from sitl.camera.model import CameraIntrinsics, CameraPose

NEAR_M = 0.03  # near clipping plane (m)
FRUSTUM_MARGIN = 2.0  # clip frustum = this many times the half field of view (tan)
# corner signs (along the platform's forward axis, along a sideways one) of a rectangle centred on it
QUAD_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
QUAD_SIGNS.flags.writeable = False


@functools.lru_cache(maxsize=16)
def frustum_planes(intr: CameraIntrinsics) -> np.ndarray:
    """Clip half-spaces of ``intr`` (read-only: cached)."""
    tx = FRUSTUM_MARGIN * (intr.width_px / 2.0) / intr.fx_px
    ty = FRUSTUM_MARGIN * (intr.height_px / 2.0) / intr.fy_px
    # rows (a, b, c, d): inside when a x + b y + c z + d >= 0 (camera coordinates)
    planes = np.array(
        [
            [0.0, 0.0, 1.0, -NEAR_M],
            [-1.0, 0.0, tx, 0.0],
            [1.0, 0.0, tx, 0.0],
            [0.0, -1.0, ty, 0.0],
            [0.0, 1.0, ty, 0.0],
        ]
    )
    planes.flags.writeable = False
    return planes


@functools.lru_cache(maxsize=16)
def _intr_consts(
    intr: CameraIntrinsics,
) -> tuple[float, float, float, float, np.ndarray, np.ndarray, np.ndarray]:
    """(fx, fy, cx, cy, K, (fx, fy), (cx, cy)) of ``intr`` (the properties recompute a tan per call);
    arrays read-only: cached."""
    fx, fy, cx, cy = intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px
    arrs = (intr.K, np.array([fx, fy]), np.array([cx, cy]))
    for a in arrs:
        a.flags.writeable = False
    return (fx, fy, cx, cy, *arrs)


def _plane_distances(pc: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """(N, M) signed distances of points ``pc`` (N, 3) to ``planes`` (M, 4), element by element (as
    ``to_cam``: the same for a point whatever batch it is in)."""
    return pc[:, 0:1] * planes[:, 0] + pc[:, 1:2] * planes[:, 1] + pc[:, 2:3] * planes[:, 2] + planes[:, 3]


def clip_polygon_camera(pc: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a convex-or-not planar polygon ((N, 3) camera coordinates) against
    half-spaces ``planes`` (M, 4); returns the (K, 3) clipped polygon (K may be 0)."""
    d = _plane_distances(pc, planes)
    if (d >= 0.0).all():
        return pc
    if (d < 0.0).all(axis=0).any():
        return pc[:0]
    poly = pc
    for pl in planes:
        if poly.shape[0] == 0:
            break
        dist = poly @ pl[:3] + pl[3]
        if (dist >= 0.0).all():
            continue
        # the edge loop in plain floats (numpy's per-call cost on 3-vectors dominated); the same
        # arithmetic a + (b - a) * (da / (da - db)), element by element
        pts, ds = poly.tolist(), dist.tolist()
        out = []
        n = len(pts)
        for i in range(n):
            j = (i + 1) % n
            pa, da, db = pts[i], ds[i], ds[j]
            if da >= 0.0:
                out.append(pa)
            if (da >= 0.0) != (db >= 0.0):
                pb, t = pts[j], da / (da - db)
                out.append([pa[0] + (pb[0] - pa[0]) * t, pa[1] + (pb[1] - pa[1]) * t,
                            pa[2] + (pb[2] - pa[2]) * t])
        poly = np.array(out, float) if out else poly[:0]
    return poly


class Projector:
    """Per-frame camera constants: world -> camera -> pixels, and clipping."""

    def __init__(self, pose: CameraPose, intr: CameraIntrinsics) -> None:
        self.intr = intr
        self.R = pose.R
        self._r0, self._r1, self._r2 = self.R[0], self.R[1], self.R[2]
        self.c = np.asarray(pose.position_ned_m, float)
        self.fx, self.fy, self.cx, self.cy, self.K, self.f2, self.c2 = _intr_consts(intr)
        self.planes = frustum_planes(intr)

    def to_cam(self, p_ned: np.ndarray) -> np.ndarray:
        # column by column, not a matrix product: a BLAS kernel may round differently for another batch
        # size, and the batched vehicle pass must draw exactly what one polygon at a time draws
        d = np.asarray(p_ned, float).reshape(-1, 3) - self.c
        x, y, z = d[:, 0:1], d[:, 1:2], d[:, 2:3]
        return x * self._r0 + y * self._r1 + z * self._r2

    def to_px(self, pc: np.ndarray) -> np.ndarray:
        # (f x) / z + c per axis, as two column expressions would give, in one broadcast
        return pc[:, :2] * self.f2 / pc[:, 2:3] + self.c2

    def clipped_px(self, p_ned: np.ndarray) -> np.ndarray:
        """World polygon -> clipped, projected (K, 2) pixel polygon (K = 0: invisible)."""
        pc = clip_polygon_camera(self.to_cam(p_ned), self.planes)
        return self.to_px(pc) if pc.shape[0] >= 3 else np.zeros((0, 2))

    def plane_homography(self, a: np.ndarray) -> np.ndarray:
        """Image-from-texture homography for texture coords (s, t, 1) -> NED point a @ (s, t, 1)."""
        rt = self.R.T
        m = rt @ a
        m[:, 2] -= rt @ self.c
        return self.K @ m


def fill_polygon(img: np.ndarray, px: np.ndarray, color: tuple[int, ...] | int,
                 bbox: list[float] | None = None) -> None:
    """Fill the (K, 2) pixel polygon ``px`` (anti-aliased); ``bbox`` ([u0, v0, u1, v1], px) grows to
    cover it."""
    if px.shape[0] < 3:
        return
    if bbox is not None:
        lo, hi = px.min(axis=0), px.max(axis=0)
        bbox[:] = [min(bbox[0], lo[0]), min(bbox[1], lo[1]), max(bbox[2], hi[0]), max(bbox[3], hi[1])]
    pts = np.round(px * 16.0).astype(np.int32).reshape(-1, 1, 2)
    cv2.fillPoly(img, [pts], color, cv2.LINE_AA, 4)


def clip_rect_halfplane(w: int, h: int, a: float, b: float, c: float) -> np.ndarray:
    """Image rectangle (with a 1 px margin) clipped to a u + b v + c >= 0; (K, 2) polygon."""
    poly = [(-1.0, -1.0), (w, -1.0), (w, h), (-1.0, h)]
    out = []
    for i in range(4):
        p, q = poly[i], poly[(i + 1) % 4]
        dp, dq = a * p[0] + b * p[1] + c, a * q[0] + b * q[1] + c
        if dp >= 0:
            out.append(p)
        if (dp >= 0) != (dq >= 0):
            s = dp / (dp - dq)
            out.append((p[0] + s * (q[0] - p[0]), p[1] + s * (q[1] - p[1])))
    return np.array(out, float).reshape(-1, 2)


def fill_batch(img: np.ndarray, pr: Projector, pc: np.ndarray,
               polys: list[tuple[slice | np.ndarray, tuple[int, ...]]], bbox: list[float] | None) -> None:
    """``fill_polygon`` of each polygon ``pc[rows]`` ((N, 3) camera coordinates of all polygons' vertices)
    in order, each clipped (``clipped_px``) and bbox-grown as ``fill_polygon`` would; the frustum test and the
    projection run once for all the vertices, the clip only for polygons not entirely inside."""
    if not polys:
        return
    planes = pr.planes
    inside = cast(np.ndarray, (_plane_distances(pc, planes) >= 0.0).all(axis=1))
    # inside vertices have z >= NEAR_M: the clamp only spares the others a division by ~0
    px = pc[:, :2] * pr.f2 / np.maximum(pc[:, 2:3], NEAR_M) + pr.c2
    if inside.all() or all(inside[rows].all() for rows, _ in polys):
        pts = np.round(px * 16.0).astype(np.int32)
        drawn = np.zeros(px.shape[0], bool)
        for rows, color in polys:
            cv2.fillPoly(img, [pts[rows].reshape(-1, 1, 2)], color, cv2.LINE_AA, 4)
            drawn[rows] = True
        if bbox is not None:
            sel = px[drawn]
            (u0, v0), (u1, v1) = sel.min(axis=0).tolist(), sel.max(axis=0).tolist()
            bbox[:] = [min(bbox[0], u0), min(bbox[1], v0), max(bbox[2], u1), max(bbox[3], v1)]
        return
    for rows, color in polys:
        if inside[rows].all():
            fill_polygon(img, px[rows], color, bbox)
        else:
            cl = clip_polygon_camera(pc[rows], planes)
            if cl.shape[0] >= 3:
                fill_polygon(img, pr.to_px(cl), color, bbox)


def platform_axes(heading_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """(forward, right) unit vectors (NED) of the platform."""
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    return np.array([ch, sh, 0.0]), np.array([-sh, ch, 0.0])


@functools.lru_cache(maxsize=64)
def ring_cos_sin(n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 1) cos and sin of n angles evenly spaced from 0 (read-only: cached)."""
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    c.flags.writeable = s.flags.writeable = False
    return c, s


def ellipse_ring(centre: np.ndarray, ax1: np.ndarray, ax2: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) points centre + cos(th) ax1 + sin(th) ax2 around an ellipse (``ring_cos_sin``'s angles)."""
    c, s = ring_cos_sin(n)
    return centre + c * ax1 + s * ax2
