"""Relative position of the landing marker from one detection (pure numeric core).

Chain: pixel -> unit ray in the camera frame (pinhole intrinsics) -> NED through the camera attitude
at the exposure time (the gimbal's earth-frame pitch/yaw, optional residual roll) -> intersection with
the roof plane, using the best range source:

(a) **height** of the vehicle reference point above the roof (the radar's DISTANCE_SENSOR, or the
    vehicle altitude minus the platform's DGPS roof altitude): range along the ray ``h_cam / ray_down``;
    its error grows as ``1 / ray_down``, so it is best when the ray is steep;
(b) **size**: the marker's apparent outer-ring major axis (px) against its true diameter (1.20 m):
    range ``f * D / a``, error proportional to the range, independent of the ray's elevation, so it
    wins when the ray is shallow.

Both are combined by inverse variance (after a consistency check), which automatically prefers (a)
steep and (b) shallow. The fix is the vector from the **vehicle reference point** to the marker centre
in NED, accounting for the camera's offset on the vehicle (body FRD, rotated by the vehicle attitude).

Frames (see ``companion.common.frames``): camera = OpenCV (x right, y down, z optical axis); gimbal = FRD
with x along the optical axis, so camera ``(x, y, z)`` is gimbal FRD ``(z, x, y)``; the gimbal's attitude
is the ZYX Euler (roll, pitch, yaw) of that FRD frame in NED (yaw from north, pitch negative = down).

Pure: time and values in, results out. ``PoseHistory`` / ``GimbalHistory`` are small interpolating
buffers keyed by time (the caller's clock) so a fix uses the poses at the exposure time, not at arrival.

The marker centre's pixel: perspective moves an ellipse's centre away from the image of the circle's
centre (~(a/f)^2: sub-pixel at 10-30 m, 10-30 px below 2 m), so ``circle_centre_px`` computes the exact
image of the centre from the ring's conic and the roof plane's orientation (pole of the vanishing line);
the pipeline uses it whenever the detector hands over the conic.

Lens distortion: ``CameraIntrinsics`` (``companion.common.lens``) maps RAW pixels, undistorting in
``pixel_to_ray_cam`` and distorting in ``project_cam``; ``undistort_detection`` moves a detection (its centre,
its ellipse and its ring conic, as points on their boundaries) into the ideal pixels of
``intrinsics.pinhole``, where the conic geometry above is exact. The detector itself runs on the raw image.

Known approximation: the roof is level.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from companion.common.frames import (
    Quat,
    Vec3,
    euler_to_quat,
    ned_to_enu,
    quat_rotate,
    quat_rotate_inverse,
    wrap_pi,
)

# the camera model lives in the shared package (the SITL's renderer distorts with the same arithmetic)
from companion.common.lens import CameraIntrinsics as CameraIntrinsics
from companion.common.lens import LensError as LensError
from companion.vision.detection import Detection

FloatArray = NDArray[np.float64]

MARKER_OUTER_DIAMETER_M = 1.20
# camera mount on the vehicle, body FRD (m): 0.10 forward, 0.05 below the reference point
DEFAULT_CAMERA_OFFSET_FRD_M: Vec3 = (0.10, 0.0, 0.05)


class GeometryError(ValueError):
    """A fix cannot be computed from these inputs (no range source, ray above the horizon, ...)."""


class PoseUnavailableError(GeometryError):
    """A history was asked for a time it cannot answer (empty, or too far outside its samples)."""


class RangeMethod(Enum):
    """Which range source(s) placed the fix along the ray."""

    HEIGHT = "height"
    SIZE = "size"
    HEIGHT_AND_SIZE = "height+size"


@dataclass(frozen=True, slots=True)
class GimbalAttitude:
    """Camera pointing in the earth frame (rad): yaw from north (positive east), pitch negative = down,
    roll about the optical axis (0 for an ideally stabilised camera)."""

    pitch_rad: float
    yaw_rad: float
    roll_rad: float = 0.0

    @property
    def quaternion(self) -> Quat:
        """Gimbal FRD (x = optical axis) -> NED, (w, x, y, z)."""
        return euler_to_quat(self.roll_rad, self.pitch_rad, self.yaw_rad)


def cam_to_gimbal_frd(v: Sequence[float]) -> Vec3:
    """Camera (x right, y down, z optical) -> gimbal FRD (x optical, y right, z down)."""
    return (float(v[2]), float(v[0]), float(v[1]))


def gimbal_frd_to_cam(v: Sequence[float]) -> Vec3:
    """Gimbal FRD -> camera (OpenCV) frame."""
    return (float(v[1]), float(v[2]), float(v[0]))


def camera_ray_to_ned(ray_cam: Sequence[float], gimbal: GimbalAttitude) -> Vec3:
    """Camera-frame vector -> NED through the gimbal attitude."""
    return quat_rotate(gimbal.quaternion, cam_to_gimbal_frd(ray_cam))


def ned_to_camera(v_ned: Sequence[float], gimbal: GimbalAttitude) -> Vec3:
    """NED vector -> camera frame through the gimbal attitude."""
    return gimbal_frd_to_cam(quat_rotate_inverse(gimbal.quaternion, (float(v_ned[0]), float(v_ned[1]),
                                                                     float(v_ned[2]))))


def pointing_angles(direction_ned: Sequence[float]) -> tuple[float, float]:
    """(pitch_rad, yaw_rad) that point the optical axis along ``direction_ned`` (any length > 0)."""
    n, e, d = (float(c) for c in direction_ned)
    h = math.hypot(n, e)
    if h == 0.0 and d == 0.0:
        raise GeometryError("zero direction")
    return math.atan2(-d, h), math.atan2(e, n)


def circle_centre_px(conic: Sequence[float], plane_normal_cam: Sequence[float],
                     intrinsics: CameraIntrinsics) -> tuple[float, float] | None:
    """Image of the CENTRE of a circle from its image ellipse ``conic`` (cx, cy, semi-major, semi-minor,
    angle_deg; px) and the unit normal of the circle's plane in the camera frame (pure, exact pinhole).

    Projective geometry: a circle's centre is the pole of the line at infinity of its plane w.r.t. the
    circle, so its image is the pole of the plane's vanishing line ``l = K^-T n`` w.r.t. the image conic
    ``C``: ``x = C^-1 l``. The ellipse's own centre is NOT the image of the circle's centre: perspective
    shifts it towards the vanishing line by ~(a/f)^2 -- 30 px for the 1.2 m marker seen from 1.5 m at
    45 deg. None when degenerate (the result must fall inside the ellipse)."""
    cx, cy, a, b, ang = (float(v) for v in conic)
    if not (a > 0.0 and b > 0.0 and all(math.isfinite(v) for v in (cx, cy, ang))):
        return None
    t = math.radians(ang)
    u = np.array([math.cos(t), math.sin(t)])
    w = np.array([-math.sin(t), math.cos(t)])
    m = np.outer(u, u) / (a * a) + np.outer(w, w) / (b * b)
    c = np.array([cx, cy])
    conic_m = np.empty((3, 3))
    conic_m[:2, :2] = m
    conic_m[:2, 2] = conic_m[2, :2] = -m @ c
    conic_m[2, 2] = float(c @ m @ c) - 1.0
    k = np.array([[intrinsics.fx_px, 0.0, intrinsics.cx_px], [0.0, intrinsics.fy_px, intrinsics.cy_px],
                  [0.0, 0.0, 1.0]])
    line = np.linalg.solve(k.T, np.asarray(plane_normal_cam, dtype=float))
    try:
        x = np.linalg.solve(conic_m, line)
    except np.linalg.LinAlgError:
        return None
    if abs(x[2]) < 1e-12:
        return None
    p = (float(x[0] / x[2]), float(x[1] / x[2]))
    d = np.array(p) - c
    if float(d @ m @ d) >= 1.0 or not all(math.isfinite(v) for v in p):
        return None
    return p


def undistort_detection(detection: Detection, intrinsics: CameraIntrinsics) -> Detection:
    """``detection`` (raw pixels) in the ideal pixels of ``intrinsics.pinhole``: the centre undistorted as a
    point, the ellipse and the ring conic refitted through their undistorted boundaries. The same object
    when the camera has no distortion; a degenerate ellipse keeps its axes (only its centre moves)."""
    if not intrinsics.has_distortion:
        return detection
    c = intrinsics.undistort_px(np.asarray([detection.center_px], float))[0]
    centre = (float(c[0]), float(c[1]))
    e = intrinsics.undistort_ellipse((*detection.center_px, *detection.axes_px, detection.angle_deg))
    conic = intrinsics.undistort_ellipse(detection.conic) if detection.conic is not None else None
    axes, angle = ((e[2], e[3]), e[4]) if e is not None else (detection.axes_px, detection.angle_deg)
    return dataclasses.replace(detection, center_px=centre, axes_px=axes, angle_deg=angle, conic=conic)


def height_from_distance_sensor(distance_m: float, roll_rad: float, pitch_rad: float) -> float:
    """Vertical height (m) over a level roof from a body-down range sensor tilted by roll/pitch."""
    return distance_m * math.cos(roll_rad) * math.cos(pitch_rad)


def height_from_local_ned(vehicle_down_m: float, roof_down_m: float) -> float:
    """Height (m) of the vehicle above the roof from both NED down coordinates (DGPS roof altitude)."""
    return roof_down_m - vehicle_down_m


@dataclass(frozen=True, slots=True)
class GeometryConfig:
    """Error model and limits. Units in names.

    marker_outer_diameter_m: true outer-ring diameter (m).
    axes_are_full_lengths: ``axes_px`` holds full axis lengths (cv2.fitEllipse); False = semi-axes.
    pixel_std_px: centre localisation noise (px, 1-sigma).
    gimbal_angle_std_rad: encoder/stabilisation error of the reported pointing (rad, 1-sigma).
    axis_std_px, axis_rel_std: major-axis noise: absolute (px) and relative (fraction of the axis).
    size_stages: detector stages whose ``axes_px`` is the marker's outer ring (the "far" stage
        detects the vehicle, whose size says nothing about the marker).
    min_axis_px: smaller ellipses are not used for ranging (px).
    min_ray_down: the ray's NED down component must exceed this (unit ray) for any fix.
    consistency_sigma: |r_height - r_size| beyond this many combined sigmas -> keep the better one.
    max_range_m: fixes beyond this range are refused (m).
    """

    marker_outer_diameter_m: float = MARKER_OUTER_DIAMETER_M
    axes_are_full_lengths: bool = True
    pixel_std_px: float = 1.0
    gimbal_angle_std_rad: float = 0.002
    axis_std_px: float = 1.5
    axis_rel_std: float = 0.03
    size_stages: tuple[str, ...] = ("near",)
    min_axis_px: float = 6.0
    min_ray_down: float = 0.02
    consistency_sigma: float = 4.0
    max_range_m: float = 300.0


@dataclass(frozen=True, slots=True)
class RelativeFix:
    """Marker centre relative to the vehicle reference point, NED (m), at the exposure time (s).

    std_m: 1-sigma per NED axis (m); covariance_ned_m2: full (3, 3) covariance as nested tuples.
    range_m: camera -> marker distance along the ray (m); ray_ned: unit ray in NED.
    range_consistent: False when height and size disagreed and only the better one was kept.
    """

    measured_at_s: float
    relative_position_ned_m: Vec3
    std_m: Vec3
    method: RangeMethod
    range_m: float
    ray_ned: Vec3
    covariance_ned_m2: tuple[Vec3, Vec3, Vec3]
    range_consistent: bool = True


class DetectionLike(Protocol):
    """What geometry needs from ``companion.vision.detection.Detection``."""

    @property
    def stage(self) -> str: ...

    @property
    def center_px(self) -> tuple[float, float]: ...

    @property
    def axes_px(self) -> tuple[float, float]: ...


def relative_fix(measured_at_s: float, center_px: Sequence[float], major_axis_px: float | None,
                 gimbal: GimbalAttitude, vehicle_attitude_q: Quat, intrinsics: CameraIntrinsics, *,
                 height_above_roof_m: float | None = None, height_std_m: float = 0.05,
                 camera_offset_frd_m: Vec3 = DEFAULT_CAMERA_OFFSET_FRD_M,
                 config: GeometryConfig | None = None) -> RelativeFix:
    """One fix from the pixel centre (u, v), the full major axis (px, None/NaN = unknown), the gimbal
    attitude and the vehicle attitude (body FRD -> NED) at the exposure, and optionally the height of the
    vehicle reference point above the roof (m) with its 1-sigma (m). Raises ``GeometryError``."""
    c = config if config is not None else GeometryConfig()
    u, v = float(center_px[0]), float(center_px[1])
    if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(measured_at_s)):
        raise GeometryError("non-finite pixel or time")
    d = np.asarray(camera_ray_to_ned(intrinsics.pixel_to_ray_cam(u, v), gimbal))
    if not np.all(np.isfinite(d)) or d[2] <= c.min_ray_down:
        raise GeometryError(f"ray does not point at the roof (down component {d[2]:.3f})")
    offset = np.asarray(quat_rotate(vehicle_attitude_q, camera_offset_frd_m))
    f = 0.5 * (intrinsics.fx_px + intrinsics.fy_px)
    sig_ang2 = (c.pixel_std_px / f) ** 2 + c.gimbal_angle_std_rad ** 2

    # (a) height
    r_a = s_a = math.nan
    h_cam = math.nan
    if height_above_roof_m is not None and math.isfinite(height_above_roof_m) and height_std_m > 0:
        h_cam = float(height_above_roof_m) - float(offset[2])
        if h_cam > 0.0:
            r_a = h_cam / d[2]
            s_a = height_std_m / d[2]
    # (b) size
    r_b = s_b = math.nan
    if major_axis_px is not None and math.isfinite(major_axis_px):
        a = float(major_axis_px) if c.axes_are_full_lengths else 2.0 * float(major_axis_px)
        if a >= c.min_axis_px:
            r_b = f * c.marker_outer_diameter_m / a
            s_b = r_b * math.hypot(c.axis_std_px / a, c.axis_rel_std)
    have_a, have_b = math.isfinite(r_a), math.isfinite(r_b)
    consistent = True
    if have_a and have_b and abs(r_a - r_b) > c.consistency_sigma * math.hypot(s_a, s_b):
        consistent = False
        if s_a <= s_b:
            have_b = False
        else:
            have_a = False
    if have_a and have_b:
        w_a = s_b * s_b / (s_a * s_a + s_b * s_b)
        r = w_a * r_a + (1.0 - w_a) * r_b
        s_r = math.sqrt(1.0 / (1.0 / (s_a * s_a) + 1.0 / (s_b * s_b)))
        method = RangeMethod.HEIGHT_AND_SIZE
    elif have_a:
        w_a, r, s_r, method = 1.0, r_a, s_a, RangeMethod.HEIGHT
    elif have_b:
        w_a, r, s_r, method = 0.0, r_b, s_b, RangeMethod.SIZE
    else:
        raise GeometryError("no range source: no height above the roof and no usable marker size")
    if not (0.0 < r <= c.max_range_m):
        raise GeometryError(f"range {r:.1f} m outside (0, {c.max_range_m}] m")

    # covariance: p = r(d) d; angular perturbation delta ⟂ d of variance sig_ang2 per direction
    eye = np.eye(3)
    dd = np.outer(d, d)
    jac = r * eye
    if w_a > 0.0:   # the height part of the range changes with the ray's elevation: dr_a/dd = -h/d_z^2 e_z
        jac = jac - w_a * (h_cam / (d[2] * d[2])) * np.outer(d, eye[2])
    cov = sig_ang2 * jac @ (eye - dd) @ jac.T + s_r * s_r * dd
    cov = 0.5 * (cov + cov.T)
    rel = offset + r * d
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    cov_t = tuple((float(row[0]), float(row[1]), float(row[2])) for row in cov)
    return RelativeFix(float(measured_at_s), _v3(rel), _v3(std), method, float(r), _v3(d),
                       (cov_t[0], cov_t[1], cov_t[2]), consistent)


def fix_from_detection(measured_at_s: float, detection: DetectionLike, gimbal: GimbalAttitude,
                       vehicle_attitude_q: Quat, intrinsics: CameraIntrinsics, *,
                       height_above_roof_m: float | None = None, height_std_m: float = 0.05,
                       camera_offset_frd_m: Vec3 = DEFAULT_CAMERA_OFFSET_FRD_M,
                       config: GeometryConfig | None = None) -> RelativeFix:
    """``relative_fix`` from a detector ``Detection``; its size is used only for ``config.size_stages``."""
    c = config if config is not None else GeometryConfig()
    major = max(float(detection.axes_px[0]), float(detection.axes_px[1])) \
        if detection.stage in c.size_stages else None
    return relative_fix(measured_at_s, detection.center_px, major, gimbal, vehicle_attitude_q, intrinsics,
                        height_above_roof_m=height_above_roof_m, height_std_m=height_std_m,
                        camera_offset_frd_m=camera_offset_frd_m, config=c)


# ---------------------------------------------------------------------------------------------- histories
@dataclass(frozen=True, slots=True)
class VehiclePose:
    """Vehicle reference point position (NED, m) and attitude (body FRD -> NED, w x y z) at ``time_s``."""

    time_s: float
    position_ned_m: Vec3
    attitude_q: Quat


def _slerp(q0: Quat, q1: Quat, s: float) -> Quat:
    # plain floats: called per frame, where numpy's per-call overhead on 4-vectors dominates
    a = tuple(float(x) for x in q0)
    b = tuple(float(x) for x in q1)
    dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]
    if dot < 0.0:
        b, dot = tuple(-x for x in b), -dot
    if dot > 0.9995:
        q = [x + s * (y - x) for x, y in zip(a, b)]
    else:
        th = math.acos(min(1.0, dot))
        k0, k1 = math.sin((1.0 - s) * th) / math.sin(th), math.sin(s * th) / math.sin(th)
        q = [k0 * x + k1 * y for x, y in zip(a, b)]
    n = math.sqrt(sum(x * x for x in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


class _TimedBuffer:
    """Time-sorted samples, bounded length; bracketing lookup with a tolerance beyond the ends."""

    def __init__(self, max_samples: int, max_extrapolation_s: float) -> None:
        if max_samples < 2 or not max_extrapolation_s >= 0.0:
            raise GeometryError("history needs max_samples >= 2 and max_extrapolation_s >= 0")
        self._t: list[float] = []
        self._v: list[object] = []
        self._max = max_samples
        self._tol = max_extrapolation_s

    def __len__(self) -> int:
        return len(self._t)

    @property
    def last_time_s(self) -> float:
        """Time of the newest sample (s); NaN when empty."""
        return self._t[-1] if self._t else math.nan

    def _add(self, t_s: float, value: object) -> None:
        if not math.isfinite(t_s):
            return
        i = bisect.bisect_right(self._t, t_s)
        if i > 0 and self._t[i - 1] == t_s:
            self._v[i - 1] = value
            return
        self._t.insert(i, t_s)
        self._v.insert(i, value)
        if len(self._t) > self._max:
            del self._t[0], self._v[0]

    def _bracket(self, t_s: float) -> tuple[object, object, float]:
        """(v0, v1, s) with the answer = interp(v0, v1, s); s outside [0, 1] only within the tolerance
        (clamped: the nearest sample is held, never extrapolated)."""
        if not self._t or not math.isfinite(t_s):
            raise PoseUnavailableError("empty history" if not self._t else "non-finite time")
        if t_s < self._t[0] - self._tol or t_s > self._t[-1] + self._tol:
            raise PoseUnavailableError(f"t={t_s:.3f} s outside [{self._t[0]:.3f}, {self._t[-1]:.3f}] s "
                                       f"(+-{self._tol} s)")
        if t_s <= self._t[0]:
            return self._v[0], self._v[0], 0.0
        if t_s >= self._t[-1]:
            return self._v[-1], self._v[-1], 0.0
        i = bisect.bisect_right(self._t, t_s)
        t0, t1 = self._t[i - 1], self._t[i]
        return self._v[i - 1], self._v[i], (t_s - t0) / (t1 - t0)


class PoseHistory(_TimedBuffer):
    """Vehicle poses keyed by time (s); ``at(t)`` interpolates (position linear, attitude slerp).

    Times up to ``max_extrapolation_s`` outside the samples hold the nearest one; further ->
    ``PoseUnavailableError``. Out-of-order ``add`` calls are inserted in place.
    """

    def __init__(self, max_samples: int = 512, max_extrapolation_s: float = 0.1) -> None:
        super().__init__(max_samples, max_extrapolation_s)

    def add(self, time_s: float, position_ned_m: Vec3, attitude_q: Quat) -> None:
        if all(math.isfinite(x) for x in (*position_ned_m, *attitude_q)):
            self._add(time_s, VehiclePose(float(time_s), position_ned_m, attitude_q))

    def at(self, time_s: float) -> VehiclePose:
        p0, p1, s = self._bracket(time_s)
        assert isinstance(p0, VehiclePose) and isinstance(p1, VehiclePose)
        pos = tuple(a + s * (b - a) for a, b in zip(p0.position_ned_m, p1.position_ned_m))
        return VehiclePose(float(time_s), (pos[0], pos[1], pos[2]), _slerp(p0.attitude_q, p1.attitude_q, s))


class GimbalHistory(_TimedBuffer):
    """Gimbal attitudes keyed by time (s) (GIMBAL_DEVICE_ATTITUDE_STATUS, ~5 Hz, or the commanded
    angles); ``at(t)`` interpolates pitch/roll linearly and yaw along the shorter arc."""

    def __init__(self, max_samples: int = 256, max_extrapolation_s: float = 0.25) -> None:
        super().__init__(max_samples, max_extrapolation_s)

    def add(self, time_s: float, attitude: GimbalAttitude) -> None:
        if all(math.isfinite(x) for x in (attitude.pitch_rad, attitude.yaw_rad, attitude.roll_rad)):
            self._add(time_s, attitude)

    def at(self, time_s: float) -> GimbalAttitude:
        g0, g1, s = self._bracket(time_s)
        assert isinstance(g0, GimbalAttitude) and isinstance(g1, GimbalAttitude)
        return GimbalAttitude(g0.pitch_rad + s * (g1.pitch_rad - g0.pitch_rad),
                              wrap_pi(g0.yaw_rad + s * wrap_pi(g1.yaw_rad - g0.yaw_rad)),
                              g0.roll_rad + s * (g1.roll_rad - g0.roll_rad))


@dataclass(frozen=True, slots=True)
class PlatformFixEnu:
    """Marker centre in the scenario frame (ENU, m) at ``measured_at_s`` (s), 1-sigma per ENU axis (m)."""

    measured_at_s: float
    position_enu_m: Vec3
    std_enu_m: Vec3
    method: RangeMethod


def platform_position_enu(fix: RelativeFix, vehicle_position_ned_m: Vec3) -> PlatformFixEnu:
    """Absolute marker position (ENU) from a fix and the vehicle position (NED) at the exposure."""
    p = tuple(a + b for a, b in zip(vehicle_position_ned_m, fix.relative_position_ned_m))
    return PlatformFixEnu(fix.measured_at_s, ned_to_enu((p[0], p[1], p[2])),
                          (fix.std_m[1], fix.std_m[0], fix.std_m[2]), fix.method)


def platform_position_enu_from_history(fix: RelativeFix, history: PoseHistory) -> PlatformFixEnu:
    """As ``platform_position_enu`` with the vehicle position interpolated at ``fix.measured_at_s``."""
    return platform_position_enu(fix, history.at(fix.measured_at_s).position_ned_m)


def _v3(a: FloatArray) -> Vec3:
    return (float(a[0]), float(a[1]), float(a[2]))
