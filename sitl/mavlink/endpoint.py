"""PX4-style MAVLink endpoint of the SITL autopilot (one per link: "onboard" API link or "gcs" link).

``Px4Endpoint.poll(now_s, tel)`` parses every pending datagram (malformed/unknown input is counted and
ignored), dispatches commands to the ``Commander`` and the parameter protocol to the ``ParamStore``, then
sends the telemetry that is due. Every timestamp comes from ``now_s`` (sim time) relative to
``boot_time_s``; the wall clock is never read. Behaviour follows
/work/shared/reference/mavlink-px4-conventions.md.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.common.frames import (
    DEFAULT_HOME_ALT_M,
    DEFAULT_HOME_LAT_DEG,
    DEFAULT_HOME_LON_DEG,
    ned_to_geodetic,
    quat_to_euler,
    wrap_pi,
)
from sitl.autopilot.commander import (
    ArmingChange,
    Commander,
    FlightMode,
    MavResult,
    ModeChange,
)
from sitl.autopilot.params import ParamError, ParamStore, UnknownParamError
from sitl.mavlink.codec import MavCodec, MAVLinkMessage, SigningConfig, mavlink
from sitl.mavlink.transport import Transport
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

log = logging.getLogger(__name__)

CAPABILITIES = 59647 & ~32  # PX4's set minus MAVLink FTP (we only NAK FTP)
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0, official
FORCE_MAGIC = 21196
UNSUPPORTED_REQUESTS = frozenset({300, 395, 397, 435})

MAX_POSITION_M = 10_000.0
MAX_VELOCITY_M_S = 100.0
MAX_ACCELERATION_M_S2 = 100.0

# type_mask bits (set = ignore)
TM_X, TM_Y, TM_Z, TM_VX, TM_VY, TM_VZ, TM_AX, TM_AY, TM_AZ = 1, 2, 4, 8, 16, 32, 64, 128, 256
TM_FORCE_SET, TM_YAW, TM_YAW_RATE = 512, 1024, 2048

M = mavlink
MSG_HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
STREAM_IDS: dict[str, int] = {
    "SYS_STATUS": M.MAVLINK_MSG_ID_SYS_STATUS,
    "EXTENDED_SYS_STATE": M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    "ATTITUDE": M.MAVLINK_MSG_ID_ATTITUDE,
    "ATTITUDE_QUATERNION": M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    "LOCAL_POSITION_NED": M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "GLOBAL_POSITION_INT": M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "HOME_POSITION": M.MAVLINK_MSG_ID_HOME_POSITION,
    "GPS_RAW_INT": M.MAVLINK_MSG_ID_GPS_RAW_INT,
    "HIGHRES_IMU": M.MAVLINK_MSG_ID_HIGHRES_IMU,
    "DISTANCE_SENSOR": M.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    "BATTERY_STATUS": M.MAVLINK_MSG_ID_BATTERY_STATUS,
    "POSITION_TARGET_LOCAL_NED": M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    "TIMESYNC": M.MAVLINK_MSG_ID_TIMESYNC,
    "VFR_HUD": M.MAVLINK_MSG_ID_VFR_HUD,
}

# PX4 default rates in Hz (conventions §2.4); 0 = not streamed by default (but can be requested).
DEFAULT_RATES_HZ: dict[str, dict[str, float]] = {
    "onboard": {
        "TIMESYNC": 10,
        "ATTITUDE": 100,
        "ATTITUDE_QUATERNION": 50,
        "LOCAL_POSITION_NED": 30,
        "GLOBAL_POSITION_INT": 50,
        "SYS_STATUS": 5,
        "EXTENDED_SYS_STATE": 5,
        "HOME_POSITION": 0.5,
        "POSITION_TARGET_LOCAL_NED": 10,
        "GPS_RAW_INT": 5,
        "HIGHRES_IMU": 50,
        "DISTANCE_SENSOR": 10,
        "BATTERY_STATUS": 1,
        "VFR_HUD": 10,
    },
    "gcs": {
        "TIMESYNC": 1,
        "ATTITUDE": 50,
        "ATTITUDE_QUATERNION": 0,
        "LOCAL_POSITION_NED": 50,
        "GLOBAL_POSITION_INT": 50,
        "SYS_STATUS": 1,
        "EXTENDED_SYS_STATE": 1,
        "HOME_POSITION": 0.5,
        "POSITION_TARGET_LOCAL_NED": 50,
        "GPS_RAW_INT": 1,
        "HIGHRES_IMU": 0,
        "DISTANCE_SENSOR": 1,
        "BATTERY_STATUS": 0.5,
        "VFR_HUD": 4,
    },
}
MAX_RATE_HZ = 1000.0
MAX_INTERVAL_US = 1e8          # 100 s between two messages: slower than any use of a stream


class EndpointConfigError(ValueError):
    pass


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


@dataclass(slots=True)
class EndpointStats:
    rx_datagrams: int = 0
    rx_ok: int = 0
    rx_malformed: int = 0
    rx_unknown: int = 0
    rx_unhandled: int = 0
    rx_not_for_us: int = 0
    rx_own_echo: int = 0
    rx_heartbeats: int = 0
    handler_errors: int = 0
    tx_messages: int = 0
    commands: int = 0
    commands_unsupported: int = 0
    setpoints_accepted: int = 0
    setpoints_rejected: int = 0
    setpoints_empty: int = 0
    params_sent: int = 0
    params_rejected: int = 0
    ftp_naks: int = 0
    timesync_replies: int = 0
    pings: int = 0
    # MAVLink signing (only with a key): refused input, never dispatched
    rx_unsigned_rejected: int = 0
    rx_bad_signature: int = 0
    rx_replay_rejected: int = 0
    reject_reasons: dict[str, int] = field(default_factory=dict)


def _name(raw: Any) -> str:
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0]


def _fin(x: float) -> bool:
    return isinstance(x, float | int) and math.isfinite(x)


def _i32(x: float) -> int:
    return max(-(2**31), min(2**31 - 1, int(round(x))))


def _i16(x: float) -> int:
    return max(-32768, min(32767, int(round(x))))


def _u16(x: float) -> int:
    return max(0, min(65535, int(round(x))))


class Px4Endpoint:
    """One MAVLink link of the SITL autopilot. Not thread-safe; drive it from one loop."""

    def __init__(
        self,
        transport: Transport,
        commander: Commander,
        params: ParamStore,
        *,
        sysid: int = 1,
        compid: int = 1,
        link: str = "onboard",
        boot_time_s: float = 0.0,
        signing: SigningConfig | None = None,
    ) -> None:
        """signing: MAVLink 2 signing of this link (PX4 with a key on its SD card); None: off."""
        if link not in DEFAULT_RATES_HZ:
            raise EndpointConfigError(f"link must be one of {sorted(DEFAULT_RATES_HZ)}, got {link!r}")
        self.transport = transport
        self.commander = commander
        self.params = params
        self.sysid, self.compid, self.link = int(sysid), int(compid), link
        self.boot_time_s = float(boot_time_s)
        self.codec = MavCodec(self.sysid, self.compid, signing=signing)
        self.stats = EndpointStats()
        self._signing_warned = False
        self._default_interval_s: dict[int, float | None] = {}
        for name, msg_id in STREAM_IDS.items():
            hz = DEFAULT_RATES_HZ[link].get(name, 0.0)
            self._default_interval_s[msg_id] = 1.0 / hz if hz > 0 else None
        self._interval_s: dict[int, float | None] = dict(self._default_interval_s)
        self._next_due: dict[int, float] = {}
        self._next_heartbeat_s: float | None = None
        self._now_s = 0.0
        self._tel: VehicleTelemetry | None = None
        self._pending_text: list[tuple[int, str]] = []
        self._text_id = 0
        self._builders: dict[int, Callable[[VehicleTelemetry], MAVLinkMessage | None]] = {
            STREAM_IDS["SYS_STATUS"]: self._sys_status,
            STREAM_IDS["EXTENDED_SYS_STATE"]: self._extended_sys_state,
            STREAM_IDS["ATTITUDE"]: self._attitude,
            STREAM_IDS["ATTITUDE_QUATERNION"]: self._attitude_quaternion,
            STREAM_IDS["LOCAL_POSITION_NED"]: self._local_position,
            STREAM_IDS["GLOBAL_POSITION_INT"]: self._global_position,
            STREAM_IDS["HOME_POSITION"]: self._home_position,
            STREAM_IDS["GPS_RAW_INT"]: self._gps_raw,
            STREAM_IDS["HIGHRES_IMU"]: self._highres_imu,
            STREAM_IDS["DISTANCE_SENSOR"]: self._distance_sensor,
            STREAM_IDS["BATTERY_STATUS"]: self._battery_status,
            STREAM_IDS["POSITION_TARGET_LOCAL_NED"]: self._position_target,
            STREAM_IDS["TIMESYNC"]: self._timesync_request,
            STREAM_IDS["VFR_HUD"]: self._vfr_hud,
        }
        self._handlers: dict[str, Callable[[MAVLinkMessage], None]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_COUNT": self._on_mission_count,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "SYSTEM_TIME": lambda m: None,
        }
        # other components behind this link (the gimbal) register here: message type -> handler
        self.extra_handlers: dict[str, Callable[[MAVLinkMessage], None]] = {}
        commander.add_mode_listener(self._on_mode_change)
        commander.add_arming_listener(self._on_arming_change)

    # -- public -------------------------------------------------------------------------------
    def poll(self, now_s: float, tel: VehicleTelemetry) -> None:
        """Parse and dispatch all pending input, then send the telemetry that is due at ``now_s``."""
        if now_s < self._now_s - 1.0:  # time jumped backwards (new run): restart schedules
            self._next_due.clear()
            self._next_heartbeat_s = None
        self._now_s, self._tel = float(now_s), tel
        for datagram in self.transport.recv():
            self.stats.rx_datagrams += 1
            for msg in self.codec.decode(datagram):
                self._dispatch(msg)
        c = self.codec.stats
        self.stats.rx_ok, self.stats.rx_malformed, self.stats.rx_unknown = c.ok, c.malformed, c.unknown
        self.stats.rx_unsigned_rejected, self.stats.rx_bad_signature = c.unsigned_rejected, c.bad_signature
        self.stats.rx_replay_rejected = c.replay_rejected
        if c.signing_rejected and not self._signing_warned:   # once: a flood must not flood the link
            self._signing_warned = True
            self.send_statustext(f"Signing: rejected {c.unsigned_rejected} unsigned, {c.bad_signature} "
                                 f"bad, {c.replay_rejected} replayed", M.MAV_SEVERITY_WARNING)
        self._flush_text()
        self._send_due(now_s, tel)

    def message_interval_s(self, msg_id: int) -> float | None:
        """Current stream interval (None = off)."""
        if msg_id == MSG_HEARTBEAT:
            return 1.0
        return self._interval_s.get(msg_id)

    def set_message_interval(self, msg_id: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 off, 0 default, > 0 interval in µs (at most
        MAX_INTERVAL_US); any other value is refused (a stray -1e30 must not switch a stream off)."""
        if msg_id not in self._interval_s or not _fin(interval_us):
            return False
        if interval_us > MAX_INTERVAL_US or (interval_us < 0 and round(interval_us) != -1):
            return False
        if interval_us < 0:
            self._interval_s[msg_id] = None
        elif interval_us == 0:
            self._interval_s[msg_id] = self._default_interval_s[msg_id]
        else:
            self._interval_s[msg_id] = max(float(interval_us) * 1e-6, 1.0 / MAX_RATE_HZ)
        self._next_due.pop(msg_id, None)
        return True

    def send_statustext(self, text: str, severity: int = M.MAV_SEVERITY_INFO) -> None:
        self._pending_text.append((severity, text))

    def discard_input(self) -> int:
        """Drop everything pending on the transport unread (a link that is down hears nothing)."""
        return len(self.transport.recv())

    def restart_link(self, now_s: float) -> None:
        """Fault injection: this link's MAVLink side comes back as after a reboot: boot clock from
        ``now_s`` (time_boot_ms restarts at 0), sequence numbers from 0, stream rates back to the defaults
        (SET_MESSAGE_INTERVAL requests forgotten), nothing queued. The commander behind it keeps flying."""
        self.discard_input()
        self.boot_time_s = float(now_s)
        self.codec.mav.seq = 0
        self._interval_s = dict(self._default_interval_s)
        self._next_due.clear()
        self._next_heartbeat_s = None
        self._pending_text.clear()

    def close(self) -> None:
        self.transport.close()

    # -- time -------------------------------------------------------------------------------
    def _boot_ms(self) -> int:
        return max(0, int(round((self._now_s - self.boot_time_s) * 1000.0))) & 0xFFFFFFFF

    def _boot_us(self) -> int:
        return max(0, int(round((self._now_s - self.boot_time_s) * 1e6)))

    # -- sending ----------------------------------------------------------------------------
    def _send(self, msg: MAVLinkMessage) -> None:
        self.transport.send(self.codec.encode(msg))
        self.stats.tx_messages += 1

    def _flush_text(self) -> None:
        pending, self._pending_text = self._pending_text, []
        for severity, text in pending:
            data = text.encode("ascii", errors="replace")[:250]
            if len(data) <= 50:
                self._send(M.MAVLink_statustext_message(severity, data, 0, 0))
                continue
            self._text_id = self._text_id % 65535 + 1  # multi-chunk text: same id, chunk_seq 0, 1, ...
            for k in range(0, len(data), 50):
                self._send(M.MAVLink_statustext_message(severity, data[k : k + 50], self._text_id, k // 50))

    def _send_due(self, now_s: float, tel: VehicleTelemetry) -> None:
        if self._next_heartbeat_s is None or now_s >= self._next_heartbeat_s:
            self._send(self._heartbeat())
            nxt = (self._next_heartbeat_s or now_s) + 1.0
            self._next_heartbeat_s = nxt if nxt > now_s else now_s + 1.0
        for msg_id, interval in self._interval_s.items():
            if interval is None:
                continue
            due = self._next_due.get(msg_id)
            if due is not None and now_s < due:
                continue
            self._emit(msg_id, tel)
            nxt = (due if due is not None else now_s) + interval
            self._next_due[msg_id] = nxt if nxt > now_s else now_s + interval

    def _emit(self, msg_id: int, tel: VehicleTelemetry) -> bool:
        builder = self._builders.get(msg_id)
        if builder is None:
            return False
        try:
            msg = builder(tel)
        except Exception:  # noqa: BLE001 - a telemetry bug must not kill the link
            self.stats.handler_errors += 1
            log.exception("building message %d failed", msg_id)
            return False
        if msg is None:
            return False
        self._send(msg)
        return True

    # -- telemetry builders ---------------------------------------------------------------------
    def _heartbeat(self) -> MAVLinkMessage:
        c = self.commander
        mode = c.mode
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if c.armed:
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
            M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, mode.custom_mode, int(c.system_status), 3
        )

    def _sys_status(self, tel: VehicleTelemetry) -> MAVLinkMessage:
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
        if ok and self.commander.can_arm(self._now_s)[0]:
            health |= M.MAV_SYS_STATUS_PREARM_CHECK
        mv = _u16(tel.battery_voltage_v * 1000.0) if _fin(tel.battery_voltage_v) else 65535
        rem = (
            max(0, min(100, int(round(tel.battery_remaining_frac * 100.0))))
            if _fin(tel.battery_remaining_frac)
            else -1
        )
        return M.MAVLink_sys_status_message(
            present, present, health, 0, mv, -1, rem, 0, 0, 0, 0, 0, 0, 0, 0, 0
        )

    def _extended_sys_state(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        return M.MAVLink_extended_sys_state_message(
            M.MAV_VTOL_STATE_UNDEFINED, int(self.commander.landed_state)
        )

    def _attitude(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        r, p, y = quat_to_euler(tel.est.attitude_q)
        w = tel.est.angular_velocity_frd_rad_s
        return M.MAVLink_attitude_message(self._boot_ms(), r, p, y, w[0], w[1], w[2])

    def _attitude_quaternion(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        q = tel.est.attitude_q
        w = tel.est.angular_velocity_frd_rad_s
        return M.MAVLink_attitude_quaternion_message(
            self._boot_ms(), q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0]
        )

    def _local_position(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        p, v = tel.est.position_ned_m, tel.est.velocity_ned_m_s
        return M.MAVLink_local_position_ned_message(self._boot_ms(), p[0], p[1], p[2], v[0], v[1], v[2])

    def _global_position(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        p, v = tel.est.position_ned_m, tel.est.velocity_ned_m_s
        lat, lon, alt = ned_to_geodetic(p, tel.home_lat_deg, tel.home_lon_deg, tel.home_alt_m)
        yaw = quat_to_euler(tel.est.attitude_q)[2]
        hdg = int(round(math.degrees(wrap_pi(yaw)) * 100.0)) % 36000
        return M.MAVLink_global_position_int_message(
            self._boot_ms(),
            _i32(lat * 1e7),
            _i32(lon * 1e7),
            _i32(alt * 1000.0),
            _i32(-p[2] * 1000.0),
            _i16(v[0] * 100.0),
            _i16(v[1] * 100.0),
            _i16(v[2] * 100.0),
            hdg,
        )

    def _home_position(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        return M.MAVLink_home_position_message(
            _i32(tel.home_lat_deg * 1e7),
            _i32(tel.home_lon_deg * 1e7),
            _i32(tel.home_alt_m * 1000.0),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            self._boot_us(),
        )

    def _gps_raw(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        g = tel.gps
        if g is None:
            return M.MAVLink_gps_raw_int_message(self._boot_us(), 0, 0, 0, 0, 65535, 65535, 65535, 65535, 0)
        lat, lon, alt = ned_to_geodetic(g.position_ned_m, tel.home_lat_deg, tel.home_lon_deg, tel.home_alt_m)
        vn, ve = g.velocity_ned_m_s[0], g.velocity_ned_m_s[1]
        cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
        return M.MAVLink_gps_raw_int_message(
            max(0, int(round((g.time_s - self.boot_time_s) * 1e6))),
            int(g.fix_type),
            _i32(lat * 1e7),
            _i32(lon * 1e7),
            _i32(alt * 1000.0),
            _u16(g.eph_m * 100.0),
            _u16(g.epv_m * 100.0),
            _u16(math.hypot(vn, ve) * 100.0),
            cog,
            max(0, min(255, int(g.satellites))),
            _i32(alt * 1000.0),
            _u16(g.eph_m * 1000.0),
            _u16(g.epv_m * 1000.0),
            0,
            0,
            0,
        )

    def _highres_imu(self, tel: VehicleTelemetry) -> MAVLinkMessage | None:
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
            self._boot_us(),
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

    def _distance_sensor(self, tel: VehicleTelemetry) -> MAVLinkMessage | None:
        r = tel.range
        if r is None:
            return None
        cur = r.distance_m if _fin(r.distance_m) else r.max_distance_m + 0.01
        # stamped with the sample's time, as PX4 stamps it (distance_sensor.timestamp), not the send time
        now_ms = self._boot_ms()
        sample_ms = int(round((r.time_s - self.boot_time_s) * 1000.0)) if _fin(r.time_s) else -1
        return M.MAVLink_distance_sensor_message(
            sample_ms if 0 <= sample_ms <= now_ms else now_ms,
            _u16(r.min_distance_m * 100.0),
            _u16(r.max_distance_m * 100.0),
            _u16(cur * 100.0),
            M.MAV_DISTANCE_SENSOR_RADAR,
            0,
            M.MAV_SENSOR_ROTATION_PITCH_270,
            255,
            0.0,
            0.0,
            [0.0, 0.0, 0.0, 0.0],
            0,
        )

    def _battery_status(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        mv = _u16(tel.battery_voltage_v * 1000.0) if _fin(tel.battery_voltage_v) else 65535
        rem = (
            max(0, min(100, int(round(tel.battery_remaining_frac * 100.0))))
            if _fin(tel.battery_remaining_frac)
            else -1
        )
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            32767,
            [min(mv, 65534)] + [65535] * 9,
            -1,
            -1,
            -1,
            rem,
            0,
            0,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _position_target(self, tel: VehicleTelemetry) -> MAVLinkMessage | None:
        sp = tel.position_target if tel.position_target is not None else self.commander.current_setpoint
        if sp is None:
            return None
        vals = list(sp.position_ned_m) + list(sp.velocity_ned_m_s) + list(sp.acceleration_ned_m_s2)
        mask = TM_YAW_RATE
        out = []
        for i, v in enumerate(vals):
            if _fin(v):
                out.append(float(v))
            else:
                mask |= 1 << i
                out.append(0.0)
        yaw = 0.0
        if _fin(sp.yaw_rad):
            yaw = float(sp.yaw_rad)
        else:
            mask |= TM_YAW
        return M.MAVLink_position_target_local_ned_message(
            self._boot_ms(), M.MAV_FRAME_LOCAL_NED, mask, *out, yaw, 0.0
        )

    def _timesync_request(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        return M.MAVLink_timesync_message(0, self._boot_us() * 1000)

    def _vfr_hud(self, tel: VehicleTelemetry) -> MAVLinkMessage:
        p, v = tel.est.position_ned_m, tel.est.velocity_ned_m_s
        yaw = quat_to_euler(tel.est.attitude_q)[2]
        gs = math.hypot(v[0], v[1])
        return M.MAVLink_vfr_hud_message(
            gs, gs, int(round(math.degrees(yaw))) % 360, 0, tel.home_alt_m - p[2], -v[2]
        )

    def _autopilot_version(self) -> MAVLinkMessage:
        uid = 0x5349544C00000000 | self.sysid
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, list(b"5173c1a0"), [0] * 8, [0] * 8, 0, 0, uid, [0] * 18
        )

    # -- dispatch ---------------------------------------------------------------------------------
    def _dispatch(self, msg: MAVLinkMessage) -> None:
        if msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid:
            self.stats.rx_own_echo += 1
            return
        handler = self._handlers.get(msg.get_type()) or self.extra_handlers.get(msg.get_type())
        if handler is None:
            self.stats.rx_unhandled += 1
            return
        try:
            handler(msg)
        except Exception:  # noqa: BLE001 - malformed input must never be fatal
            self.stats.handler_errors += 1
            log.exception("handling %s failed", msg.get_type())

    def _reject(self, reason: str) -> None:
        self.stats.setpoints_rejected += 1
        self.stats.reject_reasons[reason] = self.stats.reject_reasons.get(reason, 0) + 1

    def _for_us(
        self, target_system: int, target_component: int, allow_broadcast_system: bool = False
    ) -> bool:
        if target_system == self.sysid or (allow_broadcast_system and target_system == 0):
            if target_component in (self.compid, 0) or allow_broadcast_system:
                return True
        self.stats.rx_not_for_us += 1
        return False

    def _on_heartbeat(self, msg: MAVLinkMessage) -> None:
        self.stats.rx_heartbeats += 1

    def _on_mode_change(self, ch: ModeChange) -> None:
        sev = M.MAV_SEVERITY_CRITICAL if ch.failsafe else M.MAV_SEVERITY_INFO
        self.send_statustext(f"{ch.mode.px4_name}: {ch.reason}", sev)

    def _on_arming_change(self, ch: ArmingChange) -> None:
        self.send_statustext(f"{'Armed' if ch.armed else 'Disarmed'}: {ch.reason}", M.MAV_SEVERITY_INFO)

    # -- commands ---------------------------------------------------------------------------------
    def _on_command_long(self, m: MAVLinkMessage) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7]
        self._command(m, int(m.command), p)

    def _on_command_int(self, m: MAVLinkMessage) -> None:
        p = [m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z]
        self._command(m, int(m.command), p)

    def _ack(self, m: MAVLinkMessage, command: int, result: int, reason: str = "") -> None:
        self._send(
            M.MAVLink_command_ack_message(command, int(result), 0, 0, m.get_srcSystem(), m.get_srcComponent())
        )
        if result in (MavResult.DENIED, MavResult.TEMPORARILY_REJECTED, MavResult.FAILED) and reason:
            self.send_statustext(reason, M.MAV_SEVERITY_WARNING)

    def _command(self, m: MAVLinkMessage, cmd: int, p: list[float]) -> None:
        broadcast_ok = cmd in (M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 519)
        if not self._for_us(int(m.target_system), int(m.target_component), broadcast_ok):
            return
        self.stats.commands += 1
        now, c = self._now_s, self.commander
        result: int
        reason = ""
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = _fin(p[1]) and int(round(p[1])) == FORCE_MAGIC
            if not _fin(p[0]) or int(round(p[0])) not in (0, 1):
                result, reason = MavResult.DENIED, "arm/disarm: param1 must be 0 or 1"
            elif int(round(p[0])) == 1:
                result, reason = c.arm(now, force)
            else:
                result, reason = c.disarm(now, force)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            result, reason = self._do_set_mode(p[0], p[1], p[2])
        elif cmd == M.MAV_CMD_NAV_TAKEOFF:
            result, reason = c.takeoff(now, self._takeoff_alt(p[6]))
        elif cmd == M.MAV_CMD_NAV_LAND:
            result, reason = c.land(now)
        elif cmd == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result, reason = c.set_mode(now, FlightMode.AUTO_RTL)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            ok = _fin(p[0]) and self.set_message_interval(int(p[0]), p[1])
            result = MavResult.ACCEPTED if ok else MavResult.FAILED
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_message_interval(p[0])
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(p[0])
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(self._autopilot_version())
            result = MavResult.ACCEPTED
        else:
            self.stats.commands_unsupported += 1
            result = MavResult.UNSUPPORTED
        self._ack(m, cmd, result, reason)

    def _takeoff_alt(self, p7: float) -> float:
        """NAV_TAKEOFF param7: PX4 reads it as AMSL; a value below home altitude is taken as relative."""
        if not _fin(p7):      # NaN: "use the default"; ±inf is no altitude (the commander denies it)
            return math.nan if isinstance(p7, float | int) and math.isnan(p7) else math.inf
        home_alt = self._tel.home_alt_m if self._tel is not None else DEFAULT_HOME_ALT_M
        return p7 - home_alt if p7 > home_alt else p7

    def _do_set_mode(self, base: float, main: float, sub: float) -> tuple[MavResult, str]:
        if not _fin(base) or not (int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return MavResult.UNSUPPORTED, "set mode: only custom (PX4) modes are supported"
        main_i = int(main) if _fin(main) else 0
        sub_i = int(sub) if _fin(sub) else 0
        mode = FlightMode.from_main_sub(main_i, sub_i)
        if mode is None:
            return MavResult.UNSUPPORTED, f"set mode: mode {main_i}/{sub_i} not supported"
        return self.commander.set_mode(self._now_s, mode)

    def _on_set_mode(self, m: MAVLinkMessage) -> None:
        if int(m.target_system) != self.sysid:
            self.stats.rx_not_for_us += 1
            return
        self.stats.commands += 1
        cm = int(m.custom_mode)
        result, reason = self._do_set_mode(
            float(m.base_mode), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)
        )
        self._ack(m, M.MAV_CMD_DO_SET_MODE, result, reason)

    def _get_message_interval(self, p1: float) -> MavResult:
        if not _fin(p1):
            return MavResult.FAILED
        msg_id = int(p1)
        if msg_id != MSG_HEARTBEAT and msg_id not in self._interval_s:
            return MavResult.FAILED
        iv = self.message_interval_s(msg_id)
        self._send(M.MAVLink_message_interval_message(msg_id, -1 if iv is None else int(round(iv * 1e6))))
        return MavResult.ACCEPTED

    def _request_message(self, p1: float) -> MavResult:
        if not _fin(p1):
            return MavResult.DENIED
        msg_id = int(p1)
        if msg_id in UNSUPPORTED_REQUESTS:
            return MavResult.UNSUPPORTED
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            self._send(self._autopilot_version())
            return MavResult.ACCEPTED
        if msg_id == MSG_HEARTBEAT:
            self._send(self._heartbeat())
            return MavResult.ACCEPTED
        if msg_id in self._builders and self._tel is not None and self._emit(msg_id, self._tel):
            return MavResult.ACCEPTED
        return MavResult.DENIED

    # -- offboard setpoints -------------------------------------------------------------------------
    def _on_set_position_target(self, m: MAVLinkMessage) -> None:
        if int(m.target_system) not in (self.sysid, 0) or int(m.target_component) not in (self.compid, 0):
            self.stats.rx_not_for_us += 1
            return
        if int(m.coordinate_frame) != M.MAV_FRAME_LOCAL_NED:
            self._reject("frame")
            return
        mask = int(m.type_mask)
        raw = [m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz]
        vals = []
        for i, v in enumerate(raw):
            vals.append(float(v) if not (mask & (1 << i)) and _fin(v) else math.nan)
        pos, vel, acc = vals[0:3], vals[3:6], vals[6:9]
        if (mask & TM_FORCE_SET) and any(math.isfinite(a) for a in acc):
            self._reject("force_set")
            return
        if any(math.isfinite(x) and abs(x) > MAX_POSITION_M for x in pos):
            self._reject("absurd_position")
            return
        if any(math.isfinite(x) and abs(x) > MAX_VELOCITY_M_S for x in vel):
            self._reject("absurd_velocity")
            return
        if any(math.isfinite(x) and abs(x) > MAX_ACCELERATION_M_S2 for x in acc):
            self._reject("absurd_acceleration")
            return
        yaw = math.nan
        if not (mask & TM_YAW) and _fin(m.yaw):
            if abs(m.yaw) > 100.0:
                self._reject("absurd_yaw")
                return
            yaw = wrap_pi(float(m.yaw))
        sp = TrajectorySetpoint(tuple(pos), tuple(vel), tuple(acc), yaw)  # type: ignore[arg-type]
        if self.commander.offboard_setpoint(self._now_s, sp):
            self.stats.setpoints_accepted += 1
        else:
            self.stats.setpoints_empty += 1

    # -- parameters --------------------------------------------------------------------------------
    def _param_value(self, name: str) -> MAVLinkMessage:
        value, ptype = self.params.to_wire(name)
        self.stats.params_sent += 1
        return M.MAVLink_param_value_message(
            name.encode("ascii"), value, ptype, self.params.count, self.params.index_of(name)
        )

    def _on_param_request_list(self, m: MAVLinkMessage) -> None:
        if not self._for_us(int(m.target_system), int(m.target_component)):
            return
        for name in self.params.names():
            self._send(self._param_value(name))

    def _on_param_request_read(self, m: MAVLinkMessage) -> None:
        if not self._for_us(int(m.target_system), int(m.target_component)):
            return
        try:
            idx = int(m.param_index)
            name = self.params.name_at(idx) if idx >= 0 else _name(m.param_id)
            msg = self._param_value(name)
        except UnknownParamError:
            self.stats.params_rejected += 1  # PX4 stays silent on unknown names
            return
        self._send(msg)

    def _on_param_set(self, m: MAVLinkMessage) -> None:
        if not self._for_us(int(m.target_system), int(m.target_component)):
            return
        name = _name(m.param_id)
        if name not in self.params:
            self.stats.params_rejected += 1
            return
        try:
            self.params.set(name, self.params.from_wire(name, float(m.param_value), int(m.param_type)))
        except ParamError as e:
            self.stats.params_rejected += 1
            self.send_statustext(f"param {e}"[:50], M.MAV_SEVERITY_WARNING)
        self._send(self._param_value(name))  # echo (the current value if rejected)

    # -- mission, FTP, timesync, ping -------------------------------------------------------------
    def _on_mission_request_list(self, m: MAVLinkMessage) -> None:
        if not self._for_us(int(m.target_system), int(m.target_component)):
            return
        self._send(
            M.MAVLink_mission_count_message(
                m.get_srcSystem(), m.get_srcComponent(), 0, int(getattr(m, "mission_type", 0))
            )
        )

    def _mission_ack(self, m: MAVLinkMessage, result: int) -> None:
        if not self._for_us(int(m.target_system), int(m.target_component)):
            return
        self._send(M.MAVLink_mission_ack_message(m.get_srcSystem(), m.get_srcComponent(), result,
                                                 int(getattr(m, "mission_type", 0))))

    def _on_mission_clear_all(self, m: MAVLinkMessage) -> None:
        self._mission_ack(m, M.MAV_MISSION_ACCEPTED)      # nothing stored, so clearing always succeeds

    def _on_mission_count(self, m: MAVLinkMessage) -> None:
        self._mission_ack(m, M.MAV_MISSION_UNSUPPORTED)   # no mission upload in this SITL

    def _on_ftp(self, m: MAVLinkMessage) -> None:
        if int(m.target_system) not in (self.sysid, 0):
            self.stats.rx_not_for_us += 1
            return
        req = bytes(bytearray(m.payload))
        if len(req) < 12:
            return
        seq = req[0] | (req[1] << 8)
        session, opcode = req[2], req[3]
        nseq = (seq + 1) & 0xFFFF
        payload = bytearray(251)
        payload[0], payload[1] = nseq & 0xFF, nseq >> 8
        payload[2], payload[3], payload[4], payload[5] = session, 129, 1, opcode
        payload[12] = 10  # file does not exist
        self.stats.ftp_naks += 1
        self._send(
            M.MAVLink_file_transfer_protocol_message(
                0, m.get_srcSystem(), m.get_srcComponent(), list(payload)
            )
        )

    def _on_timesync(self, m: MAVLinkMessage) -> None:
        if int(m.tc1) != 0:
            return  # a reply to our request; we don't steer our clock
        self.stats.timesync_replies += 1
        self._send(M.MAVLink_timesync_message(self._boot_us() * 1000, int(m.ts1)))

    def _on_ping(self, m: MAVLinkMessage) -> None:
        if int(m.target_system) != 0 or int(m.target_component) != 0:
            return  # a reply to someone's ping, not a request
        self.stats.pings += 1
        self._send(
            M.MAVLink_ping_message(int(m.time_usec), int(m.seq), m.get_srcSystem(), m.get_srcComponent())
        )


__all__ = [
    "CAPABILITIES",
    "DEFAULT_RATES_HZ",
    "EndpointConfigError",
    "EndpointStats",
    "Px4Endpoint",
    "STREAM_IDS",
    "VehicleTelemetry",
]
