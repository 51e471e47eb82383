"""The ground pass: the textured ground plane NED z = 0 and the sky, then the decoys lying on it.

The ground is the periodic texture (``textures``; texture rows = north, columns = east) warped with one
homography (``cv2.warpPerspective``, ``BORDER_WRAP`` tiles it) at the mip level of the visible ground's
footprint; the sky covers rays less than ``HORIZON_MARGIN_RAD`` below the horizon.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from sitl.camera.render.effects import apply_blur
from sitl.camera.render.projection import NEAR_M, Projector, clip_rect_halfplane, ellipse_ring, fill_polygon
from sitl.camera.render.scene import Decoy
from sitl.camera.render.textures import GROUND_RES_M, GROUND_TILE_PX, GroundTextures

HORIZON_MARGIN_RAD = math.radians(0.5)
SKY_BGR = (235, 205, 170)


def render_ground(img: np.ndarray, pr: Projector, textures: GroundTextures, seed: int, ground_scale: int = 1,
                  blur_px: tuple[float, float] | None = None, hidden: bool = False) -> int:
    """The textured ground plane (``textures`` of ``seed``) and the sky into ``img``; returns the mip
    level used. ``ground_scale`` > 1: the ground warped at 1/ground_scale resolution one mip level
    coarser, then upscaled. ``blur_px``: the ground's motion blur, applied to that coarse warp before
    its upscale (``ground_scale`` > 1 only), not to the sky. ``hidden``: a later pass paints over every
    pixel (``vehicle.vehicle_hides_frame``): only the level is computed, ``img`` is zeroed."""
    intr = pr.intr
    w, h = intr.width_px, intr.height_px
    r20, r21, r22 = pr.R[2].tolist()
    cam_n, cam_e, cam_d = pr.c.tolist()
    # ray z-component (NED down) of pixel (u, v): a u + b v + c, with the camera-frame ray (x, y, 1)
    a, b = r20 / pr.fx, r21 / pr.fy
    c = r22 - a * pr.cx - b * pr.cy
    eps = math.sin(HORIZON_MARGIN_RAD)
    if cam_d >= -1e-3:  # at or below the ground plane: nothing but a dark view
        img[:] = 30
        return -1
    ground = clip_rect_halfplane(w, h, a, b, c - eps)
    if ground.shape[0] < 3:
        img[:] = SKY_BGR
        return -1
    levels = textures.pyramid(seed)
    tiled = textures.tiled(seed)
    tile_m = GROUND_TILE_PX * GROUND_RES_M
    # texel footprint at a representative ground pixel (centroid of the visible ground) -> mip level
    uc, vc = ground.mean(axis=0)
    ray = pr.R @ np.array([(uc - pr.cx) / pr.fx, (vc - pr.cy) / pr.fy, 1.0])
    ray_len = float(np.linalg.norm(ray))
    ray_n, ray_e, ray_d = ray.tolist()
    dist = -cam_d / max(ray_d, eps) * ray_len
    # texture origin: whole tiles (the texture is periodic: the same image) such that the visible ground
    # falls inside the tiled level, where the warp runs its fast path (a warp that wraps around a small
    # tile for every pixel is several times slower)
    g_n = cam_n + ray_n * (-cam_d / max(ray_d, eps))
    g_e = cam_e + ray_e * (-cam_d / max(ray_d, eps))
    cos_inc = max(ray_d / ray_len, 0.05)
    gsd_m = dist / (pr.fx * math.sqrt(cos_inc))
    level = int(min(len(levels) - 1, max(0, math.floor(math.log2(max(gsd_m / GROUND_RES_M, 1.0)) + 0.25))))

    def origin(lvl: int) -> tuple[float, float]:
        half = (tiled[lvl].shape[0] // levels[lvl].shape[0]) // 2     # tiles from the edge to the middle
        return ((math.floor(g_n / tile_m + 0.5) - half) * tile_m,
                (math.floor(g_e / tile_m + 0.5) - half) * tile_m)

    if hidden:
        img[:] = 0
        return level
    if ground_scale > 1:
        # coarse ground: warp at 1/ground_scale resolution one mip level up, then upscale (the wrapped
        # perspective warp is memory bound: its cost goes with the pixel count)
        k = int(ground_scale)
        lvl = min(len(levels) - 1, level + k.bit_length() - 1)
        r = GROUND_RES_M * (1 << lvl)
        n0, e0 = origin(lvl)
        sw, sh = (w + k - 1) // k, (h + k - 1) // k
        down = _downscale_matrix(k)
        a_c = np.array([[0.0, r, n0], [r, 0.0, e0], [0.0, 0.0, 0.0]])
        small = cv2.warpPerspective(tiled[lvl], down @ pr.plane_homography(a_c), (sw, sh),
                                    flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        if blur_px is not None:
            small = apply_blur(small, (blur_px[0] / k, blur_px[1] / k))
        cv2.resize(small, (w, h), dst=img, interpolation=cv2.INTER_LINEAR)
    else:
        res = GROUND_RES_M * (1 << level)
        n0, e0 = origin(level)
        a_tex = np.array([[0.0, res, n0], [res, 0.0, e0], [0.0, 0.0, 0.0]])  # (col, row, 1) -> NED
        cv2.warpPerspective(
            tiled[level], pr.plane_homography(a_tex), (w, h), dst=img, flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_WRAP,
        )
    sky = clip_rect_halfplane(w, h, -a, -b, -(c - eps))
    fill_polygon(img, sky, SKY_BGR)
    return level


@functools.lru_cache(maxsize=8)
def _downscale_matrix(k: int) -> np.ndarray:
    """Pixel (u, v) -> the 1/k image's pixel, centres aligned (read-only: cached)."""
    m = np.array([[1.0 / k, 0.0, 0.5 / k - 0.5], [0.0, 1.0 / k, 0.5 / k - 0.5], [0.0, 0.0, 1.0]])
    m.flags.writeable = False
    return m


def _n_segments(pr: Projector, centre: np.ndarray, radius: float) -> int:
    """Polygon vertices for a ground circle of ``radius``: more the larger it appears."""
    depth = max(float(pr.to_cam(centre)[0, 2]), NEAR_M)
    r_px = pr.intr.fx_px * radius / depth
    return int(min(96, max(12, 2.0 * math.sqrt(r_px) * 3.0)))


def render_decoys(img: np.ndarray, pr: Projector, decoys: tuple[Decoy, ...]) -> None:
    """Each decoy's layers (ellipses on the ground, outermost first) into ``img``."""
    for d in decoys:
        c = np.asarray(d.centre_ned_m, float)
        pc = pr.to_cam(c)[0]
        if pc[2] < -d.radius_m:  # entirely behind the camera
            continue
        ca, sa = math.cos(d.angle_rad), math.sin(d.angle_rad)
        ax1 = np.array([ca, sa, 0.0]) * d.radius_m
        ax2 = np.array([-sa, ca, 0.0]) * d.radius_m * d.aspect
        n = _n_segments(pr, c, d.radius_m)
        for frac, gray in d.layers:
            fill_polygon(img, pr.clipped_px(ellipse_ring(c, ax1 * frac, ax2 * frac, n)), (gray, gray, gray))
