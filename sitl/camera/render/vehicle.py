"""The vehicle pass: the platform's ground shadow, its box body (Lambert-shaded faces, back faces
culled: the convex box needs no z-buffer) and the wheels on its sides; and the test whether that
shadow fills the whole frame (then the ground beneath needs no drawing).

The vehicle is a box ``body_length_m`` x ``body_width_m`` whose top is the roof at the platform's roof
height; a roof at ground level is a flat platform bed. All its vertices are built from a cached
template per heading and body and drawn in one batch (``projection.fill_batch``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from sitl.camera.render.projection import (
    QUAD_SIGNS,
    Projector,
    clip_polygon_camera,
    fill_batch,
    platform_axes,
    ring_cos_sin,
)
from sitl.camera.render.scene import RenderError, SceneState

SUN_DIR_NED = (-0.40, -0.40, -0.82)  # towards the sun (unit-ish): from the north-west, high
_SUN_UNIT = np.asarray(SUN_DIR_NED, float) / np.linalg.norm(np.asarray(SUN_DIR_NED, float))
_SUN_UNIT.flags.writeable = False


def shade(normal_ned: np.ndarray, color: tuple[int, int, int]) -> tuple[int, int, int]:
    """``color`` on a face with outward ``normal_ned``: ambient plus Lambert light from the sun."""
    k = 0.45 + 0.55 * max(0.0, float(normal_ned @ _SUN_UNIT))
    return (int(color[0] * k), int(color[1] * k), int(color[2] * k))


# box corners (forward sign, right sign, top = 0 / bottom = 1) and the faces' corner indices (the
# draw order and vertex order of the per-face polygons)
_BOX_CORNERS = ((1, -1, 0), (1, 1, 0), (-1, 1, 0), (-1, -1, 0),
                (1, -1, 1), (1, 1, 1), (-1, 1, 1), (-1, -1, 1))
_BOX_FACES = np.array([[0, 1, 2, 3], [0, 1, 5, 4], [3, 2, 6, 7], [1, 2, 6, 5], [0, 3, 7, 4]])
_WHEEL_SIDES = np.array([1.0, 1.0, -1.0, -1.0])  # per wheel: side, then the axle sign
_WHEEL_AXLES = np.array([1.0, -1.0, 1.0, -1.0])
_DOWN = np.array([0.0, 0.0, 1.0])
for _a in (_BOX_FACES, _WHEEL_SIDES, _WHEEL_AXLES, _DOWN):
    _a.flags.writeable = False
# vertex rows of the batch: shadow 0-3, box corners 4-11, tyres 12-91 (4 x 20), hubs 92-139 (4 x 12),
# wheel centres 140-143 (culling only)
_TYRE_ROWS = tuple(slice(12 + 20 * i, 32 + 20 * i) for i in range(4))
_HUB_ROWS = tuple(slice(92 + 12 * i, 104 + 12 * i) for i in range(4))
_FACE_ROWS = tuple(np.ascontiguousarray(f + 4) for f in _BOX_FACES)


@dataclass(frozen=True)
class _VehicleTemplate:
    """What the vehicle's geometry depends on besides its position (cached per heading and body).

    ``terms`` (T, N, 3): vertex v = (...((base + terms[0, v]) + terms[1, v]) + ...), the same sums in
    the same order as the per-polygon expressions (padding terms are -0.0, the exact identity of
    IEEE addition); ``face_normals`` (5, 3), ``wheel_normals`` (4, 3): outward normals (culling);
    ``face_colors``: the shaded colours (only the roof's for a flat bed)."""

    terms: np.ndarray
    face_normals: np.ndarray
    wheel_normals: np.ndarray
    face_colors: tuple[tuple[int, int, int], ...]


@functools.lru_cache(maxsize=16)
def _vehicle_template(heading_rad: float, hl: float, hw: float, z_top: float, z_bot: float,
                      clearance_m: float, color: tuple[int, int, int]) -> _VehicleTemplate:
    fwd, right = platform_axes(heading_rad)
    down = _DOWN
    flat = z_top >= z_bot
    n = 8 if flat else 144
    terms = np.full((3 if flat else 6, n, 3), -0.0)
    # soft ground shadow
    terms[0, 0:4] = (QUAD_SIGNS[:, :1] * (hl + 0.3)) * fwd
    terms[1, 0:4] = (QUAD_SIGNS[:, 1:] * (hw + 0.3)) * right
    corners = np.array(_BOX_CORNERS[:4] if flat else _BOX_CORNERS, float)
    terms[0, 4:4 + len(corners)] = (corners[:, :1] * hl) * fwd
    terms[1, 4:4 + len(corners)] = (corners[:, 1:2] * hw) * right
    terms[2, 4:4 + len(corners)] = np.where(corners[:, 2:] == 0.0, z_top, z_bot) * down
    normals = np.array([-down, fwd, -fwd, right, -right])
    top_col = tuple(min(255, int(x * 1.15)) for x in color)
    cols = tuple(shade(normals[f], top_col if f == 0 else color)  # type: ignore[arg-type]
                 for f in range(1 if flat else 5))
    if not flat:
        # wheel centre (base + ax fwd + side (hw + 0.02) right - r down), tyre and hub rings around it
        wheel_r = min(0.38, clearance_m + 0.1)
        f_r, d_r = fwd * wheel_r, down * wheel_r
        c20, s20 = ring_cos_sin(20)
        c12, s12 = ring_cos_sin(12)
        t1 = (_WHEEL_AXLES * (hl - 0.9))[:, None] * fwd
        t2 = (_WHEEL_SIDES * (hw + 0.02))[:, None] * right
        t3 = (-wheel_r) * down
        for rows, reps in ((slice(12, 92), 20), (slice(92, 140), 12), (slice(140, 144), 1)):
            terms[0, rows] = np.repeat(t1, reps, axis=0)
            terms[1, rows] = np.repeat(t2, reps, axis=0)
            terms[2, rows] = t3
        terms[3, 12:92] = np.tile(c20 * f_r, (4, 1))
        terms[4, 12:92] = np.tile(s20 * d_r, (4, 1))
        terms[3, 92:140] = np.repeat((_WHEEL_SIDES * 0.01)[:, None] * right, 12, axis=0)
        terms[4, 92:140] = np.tile(c12 * (f_r * 0.45), (4, 1))
        terms[5, 92:140] = np.tile(s12 * (d_r * 0.45), (4, 1))
    terms.flags.writeable = False
    wheel_normals = _WHEEL_SIDES[:, None] * right
    for arr in (normals, wheel_normals):
        arr.flags.writeable = False
    return _VehicleTemplate(terms, normals, wheel_normals, cols)


FILL_INTERIOR_MARGIN_PX = 3.0  # an AA fill sets pixels this far inside its outline to exactly its colour


def vehicle_hides_frame(pr: Projector, scene: SceneState) -> bool:
    """True when the vehicle's ground shadow, as ``render_vehicle`` will fill it (clipped, 1/16 px
    vertices), covers every pixel with at least ``FILL_INTERIOR_MARGIN_PX`` to spare: the fill then
    sets each pixel to its colour whatever lay beneath, so the ground under it needs no drawing (a
    camera low over the platform bed: the ground's warp, its blur and upscale are saved)."""
    ps = scene.platform
    assert ps is not None
    # quick reject: the rays through both ends of the middle row (angle 2 atan(cx / fx) apart) meet the
    # ground at least 2 H sin(atan(cx / fx)) apart, H the camera's height; both inside the shadow
    # needs that <= its diameter d (checked with a factor 2 to spare)
    d = math.hypot(scene.body_length_m + 0.6, scene.body_width_m + 0.6)
    t = pr.cx / pr.fx
    if -float(pr.c[2]) * t / math.sqrt(1.0 + t * t) > d:
        return False
    cn, ce, roof_z = (float(x) for x in ps.position_ned_m)
    tpl = _vehicle_template(float(ps.heading_rad), scene.body_length_m / 2.0, scene.body_width_m / 2.0,
                            roof_z, -scene.body_clearance_m, scene.body_clearance_m,
                            tuple(scene.body_color_bgr))
    quad = (np.array([cn, ce, 0.0]) + tpl.terms[0, :4]) + tpl.terms[1, :4]
    cl = clip_polygon_camera(pr.to_cam(quad), pr.planes)
    if cl.shape[0] < 3:
        return False
    # the clipped quad is convex: the frame is inside when its corner pixels are, m px inside every edge
    poly = (np.round(pr.to_px(cl) * 16.0) / 16.0).tolist()
    m = FILL_INTERIOR_MARGIN_PX
    w, h = pr.intr.width_px - 1.0, pr.intr.height_px - 1.0  # the outermost pixel centres
    corners = ((0.0, 0.0), (w, 0.0), (w, h), (0.0, h))
    area2 = sum(poly[i - 1][0] * poly[i][1] - poly[i][0] * poly[i - 1][1] for i in range(len(poly)))
    if abs(area2) < 1.0:
        return False
    sgn = 1.0 if area2 > 0 else -1.0
    for i in range(len(poly)):
        (x0, y0), (x1, y1) = poly[i - 1], poly[i]
        ex, ey = x1 - x0, y1 - y0
        elen = math.hypot(ex, ey)
        if elen == 0.0:
            continue
        for qx, qy in corners:
            if sgn * (ex * (qy - y0) - ey * (qx - x0)) < m * elen:
                return False
    return True


def render_vehicle(img: np.ndarray, pr: Projector, scene: SceneState,
                   bbox: list[float] | None = None) -> bool:
    """Draw the box, its ground shadow and wheels; True when the roof faces the camera. ``bbox``
    ([u0, v0, u1, v1], px) grows to cover every polygon drawn.

    All vertices are built (the same arithmetic per vertex as one polygon at a time, from a cached
    template) and taken to camera coordinates in one batch; back faces and hidden wheels are culled
    before drawing."""
    ps = scene.platform
    assert ps is not None
    cn, ce, roof_z = (float(x) for x in ps.position_ned_m)
    z_top, z_bot = roof_z, -scene.body_clearance_m
    if z_top > 1e-6:
        raise RenderError(f"roof height {-roof_z} m is below the ground")
    tpl = _vehicle_template(float(ps.heading_rad), scene.body_length_m / 2.0, scene.body_width_m / 2.0,
                            z_top, z_bot, scene.body_clearance_m, tuple(scene.body_color_bgr))
    verts = np.array([cn, ce, 0.0]) + tpl.terms[0]
    for t in tpl.terms[1:]:
        verts += t
    polys: list[tuple[slice | np.ndarray, tuple[int, ...]]] = [(slice(0, 4), (28, 34, 30))]
    if z_top >= z_bot:
        # a roof at (or just above) ground level (the paper's Simulation B: h_p = 0): a flat, dark
        # platform bed lying on the ground, no sides and no wheels
        if pr.c[2] >= z_top:
            fill_batch(img, pr, pr.to_cam(verts[:4]), polys, bbox)
            return False
        polys.append((slice(4, 8), tpl.face_colors[0]))
        fill_batch(img, pr, pr.to_cam(verts), polys, bbox)
        return True
    # np.mean's arithmetic (sum, then / count)
    means = np.add.reduce(verts[4:12][_BOX_FACES], axis=1) / 4
    facing = (((means - pr.c) * tpl.face_normals).sum(axis=1) < 0.0).tolist()
    for f in range(5):
        if facing[f]:
            polys.append((_FACE_ROWS[f], tpl.face_colors[f]))
    # wheels (vertical discs just outside the body sides) on the sides facing the camera, drawn over
    # the side face: tyre + hub, elliptical in the image, not the marker
    seen = (((verts[140:144] - pr.c) * tpl.wheel_normals).sum(axis=1) < 0.0).tolist()
    for i in range(4):
        if seen[i]:
            polys.append((_TYRE_ROWS[i], (22, 22, 24)))
            polys.append((_HUB_ROWS[i], (120, 120, 125)))
    fill_batch(img, pr, pr.to_cam(verts[:140]), polys, bbox)
    return bool(facing[0])
