"""MAVLink Gimbal Protocol v2 messages of the SITL's gimbal device (thin adapter over sitl.gimbal)."""

from __future__ import annotations

import math

from companion.common.frames import Quat, Vec3, quat_rotate, quat_to_euler
from sitl.gimbal import (
    FLAG_NEUTRAL,
    FLAG_PITCH_LOCK,
    FLAG_RETRACT,
    FLAG_ROLL_LOCK,
    FLAG_YAW_IN_EARTH_FRAME,
    FLAG_YAW_IN_VEHICLE_FRAME,
    FLAG_YAW_LOCK,
    GIMBAL_DEVICE_ID,
    NAN,
    GimbalCommand,
    GimbalError,
    GimbalParams,
    GimbalState,
    _vehicle_yaw,
)


def _mavlink():  # noqa: ANN202 - the pymavlink module
    from pymavlink.dialects.v20 import common

    return common


def attitude_status_message(
    state: GimbalState,
    vehicle_q: Quat,
    vehicle_omega_frd_rad_s: Vec3,
    gimbal_device_id: int = GIMBAL_DEVICE_ID,
    target_system: int = 0,
    target_component: int = 0,
):  # noqa: ANN201
    """GIMBAL_DEVICE_ATTITUDE_STATUS (285) from a state: earth-frame q from the encoders (see module doc)."""
    m = _mavlink()
    flags = FLAG_ROLL_LOCK | FLAG_PITCH_LOCK | FLAG_YAW_IN_EARTH_FRAME
    if not state.yaw_in_vehicle_frame:
        flags |= FLAG_YAW_LOCK
    w_ned = quat_rotate(state.q_pod_measured, state.gyro_pod_rad_s)
    w_v_ned = quat_rotate(vehicle_q, vehicle_omega_frd_rad_s)
    return m.MAVLink_gimbal_device_attitude_status_message(
        target_system,
        target_component,
        int(round(state.time_s * 1000.0)) & 0xFFFFFFFF,
        flags,
        [float(c) for c in state.q_pod_measured],
        float(w_ned[0]),
        float(w_ned[1]),
        float(w_ned[2]),
        int(state.failure_flags),
        float(_vehicle_yaw(vehicle_q)),
        float(w_v_ned[2]),
        gimbal_device_id,
    )


def _cap_flags(m, prefix: str, params: GimbalParams) -> int:  # noqa: ANN001
    names = (
        "HAS_NEUTRAL",
        "HAS_PITCH_AXIS",
        "HAS_PITCH_LOCK",
        "HAS_YAW_AXIS",
        "HAS_YAW_FOLLOW",
        "HAS_YAW_LOCK",
        "SUPPORTS_YAW_IN_EARTH_FRAME",
    )
    flags = 0
    for n in names:
        flags |= getattr(m, f"{prefix}_CAP_FLAGS_{n}")
    if params.yaw_continuous:
        flags |= getattr(m, f"{prefix}_CAP_FLAGS_SUPPORTS_INFINITE_YAW")
    return flags


def _yaw_limits(params: GimbalParams) -> tuple[float, float]:
    if params.yaw_continuous:
        return -math.pi, math.pi
    return -params.yaw_joint_limit_rad, params.yaw_joint_limit_rad


def manager_information_message(
    params: GimbalParams, time_s: float, gimbal_device_id: int = GIMBAL_DEVICE_ID
):  # noqa: ANN201
    """GIMBAL_MANAGER_INFORMATION (280): capabilities and the earth-frame command limits (rad)."""
    m = _mavlink()
    ylo, yhi = _yaw_limits(params)
    return m.MAVLink_gimbal_manager_information_message(
        int(time_s * 1000.0) & 0xFFFFFFFF,
        _cap_flags(m, "GIMBAL_MANAGER", params),
        gimbal_device_id,
        0.0,
        0.0,
        params.pitch_cmd_min_rad,
        params.pitch_cmd_max_rad,
        ylo,
        yhi,
    )


def device_information_message(
    params: GimbalParams, time_s: float, gimbal_device_id: int = GIMBAL_DEVICE_ID, uid: int = 0x5349_544C_4731
):  # noqa: ANN201
    """GIMBAL_DEVICE_INFORMATION (283): vendor/model, capabilities, joint limits (rad)."""
    m = _mavlink()
    ylo, yhi = _yaw_limits(params)
    return m.MAVLink_gimbal_device_information_message(
        int(time_s * 1000.0) & 0xFFFFFFFF,
        b"sitl",
        b"2-axis pod",
        b"landing camera",
        1,
        1,
        uid,
        _cap_flags(m, "GIMBAL_DEVICE", params),
        0,
        0.0,
        0.0,
        params.joint_pitch_min_rad,
        params.joint_pitch_max_rad,
        ylo,
        yhi,
        gimbal_device_id,
    )


def _yaw_vehicle_frame(flags: int) -> bool:
    """YAW_IN_VEHICLE_FRAME -> vehicle; YAW_IN_EARTH_FRAME or (legacy) YAW_LOCK -> earth; else vehicle."""
    if flags & FLAG_YAW_IN_VEHICLE_FRAME:
        return True
    if flags & (FLAG_YAW_IN_EARTH_FRAME | FLAG_YAW_LOCK):
        return False
    return True


def _finite_or_nan(x: float) -> float:
    x = float(x)
    return x if math.isfinite(x) else NAN


def command_from_message(msg) -> GimbalCommand:  # noqa: ANN001
    """GIMBAL_MANAGER_SET_PITCHYAW (287), GIMBAL_DEVICE_SET_ATTITUDE (284) or COMMAND_LONG 1000
    (DO_GIMBAL_MANAGER_PITCHYAW: p1 pitch deg, p2 yaw deg, p3/p4 rates deg/s, p5 flags) -> command.
    Raises GimbalError for other messages."""
    t = msg.get_type()
    if t == "GIMBAL_MANAGER_SET_PITCHYAW":
        flags = int(msg.flags)
        return GimbalCommand(
            _finite_or_nan(msg.pitch),
            _finite_or_nan(msg.yaw),
            _finite_or_nan(msg.pitch_rate),
            _finite_or_nan(msg.yaw_rate),
            _yaw_vehicle_frame(flags),
            bool(flags & (FLAG_NEUTRAL | FLAG_RETRACT)),
        )
    if t == "COMMAND_LONG" and int(msg.command) == 1000:

        def deg(x: float) -> float:
            v = _finite_or_nan(x)
            return math.radians(v) if not math.isnan(v) else NAN

        flags = int(msg.param5) if math.isfinite(msg.param5) else 0
        return GimbalCommand(
            deg(msg.param1),
            deg(msg.param2),
            deg(msg.param3),
            deg(msg.param4),
            _yaw_vehicle_frame(flags),
            bool(flags & (FLAG_NEUTRAL | FLAG_RETRACT)),
        )
    if t == "GIMBAL_DEVICE_SET_ATTITUDE":
        flags = int(msg.flags)
        q = [float(c) for c in msg.q]
        vehicle_frame = _yaw_vehicle_frame(flags)
        wy, wz = _finite_or_nan(msg.angular_velocity_y), _finite_or_nan(msg.angular_velocity_z)
        if all(math.isfinite(c) for c in q):
            n = math.sqrt(sum(c * c for c in q))
            if n < 1e-6:
                raise GimbalError("GIMBAL_DEVICE_SET_ATTITUDE: zero quaternion")
            _, pitch, yaw = quat_to_euler(tuple(c / n for c in q))  # type: ignore[arg-type]
            return GimbalCommand(
                pitch, yaw, NAN, NAN, vehicle_frame, bool(flags & (FLAG_NEUTRAL | FLAG_RETRACT))
            )
        # rates only: y = pitch rate, z = yaw rate (rad/s)
        return GimbalCommand(NAN, NAN, wy, wz, vehicle_frame, bool(flags & (FLAG_NEUTRAL | FLAG_RETRACT)))
    raise GimbalError(f"not a gimbal command: {t}")


__all__ = ["attitude_status_message", "command_from_message", "device_information_message",
           "manager_information_message"]
