"""Synthetic camera views with ground truth, from the SITL camera renderer: the CNN verifier's
training data (``tools/train_verifier.py``) and the detector's test views.

``random_view`` places the camera at a random range and angle from the marker on the vehicle roof (with
clutter, lighting, noise, blur and occluders), ``random_decoy_view`` at a decoy with no marker in the
scene; both are deterministic in their seed and return the BGR image with its ``ViewTruth``. Either pad
design (``companion.common.marker``): ``random_view(..., marker=spec)``; ``tag_views`` projects an
AprilTag pad's tags into a view and says which are wholly visible.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TypedDict

import cv2
import numpy as np

from companion.common.marker import AprilTagPadSpec, PadSpec, load_marker
from sitl.camera.model import CameraIntrinsics, CameraPose, look_at_rotation, project_with_depth
from sitl.camera.render.projection import NEAR_M, ellipse_ring, platform_axes
from sitl.camera.render.scene import (
    DECOY_KINDS,
    Decoy,
    Occluder,
    SceneState,
    ShadowBand,
    make_decoy,
    scatter_decoys,
)
from sitl.camera.renderer import render
from sitl.types import PlatformState


@dataclass(frozen=True, slots=True)
class EllipsePx:
    """An ellipse in the image: centre (u, v) px, semi-axes (major >= minor) px, major-axis angle in
    degrees from +u towards +v, in [0, 180)."""

    centre_px: tuple[float, float]
    semi_major_px: float
    semi_minor_px: float
    angle_deg: float


@dataclass(frozen=True, slots=True)
class ViewTruth:
    """Ground truth of a synthetic view.

    ``marker_present``: a marker is in the scene; ``marker_visible``: its outer ring is at least half
    visible (inside the image and not occluded) with a semi-minor axis >= 3 px; ``visible_fraction``:
    visible part of the outer disc area; ``marker_centre_px``: projected true centre (differs from the
    ellipse centre under perspective); ``outer_ellipse``: the projected outer ring edge;
    ``marker_x_angle_deg``: direction of marker +x (platform forward) in the image, from +u towards +v;
    ``decoys``: projected outlines of the decoys wholly in front of the camera; ``range_m``: camera to
    marker centre (or to the looked-at decoy); ``off_nadir_deg``: angle between the line of sight and
    the vertical; ``blur_px``: the frame's motion-blur vector; ``pose``, ``intrinsics``: the camera;
    ``platform``: the roof (true state) the marker is on, ``occluders``: the image-space occluders.
    For an AprilTag pad the "outer ring" is the pad's reference circle (``outer_diameter_m``).
    """

    marker_present: bool
    marker_visible: bool
    visible_fraction: float
    marker_centre_px: tuple[float, float] | None
    outer_ellipse: EllipsePx | None
    marker_x_angle_deg: float | None
    decoys: tuple[EllipsePx, ...]
    range_m: float
    off_nadir_deg: float
    blur_px: tuple[float, float]
    pose: CameraPose
    intrinsics: CameraIntrinsics
    platform: PlatformState | None = None
    occluders: tuple[Occluder, ...] = ()


@dataclass(frozen=True, slots=True)
class TagView:
    """One tag of an AprilTag pad in a view: its corners (4, 2) px in cv2.aruco's order (NaN behind the
    camera), its shortest side (px), and ``visible``: in front of the camera, wholly inside the image
    (2 px margin) and touching no occluder."""

    tag_id: int
    corners_px: np.ndarray
    min_side_px: float
    visible: bool


def tag_views(truth: ViewTruth, spec: AprilTagPadSpec) -> list[TagView]:
    """Each tag of ``spec`` (on ``truth.platform``'s roof) projected into the view, biggest first."""
    if truth.platform is None:
        return []
    ps = truth.platform
    fwd, right = platform_axes(ps.heading_rad)
    c = np.asarray(ps.position_ned_m, float)
    intr = truth.intrinsics
    out = []
    for t in spec.tags:
        xy = t.corners_m()
        pts = c + xy[:, :1] * fwd - xy[:, 1:] * right          # pad y is the platform's left
        uv, z = project_with_depth(intr, truth.pose, pts)
        side = float(np.min(np.linalg.norm(uv - np.roll(uv, 1, axis=0), axis=1))) if np.all(z > NEAR_M) \
            else math.nan
        inside = bool(np.all(z > NEAR_M) and np.all(uv >= 2.0) and np.all(uv[:, 0] <= intr.width_px - 3.0)
                      and np.all(uv[:, 1] <= intr.height_px - 3.0))
        clear = inside and not any(
            cv2.intersectConvexConvex(uv.astype(np.float32),
                                      np.asarray(o.vertices_px, np.float32))[0] > 0.0
            for o in truth.occluders)
        out.append(TagView(t.id, uv, side, bool(clear)))
    return out


def _ellipse_from_points(px: np.ndarray) -> EllipsePx:
    (cx, cy), (d1, d2), ang = cv2.fitEllipse(px.astype(np.float32))
    if d1 >= d2:
        major, minor, a = d1 / 2.0, d2 / 2.0, ang
    else:
        major, minor, a = d2 / 2.0, d1 / 2.0, ang + 90.0
    return EllipsePx((float(cx), float(cy)), float(major), float(minor), float(a % 180.0))


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation matrix mapping unit vector a onto unit vector b."""
    v = np.cross(a, b)
    c = float(a @ b)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _place_camera(
    g: np.random.Generator,
    target: np.ndarray,
    range_m: float,
    off_nadir_rad: float,
    intr: CameraIntrinsics,
    centre_jitter: float,
    blur: bool,
) -> CameraPose:
    az = float(g.uniform(0.0, 2.0 * math.pi))
    dirn = np.array(
        [
            math.sin(off_nadir_rad) * math.cos(az),
            math.sin(off_nadir_rad) * math.sin(az),
            -math.cos(off_nadir_rad),
        ]
    )
    cam = target + range_m * dirn
    r_look = look_at_rotation(tuple(cam), tuple(target), float(g.uniform(-0.25, 0.25)))
    u = intr.cx_px + centre_jitter * intr.width_px / 2.0 * float(g.uniform(-1.0, 1.0))
    v = intr.cy_px + centre_jitter * intr.height_px / 2.0 * float(g.uniform(-1.0, 1.0))
    dc = np.array([(u - intr.cx_px) / intr.fx_px, (v - intr.cy_px) / intr.fy_px, 1.0])
    dc /= np.linalg.norm(dc)
    r = r_look @ _rotation_taking(dc, np.array([0.0, 0.0, 1.0]))
    omega = (0.0, 0.0, 0.0)
    if blur and g.uniform() < 0.7:
        wdir = g.standard_normal(3)
        wdir /= np.linalg.norm(wdir)
        wx, wy, wz = (float(x) for x in wdir * g.uniform(0.0, 1.5))
        omega = (wx, wy, wz)
    return CameraPose.from_matrix(tuple(cam), r, omega)


class _SceneExtras(TypedDict, total=False):
    ground_seed: int
    noise_sigma: float
    gain: float
    shadow: ShadowBand
    body_color_bgr: tuple[int, int, int]


def _random_scene_extras(g: np.random.Generator, lighting: bool, noise: bool) -> _SceneExtras:
    """The random ``SceneState`` fields of a view: ground, noise, gain, shadow band, body colour."""
    out: _SceneExtras = {"ground_seed": int(g.integers(0, 4)), "noise_sigma": 0.0, "gain": 1.0}
    if noise:
        out["noise_sigma"] = float(g.uniform(0.5, 6.0))
    if lighting:
        out["gain"] = float(g.uniform(0.55, 1.4))
        if g.uniform() < 0.4:
            out["shadow"] = ShadowBand(
                float(g.uniform(0, math.pi)),
                float(g.uniform(-200, 200)),
                float(g.uniform(20, 150)),
                float(g.uniform(0.35, 0.75)),
                float(g.uniform(2, 25)),
            )
    b, gr, r = (int(x) for x in g.integers(25, 140, 3))
    out["body_color_bgr"] = (b, gr, r)
    return out


def _occluder_over(g: np.random.Generator, ell: EllipsePx) -> Occluder:
    """A quadrilateral covering part of the ellipse: a straight edge crossing it, extending outwards."""
    ang = float(g.uniform(0.0, 2.0 * math.pi))
    nrm = np.array([math.cos(ang), math.sin(ang)])
    tan = np.array([-nrm[1], nrm[0]])
    c = np.array(ell.centre_px)
    r = ell.semi_major_px
    edge = c + nrm * r * float(g.uniform(-0.3, 0.9))
    far = edge + nrm * 4.0 * r
    verts = [
        edge + tan * 4 * r,
        edge - tan * 4 * r * float(g.uniform(0.2, 1.0)),
        far - tan * 4 * r,
        far + tan * 4 * r,
    ]
    color = tuple(int(x) for x in g.integers(20, 200, 3))
    return Occluder(tuple((float(p[0]), float(p[1])) for p in verts), color)  # type: ignore[arg-type]


def _truth_for(
    pose: CameraPose, intr: CameraIntrinsics, scene: SceneState, target: np.ndarray, blur: tuple[float, float]
) -> ViewTruth:
    decoys = []
    for d in scene.decoys:
        ca, sa = math.cos(d.angle_rad), math.sin(d.angle_rad)
        ring = ellipse_ring(
            np.asarray(d.centre_ned_m),
            np.array([ca, sa, 0.0]) * d.radius_m,
            np.array([-sa, ca, 0.0]) * d.radius_m * d.aspect,
            48,
        )
        uv, z = project_with_depth(intr, pose, ring)
        if np.all(z > NEAR_M):
            decoys.append(_ellipse_from_points(uv))
    cam = np.asarray(pose.position_ned_m)
    los = target - cam
    rng_m = float(np.linalg.norm(los))
    off = math.degrees(math.acos(max(-1.0, min(1.0, los[2] / rng_m))))
    present = scene.marker is not None and scene.platform is not None
    centre_px = ell = x_ang = None
    frac = 0.0
    if present:
        assert scene.platform is not None and scene.marker is not None
        ps = scene.platform
        fwd, right = platform_axes(ps.heading_rad)
        c = np.asarray(ps.position_ned_m, float)
        r0 = scene.marker.outer_diameter_m / 2.0
        uv, z = project_with_depth(
            intr, pose, np.vstack([c, c + 0.5 * fwd, ellipse_ring(c, fwd * r0, right * r0, 96)])
        )
        if np.all(z > NEAR_M) and cam[2] < c[2]:
            centre_px = (float(uv[0, 0]), float(uv[0, 1]))
            x_ang = math.degrees(math.atan2(uv[1, 1] - uv[0, 1], uv[1, 0] - uv[0, 0]))
            ell = _ellipse_from_points(uv[2:])
            # visible fraction: rasterise the disc, the image bounds and the occluders
            pts = uv[2:]
            lo = np.floor(pts.min(axis=0)).astype(int) - 2
            hi = np.ceil(pts.max(axis=0)).astype(int) + 2
            size = hi - lo
            if size[0] * size[1] < 4_000_000:
                disc = np.zeros((size[1], size[0]), np.uint8)
                cv2.fillPoly(
                    disc, [np.round((pts - lo) * 16).astype(np.int32).reshape(-1, 1, 2)], 255, cv2.LINE_8, 4
                )
                total = max(1, int(np.count_nonzero(disc)))
                vis = np.zeros_like(disc)
                ix0, iy0 = max(0, -lo[0]), max(0, -lo[1])
                ix1, iy1 = min(size[0], intr.width_px - lo[0]), min(size[1], intr.height_px - lo[1])
                if ix1 > ix0 and iy1 > iy0:
                    vis[iy0:iy1, ix0:ix1] = 255
                for occ in scene.occluders:
                    op = np.asarray(occ.vertices_px, float) - lo
                    cv2.fillPoly(
                        vis, [np.round(op * 16).astype(np.int32).reshape(-1, 1, 2)], 0, cv2.LINE_8, 4
                    )
                frac = float(np.count_nonzero(disc & vis)) / total
    visible = bool(present and ell is not None and frac >= 0.5 and ell.semi_minor_px >= 3.0)
    return ViewTruth(
        present, visible, frac, centre_px, ell, x_ang, tuple(decoys), rng_m, off, blur, pose, intr,
        scene.platform if present else None, scene.occluders,
    )


def random_view(
    seed: int,
    range_m: float | None = None,
    off_nadir_deg: float | None = None,
    intrinsics: CameraIntrinsics | None = None,
    marker: PadSpec | None = None,
    blur: bool = True,
    lighting: bool = True,
    clutter: bool = True,
    occlusion_prob: float = 0.3,
    noise: bool = True,
    centre_jitter: float = 0.6,
) -> tuple[np.ndarray, ViewTruth]:
    """A random view of the marker on the vehicle roof, with its ground truth.

    ``range_m``: camera to marker centre (m; default uniform 5..35); ``off_nadir_deg``: line of sight
    from the vertical (default uniform 0..60); the marker centre lands uniformly within
    ``centre_jitter`` of the half-image around the centre; random exposure (2..12 ms) and camera
    rate (motion blur), gain/shadow band, noise, 0..10 decoys around the vehicle, and with
    ``occlusion_prob`` an occluding polygon over part of the marker. Deterministic in ``seed``.
    """
    g = np.random.default_rng(seed)
    spec = marker if marker is not None else load_marker()
    intr = intrinsics if intrinsics is not None else CameraIntrinsics()
    intr = dataclasses.replace(intr, exposure_s=min(float(g.uniform(0.002, 0.012)), 1.0 / intr.fps))
    rm = float(range_m) if range_m is not None else float(g.uniform(5.0, 35.0))
    off = math.radians(off_nadir_deg if off_nadir_deg is not None else float(g.uniform(0.0, 60.0)))
    roof_h = float(g.uniform(1.4, 2.4))
    pos = (float(g.uniform(-150, 150)), float(g.uniform(-150, 150)), -roof_h)
    ps = PlatformState(0.0, pos, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), float(g.uniform(-math.pi, math.pi)))
    target = np.asarray(pos, float)
    pose = _place_camera(g, target, rm, off, intr, centre_jitter, blur)
    extras = _random_scene_extras(g, lighting, noise)
    decoys: tuple[Decoy, ...] = ()
    if clutter:
        decoys = scatter_decoys(
            int(g.integers(0, 2**31)), (pos[0], pos[1], 0.0), max(4.0, 0.6 * rm), int(g.integers(0, 11))
        )
        # keep them off the vehicle footprint so they are visible
        decoys = tuple(
            d for d in decoys if math.hypot(d.centre_ned_m[0] - pos[0], d.centre_ned_m[1] - pos[1]) > 3.2
        )
    scene = SceneState(platform=ps, marker=spec, decoys=decoys, motion_blur=blur, **extras)
    if g.uniform() < occlusion_prob:
        t0 = _truth_for(pose, intr, scene, target, (0.0, 0.0))
        if t0.outer_ellipse is not None:
            scene = dataclasses.replace(scene, occluders=(_occluder_over(g, t0.outer_ellipse),))
    frame = render(0.0, pose, intr, scene, int(g.integers(0, 2**31)))
    return frame.image_bgr, _truth_for(pose, intr, scene, target, frame.blur_px)


def random_decoy_view(
    seed: int,
    range_m: float | None = None,
    off_nadir_deg: float | None = None,
    intrinsics: CameraIntrinsics | None = None,
    blur: bool = True,
    lighting: bool = True,
    noise: bool = True,
    vehicle_prob: float = 0.5,
    centre_jitter: float = 0.6,
) -> tuple[np.ndarray, ViewTruth]:
    """A random view with decoys and NO marker: the camera looks at a decoy (range/angle as in
    ``random_view``); with ``vehicle_prob`` the (marker-less) vehicle stands nearby. Truth lists the
    decoy outlines; ``marker_present`` is False."""
    g = np.random.default_rng(seed + 1_000_000_007)
    intr = intrinsics if intrinsics is not None else CameraIntrinsics()
    intr = dataclasses.replace(intr, exposure_s=min(float(g.uniform(0.002, 0.012)), 1.0 / intr.fps))
    rm = float(range_m) if range_m is not None else float(g.uniform(5.0, 35.0))
    off = math.radians(off_nadir_deg if off_nadir_deg is not None else float(g.uniform(0.0, 60.0)))
    centre = (float(g.uniform(-150, 150)), float(g.uniform(-150, 150)), 0.0)
    kind = DECOY_KINDS[int(g.integers(0, len(DECOY_KINDS)))]
    main = make_decoy(kind, centre, float(g.uniform(0.3, 0.9)), g)
    others = scatter_decoys(int(g.integers(0, 2**31)), centre, max(4.0, 0.6 * rm), int(g.integers(0, 9)))
    ps = None
    if g.uniform() < vehicle_prob:
        a = float(g.uniform(0, 2 * math.pi))
        d = float(g.uniform(3.5, 8.0))
        ps = PlatformState(
            0.0,
            (centre[0] + d * math.cos(a), centre[1] + d * math.sin(a), -float(g.uniform(1.4, 2.4))),
            (0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0),
            float(g.uniform(-math.pi, math.pi)),
        )
    target = np.asarray(centre, float)
    pose = _place_camera(g, target, rm, off, intr, centre_jitter, blur)
    extras = _random_scene_extras(g, lighting, noise)
    scene = SceneState(platform=ps, marker=None, decoys=(main, *others), motion_blur=blur, **extras)
    frame = render(0.0, pose, intr, scene, int(g.integers(0, 2**31)))
    return frame.image_bgr, _truth_for(pose, intr, scene, target, frame.blur_px)
