"""Simulated 2-axis (yaw-pitch) stabilised gimbal device, plus the MAVLink gimbal-v2 flag constants.

Dynamics (``GimbalDevice``, pure apart from its own state and seeded noise)
--------------------------------------------------------------------------
Commands are earth-frame pointing: pitch (rad, negative = down) and yaw (rad from north; or relative
to the vehicle heading with ``yaw_in_vehicle_frame``), as angles or rates (NaN = ignore, like
GIMBAL_MANAGER_SET_PITCHYAW). Per axis: a finite angle sets the target; otherwise a finite rate
integrates the target; otherwise the target is held. Every ``step``:

1. target: the command, pitch clamped to [pitch_cmd_min, pitch_cmd_max] (default -90..+30 deg);
2. reference = first-order lag of the target (``time_constant_s``, 30 ms) whose slew is limited to
   ``max_slew_rate_rad_s`` (180 deg/s) per axis, yaw difference wrapped;
3. inverse kinematics (``sitl.camera.model.gimbal_joint_angles``; of its two solutions the one nearest
   the current joints, preferring one inside the joint limits) gives the joint angles that hold the
   reference with the current vehicle attitude (this is the earth-frame stabilisation: vehicle
   rotations are cancelled by the joints);
4. the joints move towards them at most ``max_joint_rate_rad_s`` (360 deg/s), inside the joint limits
   (pitch joint -120..+45 deg by default: beyond -90 so that nadir can be held while the vehicle is
   pitched nose-up; yaw joint continuous (slip ring) or within +-``yaw_joint_limit_rad``);
5. the true pointing follows from the joints by forward kinematics; the image roll about the optical
   axis is the 2-axis leftover (see ``sitl.camera.model``).

Measured values: encoder joint angles with gaussian noise ``encoder_noise_rad`` and the pod gyro (pod
FRD axes) with ``gyro_noise_rad_s``; seeded.

MAVLink (the messages are built in ``sitl.mavlink.gimbal_messages``, the only part that touches pymavlink)
-------------------------------------------------------------------------------------------------------
GIMBAL_DEVICE_ATTITUDE_STATUS: ``q`` = pod FRD -> NED (earth frame, yaw absolute; flag
YAW_IN_EARTH_FRAME, plus ROLL_LOCK | PITCH_LOCK and YAW_LOCK when yaw is held in the earth frame),
built from the ENCODERS and the vehicle attitude; angular velocity = gyro rates rotated into NED (same
frame as q); ``delta_yaw`` = vehicle yaw, ``delta_yaw_velocity`` = vehicle yaw rate.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from companion.common.frames import Quat, Vec3, quat_rotate, quat_rotate_inverse, quat_to_euler, wrap_pi
from sitl.camera.model import (
    DEFAULT_MOUNT,
    POD_FROM_CV,
    CameraPose,
    GimbalMount,
    camera_pose_from_joints,
    gimbal_joint_angles,
    pod_earth_angles,
    pod_quaternion,
    pointing_vector_ned,
    quat_to_matrix,
)

NAN = math.nan


class GimbalError(ValueError):
    """Invalid gimbal parameters, command or MAVLink message."""


@dataclass(frozen=True, slots=True)
class GimbalParams:
    """Gimbal device parameters (angles in rad, rates in rad/s, times in s)."""

    pitch_cmd_min_rad: float = math.radians(-90.0)
    pitch_cmd_max_rad: float = math.radians(30.0)
    joint_pitch_min_rad: float = math.radians(-120.0)
    joint_pitch_max_rad: float = math.radians(45.0)
    yaw_continuous: bool = True
    yaw_joint_limit_rad: float = math.pi
    max_slew_rate_rad_s: float = math.radians(180.0)
    max_joint_rate_rad_s: float = math.radians(360.0)
    time_constant_s: float = 0.030
    encoder_noise_rad: float = math.radians(0.05)
    gyro_noise_rad_s: float = math.radians(0.2)
    mount: GimbalMount = DEFAULT_MOUNT

    def __post_init__(self) -> None:
        if not self.pitch_cmd_min_rad < self.pitch_cmd_max_rad:
            raise GimbalError("pitch_cmd_min_rad must be < pitch_cmd_max_rad")
        if not self.joint_pitch_min_rad < self.joint_pitch_max_rad:
            raise GimbalError("joint_pitch_min_rad must be < joint_pitch_max_rad")
        if self.max_slew_rate_rad_s <= 0 or self.max_joint_rate_rad_s <= 0 or self.time_constant_s < 0:
            raise GimbalError("rates must be > 0 and the time constant >= 0")


@dataclass(frozen=True, slots=True)
class GimbalCommand:
    """Earth-frame pointing command; NaN = ignore that field (angle wins over rate per axis).

    ``pitch_rad``: negative = down; ``yaw_rad``: from north (or from the vehicle heading when
    ``yaw_in_vehicle_frame``), positive = right; rates in rad/s. ``neutral``: pitch 0, yaw along the
    vehicle heading (overrides the rest).
    """

    pitch_rad: float = NAN
    yaw_rad: float = NAN
    pitch_rate_rad_s: float = NAN
    yaw_rate_rad_s: float = NAN
    yaw_in_vehicle_frame: bool = False
    neutral: bool = False


@dataclass(frozen=True, slots=True)
class GimbalState:
    """Output of one ``GimbalDevice.step``.

    True values: earth-frame pointing of the optical axis (``pitch_earth_rad``, negative = down;
    ``yaw_earth_rad`` from north), the leftover image roll ``roll_earth_rad``, the pod attitude
    ``q_pod_to_ned`` (pod FRD: x optical axis, y image right, z image down), the joints and their
    rates, the pod angular velocity (pod FRD axes) and the earth pitch/yaw rates. Measured values:
    ``encoder_*`` and ``gyro_pod_rad_s``; ``q_pod_measured`` is built from the encoders. Status:
    ``setpoint_*`` (the lagged reference being tracked), ``at_pitch_limit`` / ``at_yaw_limit`` (a
    joint sits on its limit), ``joint_rate_limited``, ``pointing_error_rad`` (angle between the
    reference and the achieved optical axis).
    """

    time_s: float
    pitch_earth_rad: float
    yaw_earth_rad: float
    roll_earth_rad: float
    q_pod_to_ned: Quat
    joint_yaw_rad: float
    joint_pitch_rad: float
    joint_yaw_rate_rad_s: float
    joint_pitch_rate_rad_s: float
    angular_velocity_pod_rad_s: Vec3
    pitch_rate_earth_rad_s: float
    yaw_rate_earth_rad_s: float
    encoder_yaw_rad: float
    encoder_pitch_rad: float
    gyro_pod_rad_s: Vec3
    q_pod_measured: Quat
    setpoint_pitch_rad: float
    setpoint_yaw_rad: float
    yaw_in_vehicle_frame: bool
    at_pitch_limit: bool
    at_yaw_limit: bool
    joint_rate_limited: bool
    pointing_error_rad: float
    failure_flags: int = 0


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


def _vehicle_yaw(q: Quat) -> float:
    return quat_to_euler(q)[2]


class GimbalDevice:
    """The gimbal device. ``command`` changes the target; ``step`` advances the dynamics by dt."""

    def __init__(
        self,
        params: GimbalParams | None = None,
        seed: int = 0,
        initial_joints_rad: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.params = params if params is not None else GimbalParams()
        self._rng = random.Random(f"{seed}:gimbal")
        self._yaw_j, self._pitch_j = float(initial_joints_rad[0]), float(initial_joints_rad[1])
        self._cmd = GimbalCommand()
        self._target: tuple[float, float] | None = None  # (pitch, yaw) earth or (pitch, yaw_rel)
        self._ref: tuple[float, float] | None = None  # lagged earth-frame (pitch, yaw)
        self._yaw_rel_mode = False
        self._last_earth: tuple[float, float] | None = None
        self._t_last: float | None = None
        self._yaw_frame_switch = False

    @property
    def joints_rad(self) -> tuple[float, float]:
        """Current (yaw_joint, pitch_joint), rad."""
        return self._yaw_j, self._pitch_j

    def command(self, cmd: GimbalCommand) -> None:
        """Accept a new command (takes effect at the next step)."""
        for name in ("pitch_rad", "yaw_rad", "pitch_rate_rad_s", "yaw_rate_rad_s"):
            if math.isinf(getattr(cmd, name)):
                raise GimbalError(f"{name} must be finite or NaN")
        if cmd.yaw_in_vehicle_frame != self._yaw_rel_mode and self._target is not None:
            # re-express the held yaw target in the new frame at the next step
            self._yaw_frame_switch = True
        self._cmd = cmd

    def _update_target(self, dt_s: float, vehicle_yaw: float) -> tuple[float, float]:
        p = self.params
        cmd = self._cmd
        assert self._target is not None
        tp, ty = self._target
        if self._yaw_frame_switch:
            ty = wrap_pi(ty - vehicle_yaw) if cmd.yaw_in_vehicle_frame else wrap_pi(ty + vehicle_yaw)
            self._yaw_frame_switch = False
        self._yaw_rel_mode = cmd.yaw_in_vehicle_frame
        if cmd.neutral:
            tp, ty = 0.0, 0.0 if self._yaw_rel_mode else vehicle_yaw
        else:
            if not math.isnan(cmd.pitch_rad):
                tp = cmd.pitch_rad
            elif not math.isnan(cmd.pitch_rate_rad_s):
                tp = tp + cmd.pitch_rate_rad_s * dt_s
            if not math.isnan(cmd.yaw_rad):
                ty = cmd.yaw_rad
            elif not math.isnan(cmd.yaw_rate_rad_s):
                ty = ty + cmd.yaw_rate_rad_s * dt_s
        tp = _clamp(tp, p.pitch_cmd_min_rad, p.pitch_cmd_max_rad)
        ty = wrap_pi(ty)
        self._target = (tp, ty)
        return tp, (wrap_pi(ty + vehicle_yaw) if self._yaw_rel_mode else ty)

    def _choose_joints(self, vehicle_q: Quat, pitch: float, yaw: float) -> tuple[float, float]:
        """Of the two IK solutions, the one nearest the current joints among those inside the joint
        limits (or the nearest, clamped, if neither is)."""
        p = self.params
        a, b = gimbal_joint_angles(vehicle_q, pitch, yaw, None)
        fb = quat_rotate_inverse(vehicle_q, pointing_vector_ned(pitch, yaw))
        if math.hypot(fb[0], fb[1]) < 1e-9:  # gimbal lock: the yaw joint only rolls the image
            a = self._yaw_j
        cands = [(a, b), (a + math.pi, (-math.pi - b) if b < 0.0 else (math.pi - b))]
        best: tuple[float, tuple[float, float], bool] | None = None
        for ya, pa in cands:
            if p.yaw_continuous:  # representative nearest the current yaw joint
                ya = self._yaw_j + wrap_pi(ya - self._yaw_j)
            else:
                ya = wrap_pi(ya)
            ok = p.joint_pitch_min_rad <= pa <= p.joint_pitch_max_rad and (
                p.yaw_continuous or abs(ya) <= p.yaw_joint_limit_rad
            )
            d = (ya - self._yaw_j) ** 2 + (pa - self._pitch_j) ** 2
            if best is None or (ok and not best[2]) or (ok == best[2] and d < best[0]):
                best = (d, (ya, pa), ok)
        assert best is not None
        ya, pa = best[1]
        pa = _clamp(pa, p.joint_pitch_min_rad, p.joint_pitch_max_rad)
        if not p.yaw_continuous:
            ya = _clamp(ya, -p.yaw_joint_limit_rad, p.yaw_joint_limit_rad)
        return ya, pa

    def step(self, t_s: float, dt_s: float, vehicle_q: Quat, vehicle_omega_frd_rad_s: Vec3) -> GimbalState:
        """Advance by ``dt_s`` (s) to time ``t_s`` with the vehicle's TRUE attitude (body FRD -> NED)
        and body rates (rad/s); returns the new state (true pointing + measurements)."""
        if dt_s < 0.0 or not math.isfinite(dt_s):
            raise GimbalError(f"dt_s must be finite and >= 0, got {dt_s}")
        p = self.params
        vyaw = _vehicle_yaw(vehicle_q)
        if self._target is None:  # first step: hold the current pointing
            r0, p0, y0 = pod_earth_angles(pod_quaternion(vehicle_q, self._yaw_j, self._pitch_j))
            p0 = _clamp(p0, p.pitch_cmd_min_rad, p.pitch_cmd_max_rad)
            self._target = (p0, wrap_pi(y0 - vyaw) if self._cmd.yaw_in_vehicle_frame else y0)
            self._yaw_rel_mode = self._cmd.yaw_in_vehicle_frame
            self._ref = (p0, y0)
            self._last_earth = (p0, y0)
        tp, ty = self._update_target(dt_s, vyaw)
        assert self._ref is not None
        rp, ry = self._ref
        k = 1.0 - math.exp(-dt_s / p.time_constant_s) if p.time_constant_s > 0 else 1.0
        smax = p.max_slew_rate_rad_s * dt_s
        rp += _clamp((tp - rp) * k, -smax, smax)
        ry = wrap_pi(ry + _clamp(wrap_pi(ty - ry) * k, -smax, smax))
        self._ref = (rp, ry)

        # stabilisation: joints that hold the reference for the current vehicle attitude
        ya, pa = self._choose_joints(vehicle_q, rp, ry)
        jmax = p.max_joint_rate_rad_s * dt_s
        dy, dp = ya - self._yaw_j, pa - self._pitch_j
        limited = abs(dy) > jmax + 1e-12 or abs(dp) > jmax + 1e-12
        dy, dp = _clamp(dy, -jmax, jmax), _clamp(dp, -jmax, jmax)
        self._yaw_j += dy
        self._pitch_j += dp
        if p.yaw_continuous:
            self._yaw_j = wrap_pi(self._yaw_j) if abs(self._yaw_j) > 4.0 * math.pi else self._yaw_j
        ydot, pdot = (dy / dt_s, dp / dt_s) if dt_s > 0 else (0.0, 0.0)

        q_pod = pod_quaternion(vehicle_q, self._yaw_j, self._pitch_j)
        roll_e, pitch_e, yaw_e = pod_earth_angles(q_pod)
        # pod angular velocity: vehicle rate + yaw joint rate about body z + pitch rate about the yoke y
        cy, sy = math.cos(self._yaw_j), math.sin(self._yaw_j)
        w_body = (
            vehicle_omega_frd_rad_s[0] - sy * pdot,
            vehicle_omega_frd_rad_s[1] + cy * pdot,
            vehicle_omega_frd_rad_s[2] + ydot,
        )
        q_rel = pod_quaternion((1.0, 0.0, 0.0, 0.0), self._yaw_j, self._pitch_j)
        w_pod = quat_rotate_inverse(q_rel, w_body)
        assert self._last_earth is not None
        lp, ly = self._last_earth
        prate, yrate = ((pitch_e - lp) / dt_s, wrap_pi(yaw_e - ly) / dt_s) if dt_s > 0 else (0.0, 0.0)
        self._last_earth = (pitch_e, yaw_e)
        fa = quat_rotate(q_pod, (1.0, 0.0, 0.0))
        cpr = math.cos(rp)
        dot = fa[0] * cpr * math.cos(ry) + fa[1] * cpr * math.sin(ry) - fa[2] * math.sin(rp)
        err = math.acos(_clamp(dot, -1.0, 1.0))

        g = self._rng.gauss
        enc_y = self._yaw_j + g(0.0, p.encoder_noise_rad)
        enc_p = self._pitch_j + g(0.0, p.encoder_noise_rad)
        gyro = (
            w_pod[0] + g(0.0, p.gyro_noise_rad_s),
            w_pod[1] + g(0.0, p.gyro_noise_rad_s),
            w_pod[2] + g(0.0, p.gyro_noise_rad_s),
        )
        at_p = self._pitch_j <= p.joint_pitch_min_rad + 1e-9 or self._pitch_j >= p.joint_pitch_max_rad - 1e-9
        at_y = (not p.yaw_continuous) and abs(self._yaw_j) >= p.yaw_joint_limit_rad - 1e-9
        self._t_last = t_s
        return GimbalState(
            time_s=t_s,
            pitch_earth_rad=pitch_e,
            yaw_earth_rad=yaw_e,
            roll_earth_rad=roll_e,
            q_pod_to_ned=q_pod,
            joint_yaw_rad=self._yaw_j,
            joint_pitch_rad=self._pitch_j,
            joint_yaw_rate_rad_s=ydot,
            joint_pitch_rate_rad_s=pdot,
            angular_velocity_pod_rad_s=w_pod,
            pitch_rate_earth_rad_s=prate,
            yaw_rate_earth_rad_s=yrate,
            encoder_yaw_rad=enc_y,
            encoder_pitch_rad=enc_p,
            gyro_pod_rad_s=gyro,
            q_pod_measured=pod_quaternion(vehicle_q, enc_y, enc_p),
            setpoint_pitch_rad=rp,
            setpoint_yaw_rad=ry,
            yaw_in_vehicle_frame=self._yaw_rel_mode,
            at_pitch_limit=at_p,
            at_yaw_limit=at_y,
            joint_rate_limited=limited,
            pointing_error_rad=err,
        )


def camera_pose_for(
    state: GimbalState,
    vehicle_position_ned_m: Vec3,
    vehicle_q: Quat,
    vehicle_velocity_ned_m_s: Vec3 = (0.0, 0.0, 0.0),
    mount: GimbalMount = DEFAULT_MOUNT,
) -> CameraPose:
    """TRUE camera pose (for the renderer) from a gimbal state and the vehicle's true pose.

    Orientation: the pod's earth-frame attitude of the state (``q_pod_to_ned``), held between device
    steps (250 Hz in ``sitl.simulation``) as the stabilisation loop does; composing the state's joints with
    a NEWER vehicle attitude would turn the view by the vehicle's rotation since the step (up to 4 ms of
    it), an error the companion cannot know about. Position: the mount on the vehicle's current pose."""
    pose = camera_pose_from_joints(
        vehicle_position_ned_m,
        vehicle_q,
        state.joint_yaw_rad,
        state.joint_pitch_rad,
        mount,
        state.angular_velocity_pod_rad_s,
        vehicle_velocity_ned_m_s,
    )
    r = quat_to_matrix(state.q_pod_to_ned) @ POD_FROM_CV
    return CameraPose.from_matrix(pose.position_ned_m, r, pose.angular_velocity_cam_rad_s,
                                  pose.velocity_ned_m_s)


# -- MAVLink gimbal v2 (thin adapters) -------------------------------------------------------------

GIMBAL_DEVICE_ID = 1  # first gimbal device of the autopilot (MAVLink: 1..6 = non-MAVLink gimbals)
FLAG_RETRACT, FLAG_NEUTRAL, FLAG_ROLL_LOCK, FLAG_PITCH_LOCK, FLAG_YAW_LOCK = 1, 2, 4, 8, 16
FLAG_YAW_IN_VEHICLE_FRAME, FLAG_YAW_IN_EARTH_FRAME = 32, 64
