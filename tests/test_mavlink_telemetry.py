"""The endpoint's pure parts alone: telemetry builders, the stream schedule, the setpoint check.

No transport and no endpoint: a vehicle state in, a MAVLink message (or a decision) out. Every built
message is also packed and parsed back by pymavlink (field types and ranges must fit the wire).
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.common.frames import euler_to_quat, ned_to_geodetic  # noqa: E402
from sitl.autopilot.commander import FlightMode, LandedState, SystemStatus  # noqa: E402
from sitl.mavlink import telemetry as tm  # noqa: E402
from sitl.mavlink.codec import MavCodec  # noqa: E402
from sitl.mavlink.commands import parse_position_target, takeoff_altitude_m  # noqa: E402
from sitl.mavlink.fields import TM_FORCE_SET, TM_YAW, TM_YAW_RATE  # noqa: E402
from sitl.mavlink.streams import DEFAULT_RATES_HZ, STREAM_IDS, StreamSchedule  # noqa: E402
from sitl.types import (  # noqa: E402
    BaroSample,
    EstimatedState,
    GpsSample,
    ImuSample,
    MagSample,
    RangeSample,
    TrajectorySetpoint,
)

NAN = math.nan
HOME = (47.397742, 8.545594, 488.0)
T = tm.LinkTime(now_s=12.3456, boot_time_s=2.0)


def _est(pos=(1.0, -2.0, -5.0), vel=(3.0, 4.0, -0.5), yaw=0.3) -> EstimatedState:
    return EstimatedState(10.0, pos, vel, euler_to_quat(0.05, -0.1, yaw), (0.01, 0.02, 0.03))


def _tel(**kw) -> tm.VehicleTelemetry:
    kw.setdefault("home_lat_deg", HOME[0])
    kw.setdefault("home_lon_deg", HOME[1])
    kw.setdefault("home_alt_m", HOME[2])
    return tm.VehicleTelemetry(est=kw.pop("est", _est()), **kw)


def _wire(msg):
    """msg packed and parsed back (raises if a field does not fit its wire type)."""
    buf = MavCodec(1, 1).encode(msg)
    back = mavlink.MAVLink(None).parse_buffer(buf)
    assert back is not None and len(back) == 1
    return back[0]


# -- link time --------------------------------------------------------------------------------------

def test_link_time_counts_from_boot_and_never_goes_negative() -> None:
    assert (T.boot_ms, T.boot_us) == (10346, 10345600)
    before_boot = tm.LinkTime(now_s=1.0, boot_time_s=2.0)
    assert (before_boot.boot_ms, before_boot.boot_us) == (0, 0)
    # time_boot_ms is uint32: it wraps after ~49.7 days
    assert tm.LinkTime(now_s=2**32 / 1000.0 + 1.0, boot_time_s=0.0).boot_ms == 1000


# -- status -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", list(FlightMode))
@pytest.mark.parametrize("armed", [False, True])
def test_heartbeat_flags_per_mode(mode: FlightMode, armed: bool) -> None:
    m = _wire(tm.heartbeat_message(mode, armed, SystemStatus.ACTIVE if armed else SystemStatus.STANDBY))
    assert (m.type, m.autopilot, m.custom_mode) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                     mode.custom_mode)
    assert m.system_status == (SystemStatus.ACTIVE if armed else SystemStatus.STANDBY)
    assert m.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == armed
    manual = bool(m.base_mode & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED)
    auto = bool(m.base_mode & mavlink.MAV_MODE_FLAG_AUTO_ENABLED)
    assert manual == (mode in (FlightMode.MANUAL, FlightMode.POSCTL))
    assert auto == (not manual)


def test_sys_status_health_follows_the_sensors() -> None:
    S = mavlink
    full = _tel(imu=ImuSample(10.0, (0.0, 0.0, -9.8), (0.0, 0.0, 0.0)),
                gps=GpsSample(10.0, (0, 0, 0), (0, 0, 0)), range=RangeSample(10.0, 3.0))
    m = _wire(tm.sys_status_message(full, prearm_ok=True))
    for bit in (S.MAV_SYS_STATUS_SENSOR_3D_GYRO, S.MAV_SYS_STATUS_SENSOR_GPS, S.MAV_SYS_STATUS_AHRS,
                S.MAV_SYS_STATUS_SENSOR_LASER_POSITION, S.MAV_SYS_STATUS_PREARM_CHECK,
                S.MAV_SYS_STATUS_SENSOR_BATTERY):
        assert m.onboard_control_sensors_health & bit, bit
    assert m.onboard_control_sensors_present == m.onboard_control_sensors_enabled
    assert (m.voltage_battery, m.battery_remaining) == (16200, 100)
    # Given a 2-D fix, no IMU, no range, the commander not ready: those bits drop out
    thin = _tel(gps=GpsSample(10.0, (0, 0, 0), (0, 0, 0), fix_type=2))
    h = _wire(tm.sys_status_message(thin, prearm_ok=False)).onboard_control_sensors_health
    for bit in (S.MAV_SYS_STATUS_SENSOR_3D_GYRO, S.MAV_SYS_STATUS_SENSOR_GPS,
                S.MAV_SYS_STATUS_SENSOR_LASER_POSITION, S.MAV_SYS_STATUS_PREARM_CHECK,
                S.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE):
        assert not h & bit, bit
    # unhealthy sensors: no sensor health and no pre-arm pass, whatever the commander says
    sick = _wire(tm.sys_status_message(_tel(imu=full.imu, sensors_healthy=False), prearm_ok=True))
    assert not sick.onboard_control_sensors_health & (S.MAV_SYS_STATUS_SENSOR_3D_GYRO | S.MAV_SYS_STATUS_AHRS
                                                     | S.MAV_SYS_STATUS_PREARM_CHECK)


@pytest.mark.parametrize("volt, frac, mv, pct", [
    (NAN, NAN, 65535, -1),            # unknown
    (15.0, 1.7, 15000, 100),          # clamped
    (100.0, -0.2, 65535, 0),          # clamped
    (14.81, 0.056, 14810, 6),
])
def test_battery_fields(volt: float, frac: float, mv: int, pct: int) -> None:
    tel = _tel(battery_voltage_v=volt, battery_remaining_frac=frac)
    s = _wire(tm.sys_status_message(tel, prearm_ok=True))
    b = _wire(tm.battery_status_message(tel))
    assert (s.voltage_battery, s.battery_remaining) == (mv, pct)
    assert b.voltages[0] == min(mv, 65534) and b.voltages[1:] == [65535] * 9 and b.battery_remaining == pct
    assert bool(s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY) == (frac > 0.1)


def test_extended_sys_state_and_autopilot_version() -> None:
    assert _wire(tm.extended_sys_state_message(LandedState.IN_AIR)).landed_state == LandedState.IN_AIR
    v = _wire(tm.autopilot_version_message(7))
    assert (v.capabilities, v.flight_sw_version) == (tm.CAPABILITIES, tm.FLIGHT_SW_VERSION)
    assert not v.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_FTP and v.uid & 0xFF == 7


def test_statustext_short_long_and_cut() -> None:
    msgs, tid = tm.statustext_messages(4, "short", 17)
    assert tid == 17 and len(msgs) == 1 and (msgs[0].id, msgs[0].chunk_seq) == (0, 0)
    msgs, tid = tm.statustext_messages(4, "x" * 120, 17)
    assert tid == 18 and [(m.id, m.chunk_seq) for m in msgs] == [(18, 0), (18, 1), (18, 2)]
    assert b"".join(m.text if isinstance(m.text, bytes) else m.text.encode() for m in msgs) == b"x" * 120
    msgs, tid = tm.statustext_messages(4, "y" * 400, 65535)
    assert tid == 1 and len(msgs) == 5                 # cut at 250 characters; the id wraps to 1
    assert all(_wire(m).severity == 4 for m in msgs)


# -- attitude and position ---------------------------------------------------------------------------

def test_attitude_and_quaternion() -> None:
    tel = _tel()
    a = _wire(tm.attitude_message(tel, T))
    assert a.time_boot_ms == T.boot_ms
    assert (a.roll, a.pitch, a.yaw) == pytest.approx((0.05, -0.1, 0.3), abs=1e-6)
    assert (a.rollspeed, a.pitchspeed, a.yawspeed) == pytest.approx((0.01, 0.02, 0.03))
    q = _wire(tm.attitude_quaternion_message(tel, T))
    assert (q.q1, q.q2, q.q3, q.q4) == pytest.approx(tel.est.attitude_q, abs=1e-7)


def test_local_and_global_position() -> None:
    tel = _tel()
    lp = _wire(tm.local_position_message(tel, T))
    assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == pytest.approx((1.0, -2.0, -5.0, 3.0, 4.0, -0.5))
    g = _wire(tm.global_position_message(tel, T))
    lat, lon, alt = ned_to_geodetic((1.0, -2.0, -5.0), *HOME)
    assert (g.lat, g.lon, g.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0))
    assert (g.relative_alt, g.vx, g.vy, g.vz) == (5000, 300, 400, -50)
    assert g.hdg == round(math.degrees(0.3) * 100.0)
    # a heading west of north is still in [0, 36000); absurd velocities saturate instead of raising
    g2 = _wire(tm.global_position_message(_tel(est=_est(vel=(1e6, -1e6, 0.0), yaw=-0.5)), T))
    assert g2.hdg == round(36000 - math.degrees(0.5) * 100.0) and (g2.vx, g2.vy) == (32767, -32768)


def test_home_position_and_vfr_hud() -> None:
    tel = _tel()
    h = _wire(tm.home_position_message(tel, T))
    assert (h.latitude, h.longitude, h.altitude) == (473_977_420, 85_455_940, 488_000)
    assert h.time_usec == T.boot_us
    v = _wire(tm.vfr_hud_message(tel))
    assert v.groundspeed == pytest.approx(5.0) and v.heading == round(math.degrees(0.3))
    assert (v.alt, v.climb) == pytest.approx((493.0, 0.5))


def test_position_target_prefers_the_telemetry_setpoint_and_masks_nan() -> None:
    own = TrajectorySetpoint((1.0, 2.0, NAN), (NAN, NAN, 0.5), (NAN, NAN, NAN), NAN)
    cmd = TrajectorySetpoint((9.0, 9.0, 9.0), yaw_rad=1.0)
    m = _wire(tm.position_target_message(_tel(position_target=own), cmd, T))
    assert (m.x, m.y, m.z, m.vz) == pytest.approx((1.0, 2.0, 0.0, 0.5))
    assert m.type_mask == (4 | 8 | 16 | 64 | 128 | 256 | TM_YAW | TM_YAW_RATE)
    m = _wire(tm.position_target_message(_tel(), cmd, T))      # no setpoint of its own: the commander's
    assert (m.x, m.yaw, m.type_mask) == (9.0, 1.0, 8 | 16 | 32 | 64 | 128 | 256 | TM_YAW_RATE)
    assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED and m.time_boot_ms == T.boot_ms
    assert tm.position_target_message(_tel(), None, T) is None


def test_timesync_request_carries_boot_time_in_ns() -> None:
    m = _wire(tm.timesync_request_message(T))
    assert (m.tc1, m.ts1) == (0, T.boot_us * 1000)


# -- sensors ------------------------------------------------------------------------------------------

def test_gps_raw_without_and_with_a_fix() -> None:
    m = _wire(tm.gps_raw_message(_tel(), T))
    assert (m.fix_type, m.eph, m.epv, m.vel, m.satellites_visible, m.time_usec) == (0, 65535, 65535, 65535, 0,
                                                                                     T.boot_us)
    g = GpsSample(11.5, (10.0, 20.0, -3.0), (-3.0, -4.0, 0.0), eph_m=0.7, satellites=300)
    m = _wire(tm.gps_raw_message(_tel(gps=g), T))
    lat, lon, alt = ned_to_geodetic(g.position_ned_m, *HOME)
    assert m.time_usec == round((11.5 - T.boot_time_s) * 1e6)    # the fix's own time, not the send time
    assert (m.lat, m.lon, m.alt, m.alt_ellipsoid) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000.0),
                                                      round(alt * 1000.0))
    assert (m.eph, m.h_acc, m.vel, m.satellites_visible) == (70, 700, 500, 255)
    assert m.cog == round((math.degrees(math.atan2(-4.0, -3.0)) * 100.0) % 36000)


def test_highres_imu_fields_follow_the_sensors_present() -> None:
    assert tm.highres_imu_message(_tel(), T) is None
    imu = ImuSample(10.0, (0.1, 0.2, -9.8), (0.01, 0.02, 0.03))
    m = _wire(tm.highres_imu_message(_tel(imu=imu), T))
    assert m.fields_updated == 0x3F and (m.xacc, m.zgyro) == pytest.approx((0.1, 0.03))
    m = _wire(tm.highres_imu_message(_tel(imu=imu, mag=MagSample(10.0, (0.2, 0.0, 0.4)),
                                          baro=BaroSample(10.0, 5.0, 1012.5, 21.0)), T))
    assert m.fields_updated == 0x3F | 0x1C0 | (1 << 9) | (1 << 11) | (1 << 12)
    assert (m.xmag, m.abs_pressure, m.pressure_alt, m.temperature) == pytest.approx(
        (0.2, 1012.5, 493.0, 21.0))
    assert m.time_usec == T.boot_us


def test_distance_sensor_stamped_with_the_sample_time() -> None:
    assert tm.distance_sensor_message(_tel(), T) is None
    m = _wire(tm.distance_sensor_message(_tel(range=RangeSample(12.0, 3.456)), T))
    assert (m.time_boot_ms, m.current_distance, m.min_distance, m.max_distance) == (10000, 346, 5, 5000)
    assert m.type == mavlink.MAV_DISTANCE_SENSOR_RADAR
    assert m.orientation == mavlink.MAV_SENSOR_ROTATION_PITCH_270
    # out of range (NaN): just beyond the maximum, as PX4 reports "no return"
    assert _wire(tm.distance_sensor_message(_tel(range=RangeSample(12.0, NAN)), T)).current_distance == 5001
    # a sample stamped in the future (or unstamped) goes out at the send time
    for t_s in (20.0, NAN):
        m = _wire(tm.distance_sensor_message(_tel(range=RangeSample(t_s, 1.0)), T))
        assert m.time_boot_ms == T.boot_ms


# -- stream schedule -----------------------------------------------------------------------------------

def test_stream_schedule_defaults_and_phase() -> None:
    s = StreamSchedule("gcs")
    att = STREAM_IDS["ATTITUDE"]
    assert s.interval_s(att) == 1.0 / DEFAULT_RATES_HZ["gcs"]["ATTITUDE"]
    assert s.interval_s(STREAM_IDS["HIGHRES_IMU"]) is None and s.knows(STREAM_IDS["HIGHRES_IMU"])
    assert s.interval_s(0) == 1.0 and not s.knows(0)           # the heartbeat: always 1 Hz
    assert s.heartbeat_due(5.0) and not s.heartbeat_due(5.9) and s.heartbeat_due(6.0)
    first = s.due(5.0)
    assert att in first and STREAM_IDS["HIGHRES_IMU"] not in first
    assert first == [i for i in STREAM_IDS.values() if s.interval_s(i) is not None]   # in STREAM_IDS order
    assert att not in s.due(5.01) and att in s.due(5.02)       # 50 Hz
    assert att in s.due(9.0) and att not in s.due(9.001)       # after a stall: from now, not a burst


def test_stream_schedule_set_interval_semantics() -> None:
    s = StreamSchedule("onboard")
    imu = STREAM_IDS["HIGHRES_IMU"]
    assert s.set_interval(imu, 1e5) and s.interval_s(imu) == pytest.approx(0.1)
    assert s.set_interval(imu, 10.0) and s.interval_s(imu) == pytest.approx(1e-3)   # at most 1 kHz
    assert s.set_interval(imu, -1) and s.interval_s(imu) is None
    assert s.set_interval(imu, 0) and s.interval_s(imu) == pytest.approx(1 / 50)
    for bad in (-1e30, -2, NAN, math.inf, 2e8):
        assert not s.set_interval(imu, bad), bad
    assert not s.set_interval(12345, 1e5)
    s.set_interval(imu, -1)
    s.reset()
    assert s.interval_s(imu) == pytest.approx(1 / 50)


# -- offboard setpoints and takeoff altitude -------------------------------------------------------------

def _spt(x=NAN, y=NAN, z=NAN, vx=NAN, vy=NAN, vz=NAN, ax=NAN, ay=NAN, az=NAN, yaw=NAN, mask=0,
         frame=mavlink.MAV_FRAME_LOCAL_NED):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, x, y, z, vx, vy, vz,
                                                                 ax, ay, az, yaw, 0.0)


def test_parse_position_target() -> None:
    sp = parse_position_target(_spt(1.0, 2.0, -3.0, vx=0.5, yaw=4.0, mask=2))
    assert isinstance(sp, TrajectorySetpoint)
    assert sp.position_ned_m[0] == 1.0 and math.isnan(sp.position_ned_m[1]) and sp.position_ned_m[2] == -3.0
    assert sp.velocity_ned_m_s[0] == 0.5 and sp.yaw_rad == pytest.approx(4.0 - 2 * math.pi)
    assert math.isnan(parse_position_target(_spt(0.0, yaw=1.0, mask=TM_YAW)).yaw_rad)
    assert parse_position_target(_spt(frame=mavlink.MAV_FRAME_BODY_NED)) == "frame"
    assert parse_position_target(_spt(ax=1.0, mask=TM_FORCE_SET)) == "force_set"
    assert parse_position_target(_spt(x=2e4)) == "absurd_position"
    assert parse_position_target(_spt(vz=-200.0)) == "absurd_velocity"
    assert parse_position_target(_spt(ay=150.0)) == "absurd_acceleration"
    assert parse_position_target(_spt(yaw=1e3)) == "absurd_yaw"
    assert isinstance(parse_position_target(_spt(x=2e4, mask=1)), TrajectorySetpoint)   # ignored: no check


def test_takeoff_altitude_amsl_or_relative() -> None:
    assert takeoff_altitude_m(498.0, 488.0) == 10.0
    assert takeoff_altitude_m(10.0, 488.0) == 10.0
    assert math.isnan(takeoff_altitude_m(NAN, 488.0)) and takeoff_altitude_m(-math.inf, 488.0) == math.inf
