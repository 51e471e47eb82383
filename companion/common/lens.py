"""The camera model: pinhole intrinsics plus OpenCV's lens distortion (pure numeric core).

Shared by the companion (pixel -> ray of its detections, ``companion.vision.geometry``; calibration files,
``companion.camera.calibration``) and the SITL (the renderer's lens, ``sitl.camera.render.lens``), so both
sides distort and undistort with the same arithmetic.

Pixels: (u, v) = (column, row), pixel centres at integer coordinates. Camera frame: OpenCV (x right,
y down, z along the optical axis).

Distortion: OpenCV's model and coefficient order ``(k1, k2, p1, p2[, k3[, k4, k5, k6]])`` (4, 5 or 8
values; ``()`` = an ideal pinhole): a normalised point ``(x, y) = (X/Z, Y/Z)`` with ``r^2 = x^2 + y^2``
is imaged at

    x_d = x R + 2 p1 x y + p2 (r^2 + 2 x^2),   y_d = y R + p1 (r^2 + 2 y^2) + 2 p2 x y,
    R = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6),

then ``u = fx x_d + cx``, ``v = fy y_d + cy``. "Raw" pixels are where the lens puts a point (what the
detector sees); "ideal" pixels are where the pinhole ``K`` alone would put it. Undistortion inverts the
model iteratively (``cv2.undistortPoints`` run to convergence, not its default 5 iterations: those leave
0.02 px at the corners of a k1 = -0.25 lens). A model is refused (``LensError``) unless it is invertible
over the whole image: the radial mapping increasing out to beyond the image corners, and every border
pixel undistorted and distorted back within ``ROUND_TRIP_TOL_PX``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

DISTORTION_LENGTHS = (0, 4, 5, 8)
ROUND_TRIP_TOL_PX = 1e-3
# cv2.undistortPoints to convergence: EPS is its reprojection error in px
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-9)
# OpenCV 4.x: undistortPointsIter; 5.x: undistortPoints takes the criteria
_UNDISTORT_ITER = getattr(cv2, "undistortPointsIter", None)
_R_SCAN_MAX = 4.0           # normalised radius (76 deg off axis) searched for the end of monotonicity
_R_SCAN_STEP = 1e-3


class LensError(ValueError):
    """Invalid intrinsics or a distortion model that cannot be inverted over the image."""


def _cv_undistort(points_px: FloatArray, k: FloatArray, d: FloatArray) -> FloatArray:
    """(N, 2) raw pixels -> (N, 2) ideal normalised coordinates, iterated to convergence."""
    src = np.ascontiguousarray(points_px, float).reshape(-1, 1, 2)
    if _UNDISTORT_ITER is not None:
        out = _UNDISTORT_ITER(src, k, d, None, None, _CRITERIA)
    else:
        out = cv2.undistortPoints(src, k, d, None, None, None, _CRITERIA)
    return np.asarray(out, float).reshape(-1, 2)


@functools.lru_cache(maxsize=8)
def _unit_circle(n: int) -> tuple[FloatArray, FloatArray]:
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    c, s = np.cos(th), np.sin(th)
    c.flags.writeable = s.flags.writeable = False
    return c, s


def _coeffs8(d: Sequence[float]) -> tuple[float, ...]:
    return tuple(float(c) for c in d) + (0.0,) * (8 - len(d))


def distort_normalized(x: FloatArray, y: FloatArray, distortion: Sequence[float]
                       ) -> tuple[FloatArray, FloatArray]:
    """Ideal normalised coordinates -> distorted normalised coordinates (arrays, element by element)."""
    k1, k2, p1, p2, k3, k4, k5, k6 = _coeffs8(distortion)
    r2 = x * x + y * y
    radial = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xy = x * y
    return (x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy)


def _radial_scale(r2: FloatArray, distortion: Sequence[float]) -> FloatArray:
    k1, k2, _, _, k3, k4, k5, k6 = _coeffs8(distortion)
    return (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))


def monotonic_radius(distortion: Sequence[float]) -> float:
    """The normalised (ideal) radius up to which the radial mapping r -> r R(r) increases (and its
    denominator stays positive): beyond it the lens model folds back and is not invertible. ``inf`` when
    it increases over the whole scanned range (76 deg off axis)."""
    if not any(distortion):
        return math.inf
    r = np.arange(0.0, _R_SCAN_MAX + _R_SCAN_STEP, _R_SCAN_STEP)
    r2 = r * r
    _, _, _, _, _, k4, k5, k6 = _coeffs8(distortion)
    den = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
    rd = r * _radial_scale(r2, distortion)
    bad = np.flatnonzero((den[1:] <= 0.0) | (np.diff(rd) <= 0.0))
    return math.inf if bad.size == 0 else float(r[bad[0]])


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """A camera: image size (px), pinhole ``K`` (px) and lens distortion (OpenCV order, module doc).

    ``pixel_to_ray_cam`` / ``project_cam`` map RAW pixels (undistorting / distorting when there is a
    distortion); ``pinhole`` is the same camera without its distortion, whose pixels are the "ideal" ones
    that ``undistort_px`` returns. ``from_hfov`` builds an ideal pinhole with square pixels and the
    principal point at the image centre ``((W - 1)/2, (H - 1)/2)`` (pixel centres at integer coordinates,
    the convention of OpenCV's contour points and of the SITL renderer)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    distortion: tuple[float, ...] = ()
    # the ideal radius^2 beyond which project_cam returns None (the model folds there); set at init
    _r2_valid: float = field(default=math.inf, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        vals = (self.fx_px, self.fy_px, self.cx_px, self.cy_px, *self.distortion)
        if (self.width_px <= 0 or self.height_px <= 0 or not all(math.isfinite(v) for v in vals)
                or not (self.fx_px > 0 and self.fy_px > 0)):
            raise LensError(f"invalid intrinsics {self!r}")
        if len(self.distortion) not in DISTORTION_LENGTHS:
            raise LensError(f"distortion: expected 4, 5 or 8 coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]), "
                            f"got {len(self.distortion)}")
        if self.has_distortion:
            object.__setattr__(self, "_r2_valid", self._check_invertible())

    @classmethod
    def from_hfov(cls, width_px: int = 640, height_px: int = 480,
                  hfov_rad: float = math.radians(60.0)) -> CameraIntrinsics:
        if not (0.0 < hfov_rad < math.pi):
            raise LensError(f"hfov_rad must be in (0, pi), got {hfov_rad!r}")
        f = (width_px / 2.0) / math.tan(hfov_rad / 2.0)
        # pixel centres at integer coordinates (OpenCV's contours and ellipse fits use them): the image
        # centre is ((W - 1) / 2, (H - 1) / 2); W / 2 was half a pixel off (0.9 mrad at 640 px, 60 deg)
        return cls(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    # ------------------------------------------------------------------ properties
    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.distortion)

    @property
    def pinhole(self) -> CameraIntrinsics:
        """This camera without its lens distortion (itself when it has none)."""
        if not self.has_distortion:
            return self
        return CameraIntrinsics(self.width_px, self.height_px, self.fx_px, self.fy_px, self.cx_px,
                                self.cy_px)

    @property
    def camera_matrix(self) -> FloatArray:
        """3x3 ``K`` (px)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])

    @property
    def hfov_deg(self) -> float:
        """Horizontal field of view of the pinhole ``K`` (deg)."""
        return math.degrees(2.0 * math.atan(0.5 * self.width_px / self.fx_px))

    def _dist_array(self) -> FloatArray:
        return np.asarray(self.distortion if self.distortion else (0.0, 0.0, 0.0, 0.0), float)

    # ------------------------------------------------------------------ raw pixels <-> normalised
    def undistort_normalized(self, points_px: FloatArray) -> FloatArray:
        """(N, 2) raw pixels -> (N, 2) ideal normalised coordinates (x/z, y/z)."""
        p = np.asarray(points_px, float).reshape(-1, 2)
        if not self.has_distortion:
            return np.column_stack(((p[:, 0] - self.cx_px) / self.fx_px, (p[:, 1] - self.cy_px) / self.fy_px))
        return _cv_undistort(p, self.camera_matrix, self._dist_array())

    def distort_normalized(self, xn: FloatArray) -> FloatArray:
        """(N, 2) ideal normalised coordinates -> (N, 2) raw pixels."""
        q = np.asarray(xn, float).reshape(-1, 2)
        xd, yd = distort_normalized(q[:, 0], q[:, 1], self.distortion) if self.has_distortion \
            else (q[:, 0], q[:, 1])
        return np.column_stack((self.fx_px * xd + self.cx_px, self.fy_px * yd + self.cy_px))

    def undistort_px(self, points_px: FloatArray) -> FloatArray:
        """(N, 2) raw pixels -> (N, 2) ideal pixels (the pinhole's)."""
        p = np.asarray(points_px, float).reshape(-1, 2)
        if not self.has_distortion:
            return p.copy()
        n = self.undistort_normalized(p)
        n[:, 0] = n[:, 0] * self.fx_px + self.cx_px
        n[:, 1] = n[:, 1] * self.fy_px + self.cy_px
        return n

    def distort_px(self, point_px: tuple[float, float]) -> tuple[float, float]:
        """One ideal pixel -> the raw pixel where the lens images it (the same tuple without distortion)."""
        if not self.has_distortion:
            return point_px
        x = (float(point_px[0]) - self.cx_px) / self.fx_px
        y = (float(point_px[1]) - self.cy_px) / self.fy_px
        u, v = self._distort_one(x, y)
        return (u, v)

    def _distort_one(self, x: float, y: float) -> tuple[float, float]:
        k1, k2, p1, p2, k3, k4, k5, k6 = _coeffs8(self.distortion)
        r2 = x * x + y * y
        radial = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return (self.fx_px * xd + self.cx_px, self.fy_px * yd + self.cy_px)

    # ------------------------------------------------------------------ rays
    def pixel_to_ray_cam(self, u_px: float, v_px: float) -> tuple[float, float, float]:
        """Unit ray (camera frame) through raw pixel (u right, v down)."""
        if self.has_distortion:
            n = self.undistort_normalized(np.array([[u_px, v_px]], float))
            x, y = float(n[0, 0]), float(n[0, 1])
        else:
            x = (u_px - self.cx_px) / self.fx_px
            y = (v_px - self.cy_px) / self.fy_px
        n2 = math.sqrt(x * x + y * y + 1.0)
        return (x / n2, y / n2, 1.0 / n2)

    def project_cam(self, v_cam: Sequence[float]) -> tuple[float, float] | None:
        """Raw pixel (u, v) of a camera-frame point/direction; None if behind the camera (or, with a
        distortion, so far off axis that the lens model no longer applies)."""
        x, y, z = (float(c) for c in v_cam)
        if z <= 1e-9:
            return None
        if not self.has_distortion:
            return (self.cx_px + self.fx_px * x / z, self.cy_px + self.fy_px * y / z)
        xn, yn = x / z, y / z
        if xn * xn + yn * yn >= self._r2_valid:
            return None
        return self._distort_one(xn, yn)

    # ------------------------------------------------------------------ ellipses
    def undistort_ellipse(self, ellipse: Sequence[float], n_samples: int = 36
                          ) -> tuple[float, float, float, float, float] | None:
        """A raw-pixel ellipse (cx, cy, semi-major, semi-minor, angle_deg of the major axis) -> the
        ellipse through its undistorted boundary in ideal pixels (least-squares conic through
        ``n_samples`` boundary points); None when degenerate. Without distortion: the same values."""
        cx, cy, a, b, ang = (float(v) for v in ellipse)
        if not (a > 0.0 and b > 0.0 and all(math.isfinite(v) for v in (cx, cy, a, b, ang))):
            return None
        if not self.has_distortion:
            return (cx, cy, a, b, ang)
        t = math.radians(ang)
        cos_th, sin_th = _unit_circle(n_samples)
        ca, sa = math.cos(t), math.sin(t)
        pts = np.empty((n_samples, 2))
        pts[:, 0] = cx + a * ca * cos_th - b * sa * sin_th
        pts[:, 1] = cy + a * sa * cos_th + b * ca * sin_th
        return fit_ellipse(self.undistort_px(pts))

    # ------------------------------------------------------------------ validation
    def _check_invertible(self) -> float:
        """The ideal radius^2 of validity; raises ``LensError`` unless the model inverts over the image."""
        r_mono = monotonic_radius(self.distortion)
        w, h = self.width_px, self.height_px
        # the image border, 1 px apart along each edge (and 1 px outside: interpolation needs it)
        us, vs = np.arange(-1.0, w + 1.0), np.arange(-1.0, h + 1.0)
        border = np.concatenate([np.column_stack((us, np.full_like(us, -1.0))),
                                 np.column_stack((us, np.full_like(us, float(h)))),
                                 np.column_stack((np.full_like(vs, -1.0), vs)),
                                 np.column_stack((np.full_like(vs, float(w)), vs))])
        n = _cv_undistort(border, self.camera_matrix, self._dist_array())
        r_img = float(np.sqrt((n * n).sum(axis=1)).max()) if np.all(np.isfinite(n)) else math.inf
        back = self.distort_normalized(n) if np.all(np.isfinite(n)) else border + math.inf
        err = float(np.abs(back - border).max())
        if not (r_img < r_mono and err <= ROUND_TRIP_TOL_PX):
            raise LensError(
                f"distortion {self.distortion} is not invertible over the {w}x{h} image (the lens model "
                f"folds back at normalised radius {r_mono:.3f}, the image corners need {r_img:.3f}; "
                f"round trip error {err:.2g} px)")
        # project_cam: up to the fold (or well beyond the image where the model never folds)
        return min(r_mono, 2.0 * r_img) ** 2


def fit_ellipse(points_px: FloatArray) -> tuple[float, float, float, float, float] | None:
    """Least-squares conic through (N >= 5, 2) points as (cx, cy, semi-major, semi-minor, angle_deg in
    [0, 180)); None unless it is a real ellipse. Centred and scaled first (conditioning); the conic is
    normalised to ``A x^2 + B xy + C y^2 + D x + E y = 1``, which holds for any conic not through the points'
    centroid (an ellipse's centroid is inside it)."""
    p = np.asarray(points_px, float).reshape(-1, 2)
    if p.shape[0] < 5 or not np.all(np.isfinite(p)):
        return None
    mean = p.mean(axis=0)
    q = p - mean
    s = math.sqrt(float((q * q).sum()) / p.shape[0])
    if not s > 0.0:
        return None
    x, y = q[:, 0] / s, q[:, 1] / s
    m = np.empty((p.shape[0], 5))
    m[:, 0], m[:, 1], m[:, 2], m[:, 3], m[:, 4] = x * x, x * y, y * y, x, y
    try:
        ca, cb, cc, cd, ce = (float(v) for v in np.linalg.solve(m.T @ m, m.sum(axis=0)))
    except np.linalg.LinAlgError:
        return None
    det = 4.0 * ca * cc - cb * cb
    if not det > 1e-12:
        return None
    x0 = (cb * ce - 2.0 * cc * cd) / det
    y0 = (cb * cd - 2.0 * ca * ce) / det
    f0 = ca * x0 * x0 + cb * x0 * y0 + cc * y0 * y0 + cd * x0 + ce * y0 - 1.0
    # eigenvalues of [[A, B/2], [B/2, C]]: the major axis goes with the smaller one
    mid, half = 0.5 * (ca + cc), math.hypot(0.5 * (ca - cc), 0.5 * cb)
    lam_min, lam_max = mid - half, mid + half
    if not (lam_min > 0.0 and f0 < 0.0):
        return None
    a, b = math.sqrt(-f0 / lam_min) * s, math.sqrt(-f0 / lam_max) * s
    ang = (0.5 * math.degrees(math.atan2(cb, ca - cc)) + 90.0) % 180.0
    return (float(x0 * s + mean[0]), float(y0 * s + mean[1]), a, b, ang)
