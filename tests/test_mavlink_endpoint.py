"""Px4Endpoint and PlatformRadio in-process over MemoryTransport, pymavlink as the client."""

from __future__ import annotations

import math
import os
import random
import struct

os.environ.setdefault("MAVLINK20", "1")

import pytest  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from companion.common.frames import ned_to_geodetic  # noqa: E402
from sitl.autopilot.commander import Commander, FlightMode  # noqa: E402
from sitl.autopilot.params import ParamStore, int_to_wire, wire_to_int  # noqa: E402
from sitl.mavlink.endpoint import Px4Endpoint  # noqa: E402
from sitl.mavlink.platform_radio import PlatformRadio  # noqa: E402
from sitl.mavlink.telemetry import CAPABILITIES, VehicleTelemetry  # noqa: E402
from sitl.mavlink.transport import MemoryTransport  # noqa: E402
from sitl.types import EstimatedState, GpsSample, ImuSample, RangeSample, TrajectorySetpoint  # noqa: E402

NAN = math.nan
HOME = (47.397742, 8.545594, 488.0)


class Client:
    """A pymavlink 'GCS' on the other end of a MemoryTransport."""

    def __init__(self, transport: MemoryTransport, sysid: int = 255, compid: int = 190) -> None:
        self.t = transport
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.inbox: list = []

    def send(self, msg) -> None:
        self.t.send(bytes(msg.pack(self.mav)))
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_raw(self, data: bytes) -> None:
        self.t.send(data)

    def drain(self) -> list:
        out = []
        for d in self.t.recv():
            for m in self.rx.parse_buffer(d) or []:
                if m.get_type() != "BAD_DATA":
                    out.append(m)
        self.inbox.extend(out)
        return out

    def of(self, mtype: str) -> list:
        return [m for m in self.inbox if m.get_type() == mtype]

    def command(self, cmd: int, *p: float, target=(1, 1)) -> None:
        params = list(p) + [NAN] * (7 - len(p))
        self.send(mavlink.MAVLink_command_long_message(target[0], target[1], cmd, 0, *params))

    def acks(self, cmd: int) -> list:
        return [m for m in self.of("COMMAND_ACK") if m.command == cmd]


class PointMass:
    """Kinematic stand-in for the vehicle: goes to the position setpoint (with velocity feed-forward)."""

    def __init__(self) -> None:
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]

    def step(self, sp: TrajectorySetpoint | None, dt: float) -> None:
        for i in range(3):
            if sp is None:
                target = 0.0
            else:
                ps, vs = sp.position_ned_m[i], sp.velocity_ned_m_s[i]
                target = vs if math.isfinite(vs) else 0.0
                if math.isfinite(ps):
                    target += 2.5 * (ps - self.p[i])
            self.v[i] += max(-10.0 * dt, min(10.0 * dt, target - self.v[i]))
            self.p[i] += self.v[i] * dt
        if self.p[2] > 0.0:
            self.p[2], self.v[2] = 0.0, min(self.v[2], 0.0)

    def est(self, t: float) -> EstimatedState:
        return EstimatedState(t, tuple(self.p), tuple(self.v), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                              height_above_surface_m=-self.p[2])


class Rig:
    def __init__(self, link: str = "onboard", boot_time_s: float = 0.0, t0: float = 0.0) -> None:
        a, b = MemoryTransport.pair()
        self.params = ParamStore()
        self.cmdr = Commander(self.params)
        self.ep = Px4Endpoint(a, self.cmdr, self.params, link=link, boot_time_s=boot_time_s)
        self.client = Client(b)
        self.vehicle = PointMass()
        self.t = t0
        self.range_age_s = 0.0

    def tel(self) -> VehicleTelemetry:
        e = self.vehicle.est(self.t)
        return VehicleTelemetry(
            est=e, imu=ImuSample(self.t, (0.0, 0.0, -9.80665), (0.0, 0.0, 0.0)),
            gps=GpsSample(self.t, e.position_ned_m, e.velocity_ned_m_s),
            range=RangeSample(self.t - self.range_age_s, max(e.height_above_surface_m, 0.05)),
            home_lat_deg=HOME[0], home_lon_deg=HOME[1], home_alt_m=HOME[2])

    def step(self, duration: float = 0.01, dt: float = 0.01,
             stream: TrajectorySetpoint | None = None) -> None:
        n = max(1, int(round(duration / dt)))
        for k in range(n):
            if stream is not None and k % 5 == 0:
                self.send_setpoint(stream.position_ned_m, mask=0b110111111000)
            sp = self.cmdr.update(self.t, self.vehicle.est(self.t))
            self.ep.poll(self.t, self.tel())
            self.vehicle.step(sp, dt)
            self.client.drain()
            self.t = round(self.t + dt, 9)

    def send_setpoint(self, pos=(NAN, NAN, NAN), vel=(NAN, NAN, NAN), acc=(NAN, NAN, NAN), yaw=0.0,
                      mask: int = 0, frame: int = 1, target=(1, 1)) -> None:
        self.client.send(mavlink.MAVLink_set_position_target_local_ned_message(
            0, target[0], target[1], frame, mask, *pos, *vel, *acc, yaw, 0.0))


# -- heartbeat and modes ----------------------------------------------------------------------------

def test_heartbeat_encoding_and_rate() -> None:
    r = Rig()
    r.step(5.0)
    hbs = r.client.of("HEARTBEAT")
    assert len(hbs) in (5, 6)
    hb = hbs[0]
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert hb.type == mavlink.MAV_TYPE_QUADROTOR and hb.autopilot == mavlink.MAV_AUTOPILOT_PX4
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == 196608 and hb.system_status == 3
    r.client.command(400, 1)
    r.step(1.1)
    hb = r.client.of("HEARTBEAT")[-1]
    assert hb.base_mode & 128 and hb.system_status == 4


@pytest.mark.parametrize("main, sub, custom", [(4, 3, 50593792), (4, 6, 100925440), (3, 0, 196608),
                                               (1, 0, 65536)])
def test_do_set_mode_custom_modes(main, sub, custom) -> None:
    r = Rig()
    r.step(0.1)
    r.client.command(176, 1, main, sub)
    r.step(1.1)
    assert r.client.acks(176)[-1].result == 0
    assert r.client.of("HEARTBEAT")[-1].custom_mode == custom


def test_set_mode_message_and_unsupported_modes() -> None:
    r = Rig()
    r.step(0.1)
    r.client.send(mavlink.MAVLink_set_mode_message(1, 1, 50593792))
    r.step(1.1)
    ack = r.client.acks(176)[-1]
    assert ack.result == 0 and ack.target_system == 255 and ack.target_component == 190
    assert r.cmdr.mode is FlightMode.AUTO_LOITER
    r.client.command(176, 1, 4, 4)         # AUTO.MISSION
    r.client.command(176, 1, 2, 0)         # ALTCTL
    r.client.command(176, 1, 6, 0)         # OFFBOARD without a stream
    r.step(0.05)
    assert [a.result for a in r.client.acks(176)[-3:]] == [3, 3, 1]
    assert r.cmdr.mode is FlightMode.AUTO_LOITER
    texts = [m.text for m in r.client.of("STATUSTEXT")]
    assert any("AUTO.LOITER" in t for t in texts) and any("offboard" in t.lower() for t in texts)


def test_command_acks_targets_and_unsupported() -> None:
    r = Rig()
    r.step(0.1)
    r.client.command(400, 1)                       # MAVSDK arm: p1=1, rest NaN
    r.client.command(31000, 1)                     # unknown
    r.client.command(400, 0, target=(7, 1))        # other system: ignored, no ACK
    r.client.command(400, 0, target=(1, 55))       # other component: ignored
    r.client.command(519, 1, target=(1, 0))        # REQUEST_PROTOCOL_VERSION: unsupported
    r.step(0.05)
    assert [(a.command, a.result) for a in r.client.of("COMMAND_ACK")] == [(400, 0), (31000, 3), (519, 3)]
    assert all(a.target_system == 255 and a.target_component == 190 for a in r.client.of("COMMAND_ACK"))
    assert r.cmdr.armed
    assert r.ep.stats.rx_not_for_us == 2
    for msg_id, result in ((300, 3), (395, 3), (397, 3), (435, 3), (9999, 2)):
        r.client.command(512, msg_id)
        r.step(0.02)
        assert r.client.acks(512)[-1].result == result, msg_id


def test_arm_takeoff_disarm_in_air_and_force() -> None:
    r = Rig()
    r.step(0.2)
    r.client.command(400, 1)
    r.client.command(22)                        # all NaN -> MIS_TAKEOFF_ALT
    r.step(5.0)
    assert r.client.acks(22)[-1].result == 0
    assert r.cmdr.mode is FlightMode.AUTO_LOITER
    assert r.vehicle.p[2] == pytest.approx(-2.5, abs=0.1)
    r.client.command(400, 0)
    r.step(0.02)
    assert r.client.acks(400)[-1].result == 1 and r.cmdr.armed
    r.client.command(400, 0, 21196)
    r.step(0.02)
    assert r.client.acks(400)[-1].result == 0 and not r.cmdr.armed


def test_takeoff_param7_amsl_and_land() -> None:
    r = Rig()
    r.step(0.2)
    r.client.command(400, 1)
    r.client.command(22, NAN, NAN, NAN, NAN, NAN, NAN, HOME[2] + 4.0)
    r.step(6.0)
    assert r.vehicle.p[2] == pytest.approx(-4.0, abs=0.1)
    r.client.command(21)
    r.step(12.0)
    assert r.client.acks(21)[-1].result == 0
    assert not r.cmdr.armed and r.vehicle.p[2] == pytest.approx(0.0, abs=1e-6)
    assert r.client.of("EXTENDED_SYS_STATE")[-1].landed_state == 1
    landed_states = {m.landed_state for m in r.client.of("EXTENDED_SYS_STATE")}
    assert {1, 2, 3, 4} <= landed_states


def test_command_int_is_handled() -> None:
    r = Rig()
    r.step(0.1)
    r.client.send(mavlink.MAVLink_command_int_message(1, 1, 0, 400, 0, 0, 1, NAN, NAN, NAN, 0, 0, NAN))
    r.step(0.02)
    assert r.client.acks(400)[-1].result == 0 and r.cmdr.armed


# -- request message, capabilities, message intervals --------------------------------------------------

def test_request_autopilot_version() -> None:
    r = Rig()
    r.step(0.1)
    r.client.command(512, 148)
    r.client.command(520, 1, target=(0, 0))      # broadcast allowed for 520
    r.step(0.02)
    versions = r.client.of("AUTOPILOT_VERSION")
    assert len(versions) == 2
    v = versions[0]
    assert v.capabilities == CAPABILITIES == 59615
    assert v.capabilities & 16 and v.capabilities & 128 and v.capabilities & 8192 and not v.capabilities & 32
    assert (v.flight_sw_version >> 24) == 1
    assert [(a.command, a.result) for a in r.client.of("COMMAND_ACK")] == [(512, 0), (520, 0)]
    r.client.command(512, 242)                   # HOME_POSITION on request
    r.step(0.02)
    assert r.client.acks(512)[-1].result == 0
    home = r.client.of("HOME_POSITION")[-1]
    assert home.latitude == round(HOME[0] * 1e7) and home.altitude == round(HOME[2] * 1000)


def _count(r: Rig, mtype: str, t0: float) -> int:
    return sum(1 for m in r.client.inbox if m.get_type() == mtype and m.time_boot_ms >= t0 * 1000)


def test_set_message_interval_changes_rates() -> None:
    r = Rig()
    r.step(2.0)
    assert 95 <= _count(r, "ATTITUDE", 1.0) <= 101       # onboard default 100 Hz (poll at 100 Hz)
    r.client.command(511, 30, 200_000)                    # ATTITUDE 5 Hz
    r.step(0.01)
    t0 = r.t
    r.step(2.0)
    assert 9 <= _count(r, "ATTITUDE", t0) <= 11
    r.client.command(511, 30, -1)
    r.step(0.01)
    t0 = r.t
    r.step(1.0)
    assert _count(r, "ATTITUDE", t0) == 0
    r.client.command(511, 30, 0)
    r.client.command(511, 245, 1_000_000)                 # what MAVSDK sends at connect
    r.client.command(511, 12345, 1000)                    # not a stream
    r.step(0.01)
    assert [a.result for a in r.client.acks(511)][-3:] == [0, 0, 4]
    t0 = r.t
    r.step(1.0)
    assert _count(r, "ATTITUDE", t0) >= 95
    assert r.ep.message_interval_s(245) == pytest.approx(1.0)


def test_gcs_link_default_rates() -> None:
    r = Rig(link="gcs")
    r.step(2.0)
    assert not r.client.of("ATTITUDE_QUATERNION")
    assert 95 <= len(r.client.of("LOCAL_POSITION_NED")) <= 101
    assert 1 <= len(r.client.of("SYS_STATUS")) <= 3


# -- telemetry content and timestamps ---------------------------------------------------------------

def test_timestamps_follow_given_time() -> None:
    r = Rig(boot_time_s=100.0, t0=105.25)
    r.step(0.01)
    att = r.client.of("ATTITUDE")[0]
    assert att.time_boot_ms == 5250
    assert r.client.of("HIGHRES_IMU")[0].time_usec == 5_250_000
    assert r.client.of("LOCAL_POSITION_NED")[0].time_boot_ms == 5250
    assert r.client.of("DISTANCE_SENSOR")[0].time_boot_ms == 5250


def test_distance_sensor_is_stamped_with_its_sample_time() -> None:
    # PX4 stamps DISTANCE_SENSOR with the sample (distance_sensor.timestamp); the logs' contact instant
    # relies on it
    r = Rig(boot_time_s=100.0, t0=105.25)
    r.range_age_s = 0.04
    r.step(0.01)
    assert r.client.of("DISTANCE_SENSOR")[0].time_boot_ms == 5210
    assert r.client.of("LOCAL_POSITION_NED")[0].time_boot_ms == 5250


def test_telemetry_content() -> None:
    r = Rig()
    r.vehicle.p = [10.0, -20.0, -5.0]
    r.vehicle.v = [1.0, 2.0, -0.5]
    r.step(0.01)
    c = r.client
    g = c.of("GLOBAL_POSITION_INT")[0]
    lat, lon, alt = ned_to_geodetic((10.0, -20.0, -5.0), *HOME)
    assert g.lat == round(lat * 1e7) and g.lon == round(lon * 1e7)
    assert g.alt == round(alt * 1000) and g.relative_alt == 5000
    assert (g.vx, g.vy, g.vz) == (100, 200, -50)
    lp = c.of("LOCAL_POSITION_NED")[0]
    assert (lp.x, lp.y, lp.z) == pytest.approx((10.0, -20.0, -5.0))
    q = c.of("ATTITUDE_QUATERNION")[0]
    assert (q.q1, q.q2, q.q3, q.q4) == (1.0, 0.0, 0.0, 0.0)
    s = c.of("SYS_STATUS")[0]
    for bit in (1, 2, 4, 32):
        assert s.onboard_control_sensors_present & bit and s.onboard_control_sensors_health & bit, bit
    prearm = mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert s.onboard_control_sensors_present & prearm
    assert not s.onboard_control_sensors_health & prearm     # in the air: not armable
    ds = c.of("DISTANCE_SENSOR")[0]
    assert ds.type == mavlink.MAV_DISTANCE_SENSOR_RADAR and ds.orientation == 25
    assert ds.current_distance == 500
    gps = c.of("GPS_RAW_INT")[0]
    assert gps.fix_type == 3 and gps.satellites_visible == 14
    assert c.of("EXTENDED_SYS_STATE")[0].landed_state in (1, 2)
    assert c.of("BATTERY_STATUS")[0].voltages[0] == 16200
    assert c.of("HOME_POSITION")[0].longitude == round(HOME[1] * 1e7)


def test_unhealthy_sensors_clear_health_bits() -> None:
    r = Rig()
    tel = r.tel()
    tel = VehicleTelemetry(est=tel.est, imu=tel.imu, gps=None, sensors_healthy=True)
    r.ep.poll(0.0, tel)
    s = [m for m in r.client.drain() if m.get_type() == "SYS_STATUS"][0]
    assert not s.onboard_control_sensors_health & 32
    assert s.onboard_control_sensors_health & 1
    r.ep.poll(0.5, r.tel())
    s = [m for m in r.client.drain() if m.get_type() == "SYS_STATUS"][0]
    assert s.onboard_control_sensors_health & 32
    assert s.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK   # on the ground: armable


def test_position_target_reports_commander_setpoint() -> None:
    r = Rig()
    r.step(0.1)
    r.client.command(400, 1)
    r.client.command(22)
    r.step(0.5)
    pt = r.client.of("POSITION_TARGET_LOCAL_NED")[-1]
    assert pt.coordinate_frame == 1 and not pt.type_mask & 7
    assert pt.z < 0.0


# -- offboard setpoints --------------------------------------------------------------------------------

@pytest.mark.parametrize("mask, pos_set, vel_set, acc_set, yaw_set", [
    (2048, True, True, True, True),
    (2496, True, True, False, True),
    (2552, True, False, False, True),
    (2503, False, True, False, True),
    (3135, False, False, True, False),
])
def test_setpoint_type_mask(mask, pos_set, vel_set, acc_set, yaw_set) -> None:
    r = Rig()
    r.step(0.01)
    r.send_setpoint((1.0, 2.0, -3.0), (0.5, 0.6, 0.7), (0.1, 0.2, 0.3), yaw=0.4, mask=mask)
    r.step(0.01)
    sp = r.cmdr._offboard_sp
    assert sp is not None and r.ep.stats.setpoints_accepted == 1
    assert all(math.isfinite(v) == pos_set for v in sp.position_ned_m)
    assert all(math.isfinite(v) == vel_set for v in sp.velocity_ned_m_s)
    assert all(math.isfinite(v) == acc_set for v in sp.acceleration_ned_m_s2)
    assert math.isfinite(sp.yaw_rad) == yaw_set
    if pos_set:
        assert sp.position_ned_m == (1.0, 2.0, -3.0)


@pytest.mark.parametrize("kw, reason", [
    ({"pos": (1e6, 0.0, -2.0)}, "absurd_position"),
    ({"vel": (0.0, 150.0, 0.0)}, "absurd_velocity"),
    ({"acc": (0.0, 0.0, -500.0)}, "absurd_acceleration"),
    ({"acc": (0.0, 0.0, 1.0), "mask": 512}, "force_set"),
    ({"pos": (1.0, 1.0, -1.0), "frame": 8}, "frame"),
    ({"pos": (1.0, 1.0, -1.0), "frame": 0}, "frame"),
])
def test_absurd_setpoints_rejected(kw, reason) -> None:
    r = Rig()
    r.step(0.01)
    r.send_setpoint(**kw)
    r.step(0.01)
    assert r.ep.stats.setpoints_rejected == 1 and r.ep.stats.reject_reasons == {reason: 1}
    assert r.cmdr._offboard_sp is None


def test_non_finite_fields_are_not_set() -> None:
    r = Rig()
    r.step(0.01)
    r.send_setpoint((NAN, math.inf, -2.0), (-math.inf, 0.0, NAN), yaw=NAN)
    r.step(0.01)
    sp = r.cmdr._offboard_sp
    assert math.isnan(sp.position_ned_m[0]) and math.isnan(sp.position_ned_m[1])
    assert sp.position_ned_m[2] == -2
    assert math.isnan(sp.velocity_ned_m_s[0]) and sp.velocity_ned_m_s[1] == 0.0
    assert math.isnan(sp.yaw_rad)
    r.send_setpoint()                               # all NaN: no proof of life
    r.send_setpoint((1.0, 1.0, -1.0), target=(3, 1))  # not for us
    r.send_setpoint((1.0, 1.0, -1.0), target=(0, 0))  # broadcast: accepted
    r.step(0.01)
    assert r.ep.stats.setpoints_empty == 1 and r.ep.stats.setpoints_accepted == 2
    assert r.ep.stats.rx_not_for_us == 1


def test_offboard_flight_reaches_setpoint_and_loss_failsafe() -> None:
    r = Rig()
    r.step(0.1)
    r.client.command(400, 1)
    r.client.command(22)
    r.step(4.0)
    target = TrajectorySetpoint(position_ned_m=(3.0, -2.0, -4.0))
    r.step(1.5, stream=target)
    r.client.command(176, 1 | 128, 6, 0)
    r.step(6.0, stream=target)
    assert r.client.acks(176)[-1].result == 0
    assert r.client.of("HEARTBEAT")[-1].custom_mode == 393216
    lp = r.client.of("LOCAL_POSITION_NED")[-1]
    assert (lp.x, lp.y, lp.z) == pytest.approx((3.0, -2.0, -4.0), abs=0.05)
    t_stop = r.t
    r.client.inbox.clear()
    r.step(2.5)
    hold = [m for m in r.client.of("HEARTBEAT") if m.custom_mode == 50593792]
    assert hold and r.cmdr.failsafe
    assert hold[0].system_status == 5                                   # CRITICAL in failsafe
    fs = [m for m in r.client.of("STATUSTEXT") if "failsafe" in m.text]
    assert fs and fs[0].severity == mavlink.MAV_SEVERITY_CRITICAL
    assert r.cmdr.mode_changes[-1].t_s - t_stop == pytest.approx(1.0, abs=0.1)


# -- parameter protocol --------------------------------------------------------------------------------

def test_param_list_read_set_bytewise() -> None:
    r = Rig()
    r.step(0.01)
    r.client.send(mavlink.MAVLink_param_request_list_message(1, 0))
    r.step(0.01)
    values = r.client.of("PARAM_VALUE")
    assert len(values) == r.params.count
    assert {v.param_id for v in values} == set(r.params.names())
    assert sorted(v.param_index for v in values) == list(range(r.params.count))
    rc_act = next(v for v in values if v.param_id == "COM_OBL_RC_ACT")
    assert rc_act.param_type == mavlink.MAV_PARAM_TYPE_INT32 and wire_to_int(rc_act.param_value) == 5
    loss = next(v for v in values if v.param_id == "COM_OF_LOSS_T")
    assert loss.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and loss.param_value == 1.0

    r.client.inbox.clear()
    r.client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MIS_TAKEOFF_ALT", -1))
    r.client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", r.params.index_of("MPC_LAND_SPEED")))
    r.client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    r.step(0.01)
    assert [(v.param_id, round(v.param_value, 3)) for v in r.client.of("PARAM_VALUE")] == [
        ("MIS_TAKEOFF_ALT", 2.5), ("MPC_LAND_SPEED", 0.7)]

    r.client.inbox.clear()
    r.client.send(mavlink.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 5.0, 9))
    r.client.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OBL_RC_ACT", int_to_wire(4), 6))
    r.client.send(mavlink.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 99.0, 9))   # out of range
    r.step(0.01)
    echoes = r.client.of("PARAM_VALUE")
    assert [e.param_id for e in echoes] == ["MIS_TAKEOFF_ALT", "COM_OBL_RC_ACT", "COM_OF_LOSS_T"]
    assert echoes[0].param_value == 5.0 and r.params.get("MIS_TAKEOFF_ALT") == 5.0
    assert wire_to_int(echoes[1].param_value) == 4 and r.params.get("COM_OBL_RC_ACT") == 4
    assert echoes[2].param_value == 1.0 and r.params.get("COM_OF_LOSS_T") == 1.0
    assert r.ep.stats.params_rejected == 2          # unknown read + out of range


# -- mission / FTP / timesync / ping -------------------------------------------------------------------

def test_mission_ftp_timesync_ping() -> None:
    r = Rig(boot_time_s=0.0, t0=2.0)
    r.step(0.01)
    for mt in (0, 1, 2):
        r.client.send(mavlink.MAVLink_mission_request_list_message(1, 1, mt))
    req = bytearray(251)
    struct.pack_into("<HBBBBBBI", req, 0, 41, 0, 4, 20, 0, 0, 0, 0)   # OpenFileRO
    req[12:12 + 20] = b"@PARAM/param.pck?wit"
    r.client.send(mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, list(req)))
    r.client.send(mavlink.MAVLink_timesync_message(0, 123456789))
    r.client.send(mavlink.MAVLink_timesync_message(777, 888))           # a reply: ignored
    r.client.send(mavlink.MAVLink_ping_message(42, 7, 0, 0))
    r.step(0.01)
    counts = r.client.of("MISSION_COUNT")
    assert [(m.count, m.mission_type, m.target_system) for m in counts] == [
        (0, 0, 255), (0, 1, 255), (0, 2, 255)]
    ftp = r.client.of("FILE_TRANSFER_PROTOCOL")[0]
    p = bytes(ftp.payload)
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", p, 0)
    assert (seq, opcode, size, req_opcode, p[12]) == (42, 129, 1, 4, 10)
    assert ftp.target_system == 255 and ftp.target_component == 190
    replies = [m for m in r.client.of("TIMESYNC") if m.tc1 != 0]
    assert len(replies) == 1 and replies[0].ts1 == 123456789 and replies[0].tc1 == 2_010_000_000
    ping = r.client.of("PING")[0]
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (42, 7, 255, 190)


# -- robustness ------------------------------------------------------------------------------------------

def test_fuzz_garbage_truncated_bad_crc() -> None:
    r = Rig()
    r.step(0.01)
    rng = random.Random(1234)
    good = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(
        mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))
    setpoint = bytes(mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, 1, 0, NAN, math.inf, 1e30, -1e38, 0, 0, 0, 0, 0, 0, 0).pack(
        mavlink.MAVLink(None, srcSystem=255, srcComponent=190)))
    n_hb = 0
    for i in range(4000):
        kind = i % 8
        if kind == 0:
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300)))
        elif kind == 1:
            data = b"\xfd" + bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 280)))
        elif kind == 2:
            data = good[: rng.randint(1, len(good) - 1)]            # truncated
        elif kind == 3:
            b = bytearray(good)
            b[-1] ^= 0xFF                                           # bad CRC
            data = bytes(b)
        elif kind == 4:
            b = bytearray(good)
            b[rng.randint(10, len(b) - 3)] ^= 1 << rng.randint(0, 7)  # payload bit flip
            data = bytes(b)
        elif kind == 5:
            data = good + bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 40)))
            n_hb += 1
        elif kind == 6:
            data = b"\xfe" + bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 270)))   # MAVLink 1 junk
        else:
            data = setpoint
        r.client.send_raw(data)
        if i % 200 == 0:
            r.step(0.01)
    r.step(0.01)
    st = r.ep.stats
    assert st.rx_malformed > 1000
    assert st.rx_heartbeats >= n_hb
    assert st.handler_errors == 0
    assert r.cmdr._offboard_sp is None or all(
        not math.isfinite(v) or abs(v) <= 1e4 for v in r.cmdr._offboard_sp.position_ned_m)
    r.client.command(400, 1)                   # still alive and answering
    r.step(0.02)
    assert r.client.acks(400)[-1].result == 0


def test_unknown_message_id_counted() -> None:
    r = Rig()
    r.step(0.01)
    frame = bytearray(bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(
        mavlink.MAVLink(None, srcSystem=255, srcComponent=190))))
    frame[7:10] = (60001).to_bytes(3, "little")     # msgid nobody knows
    r.client.send_raw(bytes(frame))
    r.step(0.01)
    assert r.ep.stats.rx_unknown == 1 and r.ep.stats.handler_errors == 0


# -- platform radio ---------------------------------------------------------------------------------------

def test_platform_radio_follow_target() -> None:
    a, b = MemoryTransport.pair()
    radio = PlatformRadio(a)
    client = Client(b)
    radio.poll(10.0)
    assert radio.send_dgps(10.05, 10.0, (5.0, 6.0, -1.5), (4.0, 0.5, 0.0), HOME)
    assert not radio.send_dgps(10.1, 10.05, (NAN, 6.0, -1.5), (4.0, 0.5, 0.0), HOME)
    radio.poll(11.0)
    msgs = client.drain()
    hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
    assert len(hbs) == 2
    assert hbs[0].type == mavlink.MAV_TYPE_GROUND_ROVER and hbs[0].autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert hbs[0].get_srcSystem() == 200 and hbs[0].get_srcComponent() == 158
    ft = [m for m in msgs if m.get_type() == "FOLLOW_TARGET"]
    assert len(ft) == 1
    f = ft[0]
    lat, lon, alt = ned_to_geodetic((5.0, 6.0, -1.5), *HOME)
    assert f.timestamp == 10000 and f.est_capabilities == 3
    assert f.lat == round(lat * 1e7) and f.lon == round(lon * 1e7) and f.alt == pytest.approx(alt)
    assert list(f.vel) == pytest.approx([4.0, 0.5, 0.0])
    assert all(math.isnan(x) for x in f.acc) and all(math.isnan(x) for x in f.attitude_q)


def test_long_statustext_is_chunked() -> None:
    r = Rig()
    r.step(0.01)
    r.client.inbox.clear()
    text = "x" * 60 + "END"
    r.ep.send_statustext(text)
    r.step(0.01)
    chunks = r.client.of("STATUSTEXT")
    assert [c.chunk_seq for c in chunks] == [0, 1] and chunks[0].id == chunks[1].id != 0
    assert "".join(c.text for c in chunks) == text


# -- UDP transport (in-process, ephemeral ports) -------------------------------------------------------

def _udp_pair():
    import socket

    from companion.common.clock import SimClock
    from sitl.mavlink.transport import UdpTransport

    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    clock = SimClock()
    t = UdpTransport("127.0.0.1", 0, "127.0.0.1", peer.getsockname()[1], clock=clock)
    return t, peer, clock


def test_udp_transport_sends_first_and_latches_partner() -> None:
    import socket
    import time

    t, peer, _ = _udp_pair()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    other.settimeout(2.0)
    try:
        t.send(b"hello")                                      # PX4 sends first, to the configured remote
        assert peer.recvfrom(100)[0] == b"hello"
        other.sendto(b"from-other", t.local_address)          # first datagram latches its source
        deadline = time.monotonic() + 2.0
        got: list[bytes] = []
        while not got and time.monotonic() < deadline:
            got = t.recv()
        assert got == [b"from-other"] and t.latched and t.partner == other.getsockname()
        t.send(b"reply")
        assert other.recvfrom(100)[0] == b"reply"
    finally:
        t.close()
        peer.close()
        other.close()


def test_udp_transport_survives_connection_refused() -> None:
    t, peer, _ = _udp_pair()
    port = peer.getsockname()[1]
    peer.close()                                              # nobody listens there any more
    try:
        for _ in range(50):
            t.send(b"x" * 100)
            assert t.recv() == []
        assert t.stats.tx_datagrams + t.stats.tx_errors == 50
        assert t.partner == ("127.0.0.1", port)
    finally:
        t.close()


def _send_and_poll(t, s, data: bytes) -> list[bytes]:
    import time

    n0 = t.stats.rx_datagrams
    s.sendto(data, t.local_address)
    deadline = time.monotonic() + 1.0
    got: list[bytes] = []
    while t.stats.rx_datagrams == n0 and time.monotonic() < deadline:
        got = t.recv()
    return got


def test_udp_transport_non_localhost_partner_latches_after_3_s() -> None:
    import socket

    from companion.common.clock import SimClock
    from sitl.mavlink.transport import UdpTransport

    clock = SimClock()
    t = UdpTransport("127.0.0.1", 0, "192.0.2.1", 9, clock=clock)    # TEST-NET remote: never reached
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert _send_and_poll(t, s, b"early") == [] and not t.latched
        assert t.stats.rx_ignored_unlatched == 1
        clock.advance(3.5)
        assert _send_and_poll(t, s, b"late") == [b"late"] and t.latched
    finally:
        t.close()
        s.close()
