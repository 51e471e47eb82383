"""The marker pass: the landing pad's board (either design) (``draw_marker``'s texture at the nearest of a few
resolutions) warped onto the roof by one homography, centre = roof centre, marker +x = platform
heading, marker +y = the platform's left (the board as drawn is seen from above with its +column edge
forward), masked by its clipped outline and blended along its anti-aliased edge."""

from __future__ import annotations

import math
from typing import Any, cast

import cv2
import numpy as np

from companion.common.marker import PadSpec
from sitl.camera.render.projection import (
    NEAR_M,
    QUAD_SIGNS,
    Projector,
    clip_polygon_camera,
    fill_polygon,
    platform_axes,
)
from sitl.camera.render.textures import marker_texture_gray
from sitl.types import PlatformState

MARKER_PPM_LEVELS = (25.0, 50.0, 100.0, 200.0, 400.0, 800.0, 1600.0)  # board texture resolutions (px/m)


def render_marker(img: np.ndarray, pr: Projector, ps: PlatformState, spec: PadSpec) -> None:
    """The marker board on the roof into ``img`` (BGR frame)."""
    fwd, right = platform_axes(ps.heading_rad)
    left = -right
    centre = np.asarray(ps.position_ned_m, float)
    hb = spec.board_size_m / 2.0
    quad = (centre + (QUAD_SIGNS[:, :1] * hb) * fwd) + (QUAD_SIGNS[:, 1:] * hb) * left
    clipped = clip_polygon_camera(pr.to_cam(quad), pr.planes)
    if clipped.shape[0] < 3:
        return
    poly = pr.to_px(clipped)
    w, h = pr.intr.width_px, pr.intr.height_px
    (u_lo, v_lo), (u_hi, v_hi) = poly.min(axis=0).tolist(), poly.max(axis=0).tolist()
    x0, y0 = max(0, int(math.floor(u_lo)) - 1), max(0, int(math.floor(v_lo)) - 1)
    x1, y1 = min(w, int(math.ceil(u_hi)) + 2), min(h, int(math.ceil(v_hi)) + 2)
    if x1 <= x0 or y1 <= y0:
        return
    # texture resolution: about one texel per pixel at the nearest visible part of the board
    depth = max(NEAR_M, float(clipped[:, 2].min()))
    img_ppm = pr.fx / depth
    ppm = next((p for p in MARKER_PPM_LEVELS if p >= img_ppm), MARKER_PPM_LEVELS[-1])
    tex = marker_texture_gray(spec, ppm)
    n = tex.shape[0]
    c0 = (n - 1) / 2.0
    s = spec.board_size_m / n  # metres per texel (draw_marker rounds the size)
    # texel (col, row): marker x = (col - c0) s (forward), marker y = (c0 - row) s (left)
    a_tex = np.empty((3, 3))
    a_tex[:, 0], a_tex[:, 1], a_tex[:, 2] = fwd * s, -left * s, centre - c0 * s * fwd + c0 * s * left
    hom = pr.plane_homography(a_tex)
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    roi_w, roi_h = x1 - x0, y1 - y0
    # the board is grey: warped as one channel (the same bilinear arithmetic per channel as the BGR
    # texture's, a third of the work)
    warped = cv2.warpPerspective(
        tex, shift @ hom, (roi_w, roi_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )
    mask = np.zeros((roi_h, roi_w), np.uint8)
    fill_polygon(mask, poly - np.array([x0, y0]), 255)
    roi = img[y0:y1, x0:x1]
    # anti-aliased edge: blend by the (AA-filled) outline's coverage. Inside the outline (coverage 1)
    # the blend is the board itself and outside it (0) the image: copied; ``cv2.blendLinear`` runs on
    # the partly covered outline pixels only (a whole ROI's blend with float weights is far dearer for
    # a frame-filling board), the same values
    board = cv2.cvtColor(warped, cv2.COLOR_GRAY2BGR)
    cv2.copyTo(board, cv2.inRange(mask, 255, 255), roi)
    found = cv2.findNonZero(cv2.inRange(mask, 1, 254))
    if found is not None:
        pts = cast("np.ndarray[Any, np.dtype[np.int32]]", found.reshape(-1, 2))
        # gathers by flat index (take) where the layouts allow: cheaper than 2-D fancy indexing
        flat = np.asarray(pts[:, 1] * roi_w + pts[:, 0], np.intp)
        w1 = mask.ravel().take(flat).astype(np.float32)[:, None] * (1.0 / 255.0)
        src = board.reshape(-1, 3).take(flat, axis=0)[:, None, :]
        if img.flags.c_contiguous:    # a flat view of the frame
            gi = np.asarray((pts[:, 1] + y0) * img.shape[1] + (pts[:, 0] + x0), np.intp)
            dst = img.reshape(-1, 3)
            dst[gi] = cv2.blendLinear(src, dst.take(gi, axis=0)[:, None, :], w1, 1.0 - w1).reshape(-1, 3)
        else:                         # a view into a padded blur canvas (strided rows): 2-D indexing
            edge = (pts[:, 1], pts[:, 0])
            roi[edge] = cv2.blendLinear(src, roi[edge][:, None, :], w1, 1.0 - w1).reshape(-1, 3)
