"""Lens distortion in the rendered image: the ideal image drawn on a larger pinhole canvas, then remapped
through the lens (one precomputed table per camera, cached).

Why a remap of the ideal image and not distorted geometry: the renderer draws planes by homography warps
(the ground, the marker texture) and straight-edged polygons, and a lens bends straight lines; distorting
the projected vertices would need every polygon tessellated and the warps replaced by per-pixel maps. The
remap is exact up to the bilinear resampling, shares OpenCV's model with the companion
(``companion.common.lens``), and costs one ``cv2.remap`` per frame.

The table: for every output (raw) pixel, the ideal pixel it sees (``undistortPoints`` to convergence),
on a canvas with the same fx, fy whose extent covers them all (barrel distortion sees beyond the
pinhole's frame: a 640 x 480, 60 deg camera with k1 = -0.25, k2 = 0.08 needs a 744 x 560 canvas).
Sensor effects (lighting, noise) come after the remap, at the output resolution; image-space occluders
too (they lie on the lens).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import cv2
import numpy as np

from sitl.camera.model import CameraIntrinsics

CANVAS_MARGIN_PX = 2        # beyond the table's extent (bilinear taps)


@dataclasses.dataclass(frozen=True)
class LensRemap:
    """``canvas``: the ideal pinhole the passes draw on; ``map1``/``map2``: ``cv2.remap`` tables (fixed
    point) from the output image into the canvas; ``origin_px``: the canvas pixel of the output image's
    ideal (0, 0)."""

    canvas: CameraIntrinsics
    map1: np.ndarray
    map2: np.ndarray
    origin_px: tuple[float, float]

    def apply(self, canvas_img: np.ndarray, out_size: tuple[int, int]) -> np.ndarray:
        """The canvas image seen through the lens: an image of ``out_size`` (w, h)."""
        out = cv2.remap(canvas_img, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        assert out.shape[1] == out_size[0] and out.shape[0] == out_size[1]
        return out


@functools.lru_cache(maxsize=4)
def lens_remap(intr: CameraIntrinsics) -> LensRemap:
    """The canvas and remap table of a camera with distortion (built once per camera and process)."""
    lm = intr.lens
    w, h = intr.width_px, intr.height_px
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    ideal = lm.undistort_px(np.column_stack((uu.ravel(), vv.ravel())))
    lo = np.floor(ideal.min(axis=0)) - CANVAS_MARGIN_PX
    hi = np.ceil(ideal.max(axis=0)) + CANVAS_MARGIN_PX
    ox, oy = -float(lo[0]), -float(lo[1])
    cw, ch = int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1
    canvas = CameraIntrinsics.calibrated(cw, ch, intr.fx_px, intr.fy_px, intr.cx_px + ox, intr.cy_px + oy,
                                         (), intr.fps, intr.exposure_s)
    mx = (ideal[:, 0] + ox).reshape(h, w).astype(np.float32)
    my = (ideal[:, 1] + oy).reshape(h, w).astype(np.float32)
    m1, m2 = cv2.convertMaps(mx, my, cv2.CV_16SC2)
    for a in (m1, m2):
        a.flags.writeable = False
    return LensRemap(canvas, m1, m2, (ox, oy))


def distorted_px(intr: CameraIntrinsics, pc: np.ndarray) -> tuple[float, float] | None:
    """Raw pixel of one camera-frame point (None behind the camera or outside the lens model)."""
    uv = intr.lens.project_cam((float(pc[0]), float(pc[1]), float(pc[2])))
    if uv is None or not all(math.isfinite(c) for c in uv):
        return None
    return uv
