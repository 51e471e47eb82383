"""Thin MAVLink (v2, common dialect) helpers for the gimbal and LANDING_TARGET.

* ``gimbal_manager_set_pitchyaw``: GIMBAL_MANAGER_SET_PITCHYAW (287) to the gimbal manager (PX4 on the
  autopilot, sys 1 comp 1, with MNT_MODE_IN=4), addressing gimbal device 154 (MAV_COMP_ID_GIMBAL) by
  default, flags YAW_IN_EARTH_FRAME (plus optional locks); angles rad, rates rad/s, NaN = ignore,
  positive = up / right (pitch negative = down, yaw from north).
* ``parse_gimbal_device_attitude_status``: GIMBAL_DEVICE_ATTITUDE_STATUS (285) -> ``GimbalStatus``
  with the earth-frame pitch/yaw the vision geometry needs.
* ``landing_target``: LANDING_TARGET (149) as PX4 uses it: frame MAV_FRAME_LOCAL_NED, position_valid=1,
  x, y, z = the target's absolute local NED position (origin at home), type VISION_FIDUCIAL; angle_x/y,
  distance and size filled too for ArduPilot-style consumers (``landing_target_angles``).

Builders return pymavlink message objects; the link sends them with ``MAVLink.send`` (which sets the
sequence and source ids).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.common.frames import Quat, Vec3, quat_rotate_inverse, quat_to_euler, wrap_pi  # noqa: E402

MAV_COMP_ID_GIMBAL = 154
FLAG_ROLL_LOCK = mavlink.GIMBAL_MANAGER_FLAGS_ROLL_LOCK          # 4
FLAG_PITCH_LOCK = mavlink.GIMBAL_MANAGER_FLAGS_PITCH_LOCK        # 8
FLAG_YAW_LOCK = mavlink.GIMBAL_MANAGER_FLAGS_YAW_LOCK            # 16
FLAG_YAW_IN_VEHICLE_FRAME = mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_VEHICLE_FRAME   # 32
FLAG_YAW_IN_EARTH_FRAME = mavlink.GIMBAL_MANAGER_FLAGS_YAW_IN_EARTH_FRAME       # 64


class GimbalMessageError(ValueError):
    """A message of the wrong type, or unusable content."""


def gimbal_manager_set_pitchyaw(pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = math.nan,
                                yaw_rate_rad_s: float = math.nan, *, target: tuple[int, int] = (1, 1),
                                gimbal_device_id: int = MAV_COMP_ID_GIMBAL,
                                extra_flags: int = FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | FLAG_YAW_LOCK
                                ) -> mavlink.MAVLink_gimbal_manager_set_pitchyaw_message:
    """GIMBAL_MANAGER_SET_PITCHYAW with yaw in the earth frame (rad; NaN = ignore that axis)."""
    vals = [float(pitch_rad), float(yaw_rad), float(pitch_rate_rad_s), float(yaw_rate_rad_s)]
    if any(math.isinf(v) for v in vals):
        raise GimbalMessageError(f"infinite angle or rate {vals}")
    if math.isfinite(vals[1]):
        vals[1] = wrap_pi(vals[1])
    return mavlink.MAVLink_gimbal_manager_set_pitchyaw_message(
        target[0], target[1], FLAG_YAW_IN_EARTH_FRAME | extra_flags, gimbal_device_id, *vals)


@dataclass(frozen=True, slots=True)
class GimbalStatus:
    """Decoded GIMBAL_DEVICE_ATTITUDE_STATUS.

    time_boot_ms: the gimbal's (autopilot's) boot time of the sample; roll/pitch rad relative to the
    horizon; yaw_earth_rad from north (NaN if reported in the vehicle frame and the vehicle yaw is
    unknown); yaw_vehicle_rad relative to the vehicle heading (NaN if unknown); rates rad/s (NaN if
    unknown) as reported; flags / failure_flags raw; device_id: the gimbal_device_id field, or the
    sender's component id when that is 0.
    """

    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_earth_rad: float
    yaw_vehicle_rad: float
    rates_rad_s: Vec3
    flags: int
    failure_flags: int
    device_id: int


def _yaw_in_earth(flags: int) -> bool:
    if flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME:
        return True
    if flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME:
        return False
    return bool(flags & mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK)   # legacy: the lock flag decides


def parse_gimbal_device_attitude_status(msg: object, vehicle_yaw_rad: float = math.nan) -> GimbalStatus:
    """Decode a GIMBAL_DEVICE_ATTITUDE_STATUS message; ``vehicle_yaw_rad`` (rad) converts a vehicle-frame
    yaw to the earth frame when the message's ``delta_yaw`` is NaN/absent. Raises ``GimbalMessageError``."""
    if getattr(msg, "get_type", lambda: "")() != "GIMBAL_DEVICE_ATTITUDE_STATUS":
        raise GimbalMessageError(f"not a GIMBAL_DEVICE_ATTITUDE_STATUS: {msg!r}")
    q = tuple(float(x) for x in msg.q)  # type: ignore[attr-defined]
    n = math.sqrt(sum(x * x for x in q))
    if len(q) != 4 or not math.isfinite(n) or n < 1e-6:
        raise GimbalMessageError(f"invalid quaternion {q}")
    qn: Quat = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
    roll, pitch, yaw = quat_to_euler(qn)
    flags = int(msg.flags)  # type: ignore[attr-defined]
    delta = float(getattr(msg, "delta_yaw", math.nan))
    if _yaw_in_earth(flags):
        yaw_e = yaw
        ref = delta if math.isfinite(delta) else vehicle_yaw_rad
        yaw_v = wrap_pi(yaw - ref) if math.isfinite(ref) else math.nan
    else:
        yaw_v = yaw
        ref = delta if math.isfinite(delta) else vehicle_yaw_rad
        yaw_e = wrap_pi(yaw + ref) if math.isfinite(ref) else math.nan
    rates = (float(msg.angular_velocity_x), float(msg.angular_velocity_y),  # type: ignore[attr-defined]
             float(msg.angular_velocity_z))  # type: ignore[attr-defined]
    dev = int(getattr(msg, "gimbal_device_id", 0) or 0)
    if dev == 0:
        dev = int(getattr(msg, "get_srcComponent", lambda: 0)())
    return GimbalStatus(int(msg.time_boot_ms), roll, pitch, yaw_e, yaw_v, rates,  # type: ignore[attr-defined]
                        flags, int(msg.failure_flags), dev)  # type: ignore[attr-defined]


def gimbal_device_attitude_status(time_boot_ms: int, roll_rad: float, pitch_rad: float, yaw_rad: float, *,
                                  rates_rad_s: Vec3 = (math.nan, math.nan, math.nan),
                                  yaw_in_earth: bool = True,
                                  delta_yaw_rad: float = math.nan, device_id: int = 0
                                  ) -> mavlink.MAVLink_gimbal_device_attitude_status_message:
    """The message a gimbal device sends (for tests and the SITL): ZYX Euler angles -> quaternion."""
    from companion.common.frames import euler_to_quat
    flags = mavlink.GIMBAL_DEVICE_FLAGS_ROLL_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_PITCH_LOCK
    flags |= (mavlink.GIMBAL_DEVICE_FLAGS_YAW_LOCK | mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME) \
        if yaw_in_earth else mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME
    q = euler_to_quat(roll_rad, pitch_rad, yaw_rad)
    return mavlink.MAVLink_gimbal_device_attitude_status_message(
        0, 0, time_boot_ms & 0xFFFFFFFF, flags, list(q), *rates_rad_s, 0, delta_yaw_rad, math.nan, device_id)


def landing_target_angles(relative_ned_m: Sequence[float],
                          vehicle_attitude_q: Quat) -> tuple[float, float, float]:
    """(angle_x_rad, angle_y_rad, distance_m) of the target as seen from the vehicle, body FRD:
    angle_x = atan2(forward, down), angle_y = atan2(right, down) (ArduPilot's body-frame convention)."""
    f, r, d = quat_rotate_inverse(vehicle_attitude_q, (float(relative_ned_m[0]), float(relative_ned_m[1]),
                                                       float(relative_ned_m[2])))
    return math.atan2(f, d), math.atan2(r, d), math.sqrt(f * f + r * r + d * d)


def landing_target(time_usec: int, target_position_ned_m: Vec3, *, angle_x_rad: float = 0.0,
                   angle_y_rad: float = 0.0, distance_m: float = 0.0, size_x_rad: float = 0.0,
                   size_y_rad: float = 0.0, target_num: int = 0
                   ) -> mavlink.MAVLink_landing_target_message:
    """LANDING_TARGET per PX4: frame LOCAL_NED, absolute local NED x, y, z (m), position_valid=1,
    type VISION_FIDUCIAL. Raises ``GimbalMessageError`` on a non-finite position."""
    if not all(math.isfinite(float(v)) for v in target_position_ned_m):
        raise GimbalMessageError(f"non-finite target position {target_position_ned_m}")
    extras = [angle_x_rad, angle_y_rad, distance_m, size_x_rad, size_y_rad]
    extras = [float(v) if math.isfinite(float(v)) else 0.0 for v in extras]
    x, y, z = (float(v) for v in target_position_ned_m)
    return mavlink.MAVLink_landing_target_message(
        int(time_usec) & 0xFFFFFFFFFFFFFFFF, target_num, mavlink.MAV_FRAME_LOCAL_NED, *extras,
        x, y, z, [1.0, 0.0, 0.0, 0.0], mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL, 1)
