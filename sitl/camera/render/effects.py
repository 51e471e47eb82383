"""Image effects after the drawing passes: motion blur (a linear kernel along the image-plane motion
over the exposure), lighting (global gain, a soft shadow band) and sensor noise (gaussian, per channel,
from a fixed noise bank at a seeded offset)."""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from sitl.camera.model import CameraIntrinsics, CameraPose
from sitl.camera.render.scene import SceneState


def motion_blur_vector(pose: CameraPose, intr: CameraIntrinsics, surface_z_ned_m: float = 0.0,
                       surface_velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
                       ) -> tuple[float, float]:
    """Image-plane displacement (du, dv) px, over the exposure, of a horizontal surface at height
    ``-surface_z_ned_m`` moving at ``surface_velocity_ned_m_s`` (default: the ground), seen at the image
    centre: the camera's rotation plus its translation relative to the surface at the surface's depth."""
    wx, wy, _ = pose.angular_velocity_cam_rad_s
    du, dv = -intr.fx_px * wy, intr.fy_px * wx
    axis = pose.R[:, 2]
    height = surface_z_ned_m - pose.position_ned_m[2]
    if axis[2] > 1e-3 and height > 0.0:
        depth = max(0.5, height / axis[2])
        v_rel = np.asarray(pose.velocity_ned_m_s, float) - np.asarray(surface_velocity_ned_m_s, float)
        vc = pose.R.T @ v_rel
        du -= intr.fx_px * vc[0] / depth
        dv -= intr.fy_px * vc[1] / depth
    return du * intr.exposure_s, dv * intr.exposure_s


LONG_BLUR_KERNEL_PX = 13       # from this kernel size on, OpenCV's filter2D takes its slow DFT path


def apply_blur(img: np.ndarray, b: tuple[float, float]) -> np.ndarray:
    """Linear motion blur along ``b`` (px over the exposure): an anti-aliased line kernel, or for long
    blurs (kernel >= ``LONG_BLUR_KERNEL_PX``) a 1-D box along the blur direction (``_long_blur``)."""
    length = math.hypot(*b)
    if length < 0.75:
        return img
    k = 2 * int(math.ceil(length / 2.0)) + 1
    if k >= LONG_BLUR_KERNEL_PX:
        return _long_blur(img, b)
    c = (k - 1) / 2.0
    p0 = (int(round((c - b[0] / 2) * 16)), int(round((c - b[1] / 2) * 16)))
    p1 = (int(round((c + b[0] / 2) * 16)), int(round((c + b[1] / 2) * 16)))
    return cv2.filter2D(img, -1, _line_kernel(k, p0, p1), borderType=cv2.BORDER_REFLECT)


@functools.lru_cache(maxsize=256)
def _line_kernel(k: int, p0: tuple[int, int], p1: tuple[int, int]) -> np.ndarray:
    """Normalised k x k anti-aliased line kernel from p0 to p1 (1/16 px); read-only: cached."""
    ker = np.zeros((k, k), np.uint8)
    cv2.line(ker, p0, p1, 255, 1, cv2.LINE_AA, 4)
    kf = ker.astype(np.float32)
    kf /= kf.sum()
    kf.flags.writeable = False
    return kf


def _long_blur(img: np.ndarray, b: tuple[float, float]) -> np.ndarray:
    """A long linear motion blur at O(1) per pixel: a 1-D box of the blur's length (odd, ~length + 1 px,
    as the anti-aliased line kernel covers) along the blur direction. Along an image axis (within a
    fraction of a pixel over the length) directly; otherwise on the frame rotated by the angle to the
    nearest axis (<= 45 deg, bilinear) and rotated back. The frame is first extended by reflection (as
    filter2D's BORDER_REFLECT), so the edges blur like the interior. A fraction of the cost of the 2-D
    line kernel, which filter2D runs on its slow DFT path at these sizes."""
    length = math.hypot(*b)
    n = 2 * int(round(length / 2.0)) + 1
    h, w = img.shape[:2]
    ang = math.degrees(math.atan2(b[1], b[0]))
    # the nearest image axis: 0 (x) or 90 (y) deg, and the residual angle in (-45, 45]
    base = 90.0 * round(ang / 90.0)
    res = ang - base
    ksize = (n, 1) if int(round(base / 90.0)) % 2 == 0 else (1, n)
    pad = n // 2 + 2
    ext = cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    if abs(math.sin(math.radians(res))) * length < 0.5:
        return cv2.blur(ext, ksize, borderType=cv2.BORDER_REFLECT)[pad:pad + h, pad:pad + w]
    he, we = ext.shape[:2]
    c, s = abs(math.cos(math.radians(res))), abs(math.sin(math.radians(res)))
    cw, ch = int(math.ceil(we * c + he * s)) + 2, int(math.ceil(we * s + he * c)) + 2
    # ext -> canvas: rotate by -res about the centres (the blur direction onto the axis)
    m = cv2.getRotationMatrix2D((we / 2.0, he / 2.0), res, 1.0)
    m[0, 2] += (cw - we) / 2.0
    m[1, 2] += (ch - he) / 2.0
    rot = cv2.warpAffine(ext, m, (cw, ch), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rot = cv2.blur(rot, ksize, borderType=cv2.BORDER_REFLECT)
    # canvas -> the frame: the inverse map, offset by the padding (only the frame's pixels)
    m[0, 2] += m[0, 0] * pad + m[0, 1] * pad
    m[1, 2] += m[1, 0] * pad + m[1, 1] * pad
    return cv2.warpAffine(rot, m, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)


def apply_lighting(img: np.ndarray, scene: SceneState) -> np.ndarray:
    """``img`` times the scene's gain, and darkened under its shadow band (``ShadowBand``)."""
    if scene.shadow is None:
        if scene.gain != 1.0:
            return cv2.convertScaleAbs(img, alpha=scene.gain)
        return img
    sb = scene.shadow
    h, w = img.shape[:2]
    ca, sa = math.cos(sb.angle_rad), math.sin(sb.angle_rad)
    # signed distance along the band normal (-sin, cos) from the band centre line, on a 1/4 grid
    hs, ws = (h + 3) // 4, (w + 3) // 4
    u = (np.arange(ws, dtype=np.float32) * 4.0 + 1.5 - (w - 1) / 2.0) * -sa
    v = (np.arange(hs, dtype=np.float32) * 4.0 + 1.5 - (h - 1) / 2.0) * ca
    d = np.abs(v[:, None] + u[None, :] - sb.offset_px)
    inside = np.clip((sb.half_width_px + sb.softness_px / 2.0 - d) / max(sb.softness_px, 1e-3), 0.0, 1.0)
    gain = np.clip(scene.gain * (1.0 - (1.0 - sb.darkness) * inside) * 64.0, 0.0, 255.0).astype(np.uint8)
    gmap = cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR)
    return cv2.multiply(img, cv2.merge([gmap, gmap, gmap]), scale=1.0 / 64.0)


def apply_noise(img: np.ndarray, sigma: float, rng: np.random.Generator,
                inplace: bool = False) -> np.ndarray:
    """``img`` plus the noise bank at a random offset; ``inplace``: into ``img`` when it is a
    contiguous 3-channel frame (the caller owns it), saving a frame's allocation."""
    sq = int(round(sigma))
    if sq <= 0:
        return img
    h, w = img.shape[:2]
    pos, neg = noise_bank_split(h, w, sq)
    oy, ox = int(rng.integers(0, 64)), int(rng.integers(0, 64))
    if img.ndim != 3 or img.shape[2] != 3:
        return cv2.add(img, _noise_bank(h, w, sq)[oy : oy + h, ox : ox + w], dtype=cv2.CV_8U)
    if inplace and img.flags.c_contiguous and img.flags.writeable:
        out = cv2.add(img, pos[oy : oy + h, ox : ox + w], dst=img)
    else:
        out = cv2.add(img, pos[oy : oy + h, ox : ox + w])
    return cv2.subtract(out, neg[oy : oy + h, ox : ox + w], dst=out)


@functools.lru_cache(maxsize=8)
def _noise_bank(h: int, w: int, sigma_q: int) -> np.ndarray:
    """Gaussian noise (h + 64, w + 64, 3) int16 of 1-sigma ``sigma_q`` gray levels, fixed seed."""
    g = np.random.default_rng(1_000_003 + sigma_q)
    return np.round(g.standard_normal((h + 64, w + 64, 3)) * sigma_q).astype(np.int16)


@functools.lru_cache(maxsize=8)
def noise_bank_split(h: int, w: int, sigma_q: int) -> tuple[np.ndarray, np.ndarray]:
    """``_noise_bank`` as its positive and negative parts, uint8 each (at most one is non-zero per
    element): adding one and subtracting the other with saturation is exactly the clipped int16 sum,
    in two uint8 passes instead of a slower widening one."""
    bank = _noise_bank(h, w, sigma_q)
    return (np.clip(bank, 0, 255).astype(np.uint8), np.clip(-bank, 0, 255).astype(np.uint8))
