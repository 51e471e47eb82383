"""The autopilot's telemetry as pure functions: (vehicle state, link time) in, one MAVLink message out.

No sockets and no schedule here: ``Px4Endpoint`` decides what is due and sends it. Only sensor-derived
state goes out (``VehicleTelemetry`` holds no ground truth); every timestamp is sim time relative to the
link's boot (``LinkTime``). A builder that has nothing to report (no IMU sample, no range sample, no
setpoint) returns None. Field conventions follow /work/shared/reference/mavlink-px4-conventions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from companion.common.frames import (
    DEFAULT_HOME_ALT_M,
    DEFAULT_HOME_LAT_DEG,
    DEFAULT_HOME_LON_DEG,
    ned_to_geodetic,
    quat_to_euler,
    wrap_pi,
)
from companion.common.statustext import statustext_chunks
from sitl.autopilot.commander import FlightMode, LandedState, SystemStatus
from sitl.mavlink.codec import MAVLinkMessage, mavlink
from sitl.mavlink.fields import TM_YAW, TM_YAW_RATE, finite, i16, i32, u16
from sitl.types import (
    AttitudeThrustSetpoint,
    BaroSample,
    EstimatedState,
    GpsSample,
    ImuSample,
    MagSample,
    RangeSample,
    TrajectorySetpoint,
)

M = mavlink

CAPABILITIES = 59647 & ~32  # PX4's set minus MAVLink FTP (we only NAK FTP)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0, official


@dataclass(frozen=True, slots=True)
class VehicleTelemetry:
    """Everything telemetry needs, sensor-derived only (no ground truth)."""

    est: EstimatedState
    imu: ImuSample | None = None
    gps: GpsSample | None = None
    baro: BaroSample | None = None
    mag: MagSample | None = None
    range: RangeSample | None = None
    home_lat_deg: float = DEFAULT_HOME_LAT_DEG
    home_lon_deg: float = DEFAULT_HOME_LON_DEG
    home_alt_m: float = DEFAULT_HOME_ALT_M
    battery_voltage_v: float = 16.2
    battery_remaining_frac: float = 1.0
    attitude_setpoint: AttitudeThrustSetpoint | None = None
    position_target: TrajectorySetpoint | None = None  # None: the commander's current setpoint
    sensors_healthy: bool = True


@dataclass(frozen=True, slots=True)
class LinkTime:
    """Sim time now and the sim time the link booted at (``time_boot_ms`` counts from there)."""

    now_s: float
    boot_time_s: float

    @property
    def boot_ms(self) -> int:
        return max(0, int(round((self.now_s - self.boot_time_s) * 1000.0))) & 0xFFFFFFFF

    @property
    def boot_us(self) -> int:
        return max(0, int(round((self.now_s - self.boot_time_s) * 1e6)))


# -- status ---------------------------------------------------------------------------------------
def heartbeat_message(mode: FlightMode, armed: bool, system_status: SystemStatus) -> MAVLinkMessage:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if mode is FlightMode.MANUAL:
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode is FlightMode.POSCTL:
        base |= (
            M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | M.MAV_MODE_FLAG_STABILIZE_ENABLED
            | M.MAV_MODE_FLAG_GUIDED_ENABLED
        )
    else:
        base |= (
            M.MAV_MODE_FLAG_AUTO_ENABLED
            | M.MAV_MODE_FLAG_GUIDED_ENABLED
            | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        )
    return M.MAVLink_heartbeat_message(
        M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, mode.custom_mode, int(system_status), 3
    )


def _battery_mv(tel: VehicleTelemetry) -> int:
    return u16(tel.battery_voltage_v * 1000.0) if finite(tel.battery_voltage_v) else 65535


def _battery_remaining_pct(tel: VehicleTelemetry) -> int:
    if not finite(tel.battery_remaining_frac):
        return -1
    return max(0, min(100, int(round(tel.battery_remaining_frac * 100.0))))


def sys_status_message(tel: VehicleTelemetry, prearm_ok: bool) -> MAVLinkMessage:
    """``prearm_ok``: the commander would arm now (and the sensors are healthy)."""
    ok = tel.sensors_healthy
    controls = (
        M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
        | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
        | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    )
    present = (
        M.MAV_SYS_STATUS_SENSOR_3D_GYRO
        | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        | M.MAV_SYS_STATUS_SENSOR_3D_MAG
        | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        | M.MAV_SYS_STATUS_SENSOR_GPS
        | M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
        | controls
        | M.MAV_SYS_STATUS_AHRS
        | M.MAV_SYS_STATUS_SENSOR_BATTERY
        | M.MAV_SYS_STATUS_PREARM_CHECK
    )
    health = controls
    if ok:
        health |= M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_AHRS
        if tel.imu is not None:
            health |= M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
        if tel.baro is not None or tel.imu is not None:
            health |= M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
        if tel.gps is not None and tel.gps.fix_type >= 3:
            health |= M.MAV_SYS_STATUS_SENSOR_GPS
        if tel.range is not None:
            health |= M.MAV_SYS_STATUS_SENSOR_LASER_POSITION
    if tel.battery_remaining_frac > 0.1:
        health |= M.MAV_SYS_STATUS_SENSOR_BATTERY
    if ok and prearm_ok:
        health |= M.MAV_SYS_STATUS_PREARM_CHECK
    return M.MAVLink_sys_status_message(
        present, present, health, 0, _battery_mv(tel), -1, _battery_remaining_pct(tel),
        0, 0, 0, 0, 0, 0, 0, 0, 0
    )


def extended_sys_state_message(landed_state: LandedState) -> MAVLinkMessage:
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, int(landed_state))


def battery_status_message(tel: VehicleTelemetry) -> MAVLinkMessage:
    mv = _battery_mv(tel)
    return M.MAVLink_battery_status_message(
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        32767,
        [min(mv, 65534)] + [65535] * 9,
        -1,
        -1,
        -1,
        _battery_remaining_pct(tel),
        0,
        0,
        [0, 0, 0, 0],
        0,
        0,
    )


def autopilot_version_message(sysid: int) -> MAVLinkMessage:
    uid = 0x5349544C00000000 | sysid
    return M.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, list(b"5173c1a0"), [0] * 8, [0] * 8, 0, 0, uid, [0] * 18
    )


def statustext_messages(severity: int, text: str, text_id: int) -> tuple[list[MAVLinkMessage], int]:
    """``text`` as STATUSTEXT messages, and the last multi-chunk text id used (``statustext_chunks``: a
    text longer than one chunk goes out as chunks 0, 1, ... under the next id; a short one has id 0)."""
    chunks, text_id = statustext_chunks(text, text_id)
    return [M.MAVLink_statustext_message(severity, data, tid, seq) for data, tid, seq in chunks], text_id


# -- attitude and position -----------------------------------------------------------------------
def attitude_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage:
    r, p, y = quat_to_euler(tel.est.attitude_q)
    w = tel.est.angular_velocity_frd_rad_s
    return M.MAVLink_attitude_message(t.boot_ms, r, p, y, w[0], w[1], w[2])


def attitude_quaternion_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage:
    q = tel.est.attitude_q
    w = tel.est.angular_velocity_frd_rad_s
    return M.MAVLink_attitude_quaternion_message(
        t.boot_ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
    )


def local_position_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage:
    p, v = tel.est.position_ned_m, tel.est.velocity_ned_m_s
    return M.MAVLink_local_position_ned_message(t.boot_ms, p[0], p[1], p[2], v[0], v[1], v[2])


def global_position_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage:
    p, v = tel.est.position_ned_m, tel.est.velocity_ned_m_s
    lat, lon, alt = ned_to_geodetic(p, tel.home_lat_deg, tel.home_lon_deg, tel.home_alt_m)
    yaw = quat_to_euler(tel.est.attitude_q)[2]
    hdg = int(round(math.degrees(wrap_pi(yaw)) * 100.0)) % 36000
    return M.MAVLink_global_position_int_message(
        t.boot_ms,
        i32(lat * 1e7),
        i32(lon * 1e7),
        i32(alt * 1000.0),
        i32(-p[2] * 1000.0),
        i16(v[0] * 100.0),
        i16(v[1] * 100.0),
        i16(v[2] * 100.0),
        hdg,
    )


def home_position_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage:
    return M.MAVLink_home_position_message(
        i32(tel.home_lat_deg * 1e7),
        i32(tel.home_lon_deg * 1e7),
        i32(tel.home_alt_m * 1000.0),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        t.boot_us,
    )


def vfr_hud_message(tel: VehicleTelemetry) -> MAVLinkMessage:
    p, v = tel.est.position_ned_m, tel.est.velocity_ned_m_s
    yaw = quat_to_euler(tel.est.attitude_q)[2]
    gs = math.hypot(v[0], v[1])
    return M.MAVLink_vfr_hud_message(
        gs, gs, int(round(math.degrees(yaw))) % 360, 0, tel.home_alt_m - p[2], -v[2]
    )


def position_target_message(tel: VehicleTelemetry, commander_setpoint: TrajectorySetpoint | None,
                            t: LinkTime) -> MAVLinkMessage | None:
    """The setpoint being flown (``tel.position_target``, else the commander's); non-finite components
    are flagged as ignored in the type mask and sent as 0."""
    sp = tel.position_target if tel.position_target is not None else commander_setpoint
    if sp is None:
        return None
    vals = list(sp.position_ned_m) + list(sp.velocity_ned_m_s) + list(sp.acceleration_ned_m_s2)
    mask = TM_YAW_RATE
    out = []
    for i, v in enumerate(vals):
        if finite(v):
            out.append(float(v))
        else:
            mask |= 1 << i
            out.append(0.0)
    yaw = 0.0
    if finite(sp.yaw_rad):
        yaw = float(sp.yaw_rad)
    else:
        mask |= TM_YAW
    return M.MAVLink_position_target_local_ned_message(
        t.boot_ms, M.MAV_FRAME_LOCAL_NED, mask, *out, yaw, 0.0
    )


def timesync_request_message(t: LinkTime) -> MAVLinkMessage:
    return M.MAVLink_timesync_message(0, t.boot_us * 1000)


# -- sensors ------------------------------------------------------------------------------------------
def gps_raw_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage:
    g = tel.gps
    if g is None:
        return M.MAVLink_gps_raw_int_message(t.boot_us, 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
    lat, lon, alt = ned_to_geodetic(g.position_ned_m, tel.home_lat_deg, tel.home_lon_deg, tel.home_alt_m)
    vn, ve = g.velocity_ned_m_s[0], g.velocity_ned_m_s[1]
    cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    return M.MAVLink_gps_raw_int_message(
        max(0, int(round((g.time_s - t.boot_time_s) * 1e6))),
        int(g.fix_type),
        i32(lat * 1e7),
        i32(lon * 1e7),
        i32(alt * 1000.0),
        u16(g.eph_m * 100.0),
        u16(g.epv_m * 100.0),
        u16(math.hypot(vn, ve) * 100.0),
        cog,
        max(0, min(255, int(g.satellites))),
        i32(alt * 1000.0),
        u16(g.eph_m * 1000.0),
        u16(g.epv_m * 1000.0),
        0,
        0,
        0,
    )


def highres_imu_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage | None:
    imu = tel.imu
    if imu is None:
        return None
    a, w = imu.specific_force_frd_m_s2, imu.angular_velocity_frd_rad_s
    fields = 0x3F
    mag = (0.0, 0.0, 0.0)
    if tel.mag is not None:
        mag = tel.mag.field_frd_gauss
        fields |= 0x1C0
    pres, palt, temp = 0.0, 0.0, 0.0
    if tel.baro is not None:
        pres, palt, temp = (
            tel.baro.pressure_hpa,
            tel.baro.altitude_m + tel.home_alt_m,
            tel.baro.temperature_c,
        )
        fields |= (1 << 9) | (1 << 11) | (1 << 12)
    return M.MAVLink_highres_imu_message(
        t.boot_us,
        a[0],
        a[1],
        a[2],
        w[0],
        w[1],
        w[2],
        mag[0],
        mag[1],
        mag[2],
        pres,
        0.0,
        palt,
        temp,
        fields,
        0,
    )


def distance_sensor_message(tel: VehicleTelemetry, t: LinkTime) -> MAVLinkMessage | None:
    r = tel.range
    if r is None:
        return None
    cur = r.distance_m if finite(r.distance_m) else r.max_distance_m + 0.01
    # stamped with the sample's time, as PX4 stamps it (distance_sensor.timestamp), not the send time
    now_ms = t.boot_ms
    sample_ms = int(round((r.time_s - t.boot_time_s) * 1000.0)) if finite(r.time_s) else -1
    return M.MAVLink_distance_sensor_message(
        sample_ms if 0 <= sample_ms <= now_ms else now_ms,
        u16(r.min_distance_m * 100.0),
        u16(r.max_distance_m * 100.0),
        u16(cur * 100.0),
        M.MAV_DISTANCE_SENSOR_RADAR,
        0,
        M.MAV_SENSOR_ROTATION_PITCH_270,
        255,
        0.0,
        0.0,
        [0.0, 0.0, 0.0, 0.0],
        0,
    )


__all__ = [
    "CAPABILITIES",
    "FLIGHT_SW_VERSION",
    "LinkTime",
    "VehicleTelemetry",
    "attitude_message",
    "attitude_quaternion_message",
    "autopilot_version_message",
    "battery_status_message",
    "distance_sensor_message",
    "extended_sys_state_message",
    "global_position_message",
    "gps_raw_message",
    "heartbeat_message",
    "highres_imu_message",
    "home_position_message",
    "local_position_message",
    "position_target_message",
    "statustext_messages",
    "sys_status_message",
    "timesync_request_message",
    "vfr_hud_message",
]
