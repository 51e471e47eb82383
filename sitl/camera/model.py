"""Pinhole camera model and the 2-axis gimbal kinematics that place the camera in the world.

Frames
------
* world: NED (x north, y east, z down), metres;
* vehicle body: FRD, attitude quaternion ``vehicle_q`` (w, x, y, z) body -> NED;
* pod: FRD frame of the camera head, x = optical axis, y = image right, z = image down;
* camera: OpenCV convention, x right, y down, z along the optical axis (forward). ``R_cam_to_ned``
  = ``R_pod_to_ned @ POD_FROM_CV`` (cv x = pod y, cv y = pod z, cv z = pod x).

Pixels: (u, v) = (column, row), pixel centres at integer coordinates, so the principal point of a
W x H image is ((W - 1) / 2, (H - 1) / 2) and fx = fy = ((W / 2) / tan(hfov / 2)) unless the camera is
``CameraIntrinsics.calibrated``; with a lens distortion, ``project`` and ``pixel_ray`` map raw (distorted)
pixels, as the rendered image shows them (``companion.common.lens``: OpenCV's model).

Gimbal kinematics (a yaw-pitch pod, the paper's "two-axis stabilised gimbal")
--------------------------------------------------------------------------
The outer (yaw) joint turns about the vehicle's body z axis, the inner (pitch) joint about the
yoke's y axis: ``R_pod_to_body = Rz(yaw_joint) @ Ry(pitch_joint)`` (aerospace signs: pitch > 0 =
optical axis up). Two joints can point the optical axis anywhere, but not control the image roll:
given an earth-frame pointing (pitch_earth, yaw_earth) -- optical axis f = (cos p cos y, cos p sin y,
-sin p) in NED, pitch negative = down -- the joints follow from f expressed in the body frame, and
the camera's roll about its optical axis is whatever results (zero when the vehicle is level; of the
order of the vehicle's roll/pitch otherwise). The earth-frame (ZYX) Euler angles of the pod frame are
then (roll_leftover, pitch_earth, yaw_earth): ZYX pitch/yaw of a frame are exactly the elevation and
azimuth of its x axis.

The inverse kinematics has two solutions, (a, b) and (a + pi, -pi - b); near nadir they swap
through the gimbal-lock singularity (the yaw joint is then undefined and only rolls the image). Pass
the current joints to pick the solution closest to them.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from companion.common import lens
from companion.common.frames import Quat, Vec3, euler_to_quat, quat_rotate, quat_rotate_inverse, quat_to_euler

if TYPE_CHECKING:
    from sitl.scenario import CameraSpec

# columns: the OpenCV camera axes expressed in the pod FRD frame
POD_FROM_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
MIN_DEPTH_M = 1e-3  # points closer than this in front of the camera do not project


class CameraModelError(ValueError):
    """Invalid intrinsics, pose or projection input."""


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """The simulated camera: an ideal pinhole by default (square pixels, centred principal point, no
    distortion), or a calibrated one with lens distortion (``calibrated``).

    ``hfov_deg``: horizontal field of view (deg); ``fps``: frame rate (Hz); ``exposure_s``: shutter
    time (s), used for motion blur and the exposure mid-time. ``focal_px`` (fx, fy) and
    ``principal_point_px`` (cx, cy), px: None = from ``hfov_deg`` (square pixels) and the image centre;
    ``hfov_deg`` must then agree with fx. ``distortion``: OpenCV order (k1, k2, p1, p2[, k3[, k4, k5,
    k6]]), ``()`` = none; the renderer draws it (``sitl.camera.render.lens``), ``lens`` is the model.
    """

    width_px: int = 640
    height_px: int = 480
    hfov_deg: float = 60.0
    fps: float = 30.0
    exposure_s: float = 0.008
    focal_px: tuple[float, float] | None = None
    principal_point_px: tuple[float, float] | None = None
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8:
            raise CameraModelError(f"image too small: {self.width_px}x{self.height_px}")
        if not 1.0 <= self.hfov_deg <= 170.0:
            raise CameraModelError(f"hfov_deg must be in [1, 170], got {self.hfov_deg}")
        if self.fps <= 0.0 or not 0.0 <= self.exposure_s <= 1.0 / self.fps:
            raise CameraModelError(
                f"need fps > 0 and 0 <= exposure_s <= 1/fps, got {self.fps}, {self.exposure_s}"
            )
        if self.focal_px is not None:
            hfov = math.degrees(2.0 * math.atan(0.5 * self.width_px / self.focal_px[0])) \
                if self.focal_px[0] > 0 else math.nan
            if not abs(hfov - self.hfov_deg) <= 1e-6:
                raise CameraModelError(f"hfov_deg {self.hfov_deg} contradicts focal_px {self.focal_px} "
                                       f"({hfov:.6f} deg): use CameraIntrinsics.calibrated")
        if self.focal_px is not None or self.principal_point_px is not None or self.distortion:
            try:
                lens_model(self)
            except lens.LensError as e:
                raise CameraModelError(str(e)) from None

    @classmethod
    def calibrated(cls, width_px: int, height_px: int, fx_px: float, fy_px: float, cx_px: float,
                   cy_px: float, distortion: tuple[float, ...] = (), fps: float = 30.0,
                   exposure_s: float = 0.008) -> CameraIntrinsics:
        """A camera from its calibration (``hfov_deg`` follows from fx)."""
        if not fx_px > 0:
            raise CameraModelError(f"fx_px must be > 0, got {fx_px}")
        hfov = math.degrees(2.0 * math.atan(0.5 * width_px / fx_px))
        return cls(width_px, height_px, hfov, fps, exposure_s, (float(fx_px), float(fy_px)),
                   (float(cx_px), float(cy_px)), tuple(float(c) for c in distortion))

    @classmethod
    def from_spec(cls, spec: CameraSpec) -> CameraIntrinsics:
        """The camera of a scenario's ``[camera]`` table (``sitl.scenario.CameraSpec``)."""
        if not (spec.focal_px or spec.principal_point_px or spec.distortion):
            return cls(spec.width_px, spec.height_px, spec.hfov_deg)
        lm = spec.lens()
        return cls.calibrated(lm.width_px, lm.height_px, lm.fx_px, lm.fy_px, lm.cx_px, lm.cy_px,
                              lm.distortion)

    @property
    def fx_px(self) -> float:
        if self.focal_px is not None:
            return self.focal_px[0]
        return 0.5 * self.width_px / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def fy_px(self) -> float:
        return self.focal_px[1] if self.focal_px is not None else self.fx_px

    @property
    def cx_px(self) -> float:
        pp = self.principal_point_px
        return pp[0] if pp is not None else (self.width_px - 1) / 2.0

    @property
    def cy_px(self) -> float:
        pp = self.principal_point_px
        return pp[1] if pp is not None else (self.height_px - 1) / 2.0

    @property
    def has_distortion(self) -> bool:
        return any(c != 0.0 for c in self.distortion)

    @property
    def lens(self) -> lens.CameraIntrinsics:
        """The camera model (K, distortion, size) the companion's calibration file describes."""
        return lens_model(self)

    @property
    def vfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan(0.5 * self.height_px / self.fy_px))

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the conventional name
        """3x3 camera matrix (pixels)."""
        return np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])


@functools.lru_cache(maxsize=16)
def lens_model(intr: CameraIntrinsics) -> lens.CameraIntrinsics:
    """``intr.lens``, built (and its inversion checked) once per camera."""
    return lens.CameraIntrinsics(intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px,
                                 intr.cy_px, tuple(float(c) for c in intr.distortion))


@dataclass(frozen=True, slots=True)
class CameraPose:
    """Where the camera is and how it is turned, plus its motion (for motion blur).

    ``rotation_cam_to_ned``: 3x3 rows (row-major) rotating OpenCV camera vectors into NED;
    ``angular_velocity_cam_rad_s``: camera angular rate about its own OpenCV axes (rad/s);
    ``velocity_ned_m_s``: camera velocity (m/s).
    """

    position_ned_m: Vec3
    rotation_cam_to_ned: tuple[Vec3, Vec3, Vec3]
    angular_velocity_cam_rad_s: Vec3 = (0.0, 0.0, 0.0)
    velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0)

    @staticmethod
    def from_matrix(
        position_ned_m: Vec3,
        r_cam_to_ned: np.ndarray,
        angular_velocity_cam_rad_s: Vec3 = (0.0, 0.0, 0.0),
        velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
    ) -> CameraPose:
        r = np.asarray(r_cam_to_ned, float)
        if r.shape != (3, 3):
            raise CameraModelError("rotation_cam_to_ned must be a proper 3x3 rotation matrix")
        m = r.tolist()
        # np.allclose(r r^T, I, atol=1e-6) and det(r) >= 0 in plain floats (twice a frame: on a 3x3
        # matrix numpy's per-call overhead dominates)
        for i in range(3):
            for j in range(i, 3):
                d = m[i][0] * m[j][0] + m[i][1] * m[j][1] + m[i][2] * m[j][2] - (1.0 if i == j else 0.0)
                if not abs(d) <= (1e-6 + 1e-5 if i == j else 1e-6):
                    raise CameraModelError("rotation_cam_to_ned must be a proper 3x3 rotation matrix")
        det = (m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
               - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
               + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]))
        if not det >= 0:
            raise CameraModelError("rotation_cam_to_ned must be a proper 3x3 rotation matrix")
        rows = tuple(tuple(row) for row in m)
        p, w, v = position_ned_m, angular_velocity_cam_rad_s, velocity_ned_m_s
        return CameraPose(
            (float(p[0]), float(p[1]), float(p[2])),
            rows,  # type: ignore[arg-type]
            (float(w[0]), float(w[1]), float(w[2])),
            (float(v[0]), float(v[1]), float(v[2])),
        )

    @staticmethod
    def from_quaternion(position_ned_m: Vec3, q_cam_to_ned: Quat, **kw: Vec3) -> CameraPose:
        """Pose from a quaternion (w, x, y, z) rotating OpenCV camera vectors into NED."""
        return CameraPose.from_matrix(position_ned_m, quat_to_matrix(q_cam_to_ned), **kw)

    @property
    def R(self) -> np.ndarray:  # noqa: N802
        """3x3 rotation camera (OpenCV) -> NED."""
        return np.array(self.rotation_cam_to_ned, float)

    @property
    def optical_axis_ned(self) -> np.ndarray:
        return self.R[:, 2]


def quat_to_matrix(q: Quat) -> np.ndarray:
    """3x3 rotation matrix of quaternion q (w, x, y, z): columns = rotated basis vectors."""
    n = math.sqrt(sum(c * c for c in q))
    if n < 1e-9:
        raise CameraModelError("zero quaternion")
    qn = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
    return np.array([quat_rotate(qn, e) for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))]).T


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b (apply b first, then a)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def matrix_to_quat(r: np.ndarray) -> Quat:
    """Rotation matrix -> unit quaternion (w, x, y, z), w >= 0."""
    m = np.asarray(r, float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = math.sqrt(tr + 1.0) * 2.0
        q = (0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2.0
        q = ((m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2.0
        q = ((m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2.0
        q = ((m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s)
    if q[0] < 0.0:
        q = (-q[0], -q[1], -q[2], -q[3])
    return q


# -- projection ------------------------------------------------------------------------------------


def world_to_camera(pose: CameraPose, points_ned: np.ndarray) -> np.ndarray:
    """(N, 3) NED points (m) -> (N, 3) camera-frame (OpenCV) coordinates (m)."""
    p = np.asarray(points_ned, float).reshape(-1, 3)
    return (p - np.asarray(pose.position_ned_m)) @ pose.R


def project_with_depth(
    intrinsics: CameraIntrinsics, pose: CameraPose, points_ned: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) NED points -> ((N, 2) pixels (u, v), (N,) depth along the optical axis, m).

    Pixels of points with depth < MIN_DEPTH_M (behind or at the camera) are NaN, never mirrored.
    """
    pc = world_to_camera(pose, points_ned)
    z = pc[:, 2]
    uv = np.full((pc.shape[0], 2), np.nan)
    ok = z > MIN_DEPTH_M
    if intrinsics.has_distortion:
        uv[ok] = intrinsics.lens.distort_normalized(pc[ok, :2] / z[ok, None])
        return uv, z
    uv[ok, 0] = intrinsics.fx_px * pc[ok, 0] / z[ok] + intrinsics.cx_px
    uv[ok, 1] = intrinsics.fy_px * pc[ok, 1] / z[ok] + intrinsics.cy_px
    return uv, z


def project(intrinsics: CameraIntrinsics, pose: CameraPose, points_ned: np.ndarray) -> np.ndarray:
    """(N, 3) NED points (m) -> (N, 2) pixels (u, v); NaN for points behind the camera."""
    return project_with_depth(intrinsics, pose, points_ned)[0]


def pixel_ray(
    intrinsics: CameraIntrinsics, pose: CameraPose, u: float | np.ndarray, v: float | np.ndarray
) -> np.ndarray:
    """Unit NED direction(s) of the ray through pixel (u, v): shape (3,) for scalars, (N, 3) for arrays."""
    uu, vv = np.broadcast_arrays(np.asarray(u, float), np.asarray(v, float))
    if intrinsics.has_distortion:
        n = intrinsics.lens.undistort_normalized(np.stack([uu.ravel(), vv.ravel()], axis=-1))
        xn, yn = n[:, 0].reshape(uu.shape), n[:, 1].reshape(uu.shape)
    else:
        xn, yn = (uu - intrinsics.cx_px) / intrinsics.fx_px, (vv - intrinsics.cy_px) / intrinsics.fy_px
    d = np.stack([xn, yn, np.ones_like(uu)], axis=-1)
    d = d @ pose.R.T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return d


# -- gimbal kinematics ----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class GimbalMount:
    """Where the gimbal's rotation centre sits on the vehicle: body FRD offset from the ref. point, m."""

    offset_frd_m: Vec3 = (0.10, 0.0, 0.05)


DEFAULT_MOUNT = GimbalMount()


def pointing_vector_ned(pitch_earth_rad: float, yaw_earth_rad: float) -> Vec3:
    """Unit optical-axis direction (NED) for an earth-frame pitch (negative = down) and yaw (from north)."""
    cp = math.cos(pitch_earth_rad)
    return (cp * math.cos(yaw_earth_rad), cp * math.sin(yaw_earth_rad), -math.sin(pitch_earth_rad))


def gimbal_joint_angles(
    vehicle_q: Quat,
    pitch_earth_rad: float,
    yaw_earth_rad: float,
    current_joints_rad: tuple[float, float] | None = None,
) -> tuple[float, float]:
    """Inverse kinematics: (yaw_joint, pitch_joint) in rad that point the optical axis along the
    earth-frame (pitch, yaw). Without ``current_joints_rad`` the solution with |pitch_joint| <= pi/2
    is returned; with it, whichever of the two solutions is closer (yaw difference wrapped). At the
    singularity (axis along body z) the current yaw joint (or 0) is kept."""
    fb = quat_rotate_inverse(vehicle_q, pointing_vector_ned(pitch_earth_rad, yaw_earth_rad))
    h = math.hypot(fb[0], fb[1])
    if h < 1e-9:
        a = current_joints_rad[0] if current_joints_rad is not None else 0.0
    else:
        a = math.atan2(fb[1], fb[0])
    b = math.atan2(-fb[2], h)
    if current_joints_rad is None:
        return a, b
    a2 = a + math.pi
    b2 = -math.pi - b if b < 0.0 else math.pi - b
    ca, cb = current_joints_rad

    def dist(y: float, p: float) -> float:
        dy = (y - ca + math.pi) % (2.0 * math.pi) - math.pi
        return dy * dy + (p - cb) ** 2

    if dist(a2, b2) < dist(a, b):
        a, b = a2, b2
    # express the yaw joint as the representative closest to the current one (continuous yaw)
    a = ca + ((a - ca + math.pi) % (2.0 * math.pi) - math.pi)
    return a, b


def pod_quaternion(vehicle_q: Quat, yaw_joint_rad: float, pitch_joint_rad: float) -> Quat:
    """Forward kinematics: pod FRD -> NED quaternion = vehicle_q * Rz(yaw_joint) Ry(pitch_joint)."""
    return quat_mul(vehicle_q, euler_to_quat(0.0, pitch_joint_rad, yaw_joint_rad))


def pod_earth_angles(q_pod: Quat) -> Vec3:
    """(roll_leftover, pitch_earth, yaw_earth) of the pod, rad: ZYX Euler angles of the pod frame."""
    return quat_to_euler(q_pod)


def camera_pose_from_joints(
    vehicle_position_ned_m: Vec3,
    vehicle_q: Quat,
    yaw_joint_rad: float,
    pitch_joint_rad: float,
    mount: GimbalMount = DEFAULT_MOUNT,
    angular_velocity_pod_rad_s: Vec3 = (0.0, 0.0, 0.0),
    velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
) -> CameraPose:
    """Camera pose from the vehicle pose and the gimbal joint angles. The camera's optical centre is
    taken at the gimbal's rotation centre (mount offset). ``angular_velocity_pod_rad_s`` (pod FRD
    axes, as a gimbal gyro reads it) is turned into the camera's OpenCV axes for the pose."""
    q_pod = pod_quaternion(vehicle_q, yaw_joint_rad, pitch_joint_rad)
    off = quat_rotate(vehicle_q, mount.offset_frd_m)
    pos = (
        vehicle_position_ned_m[0] + off[0],
        vehicle_position_ned_m[1] + off[1],
        vehicle_position_ned_m[2] + off[2],
    )
    r = quat_to_matrix(q_pod) @ POD_FROM_CV
    w = angular_velocity_pod_rad_s
    return CameraPose.from_matrix(pos, r, (w[1], w[2], w[0]), velocity_ned_m_s)


def camera_pose(
    vehicle_position_ned_m: Vec3,
    vehicle_q: Quat,
    gimbal_pitch_rad: float,
    gimbal_yaw_rad: float,
    mount: GimbalMount = DEFAULT_MOUNT,
    current_joints_rad: tuple[float, float] | None = None,
) -> CameraPose:
    """Camera pose for an ideal (limit-free, lag-free) 2-axis pod pointing at the earth-frame pitch
    (rad, negative = down) and yaw (rad from north); the image roll is the pod's leftover (see module doc).
    For the simulated device with limits and lag use ``sitl.gimbal.GimbalDevice`` and
    ``camera_pose_from_joints``."""
    a, b = gimbal_joint_angles(vehicle_q, gimbal_pitch_rad, gimbal_yaw_rad, current_joints_rad)
    return camera_pose_from_joints(vehicle_position_ned_m, vehicle_q, a, b, mount)


def look_at_rotation(camera_ned_m: Vec3, target_ned_m: Vec3, roll_rad: float = 0.0) -> np.ndarray:
    """R_cam_to_ned of a camera at ``camera_ned_m`` whose optical axis passes through ``target_ned_m``,
    image x axis horizontal (then rolled by ``roll_rad`` about the optical axis). For nadir views the
    image 'up' (-y) points north."""
    z = np.asarray(target_ned_m, float) - np.asarray(camera_ned_m, float)
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise CameraModelError("camera and target coincide")
    z /= n
    down = np.array([0.0, 0.0, 1.0])
    x = np.cross(down, z)  # horizontal, to the right of the view direction
    if np.linalg.norm(x) < 1e-6:  # looking straight down/up: image up = north
        x = np.array([0.0, 1.0, 0.0]) if z[2] > 0 else np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=1)
    if roll_rad:
        c, s = math.cos(roll_rad), math.sin(roll_rad)
        r = r @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return r
