"""Commander (modes, arming, offboard rules, failsafes), land detector and parameter store."""

from __future__ import annotations

import math

import pytest

from sitl.autopilot.commander import (
    Commander,
    FlightMode,
    Health,
    LandedState,
    MavResult,
    SystemStatus,
    decode_custom_mode,
    encode_custom_mode,
)
from sitl.autopilot.land_detector import LandDetector
from sitl.autopilot.params import (
    ParamStore,
    ParamType,
    ParamValueError,
    UnknownParamError,
    int_to_wire,
    wire_to_int,
)
from sitl.types import EstimatedState, TrajectorySetpoint

DT = 0.02


def est_at(t: float, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), h: float | None = None) -> EstimatedState:
    return EstimatedState(time_s=t, position_ned_m=tuple(pos), velocity_ned_m_s=tuple(vel),
                          attitude_q=(1.0, 0.0, 0.0, 0.0), angular_velocity_frd_rad_s=(0.0, 0.0, 0.0),
                          height_above_surface_m=-pos[2] if h is None else h)


class PointMass:
    """Kinematic stand-in: tracks position (P with velocity feed-forward) or velocity setpoints."""

    def __init__(self, pos=(0.0, 0.0, 0.0), vel=(0.0, 0.0, 0.0), ground_z: float = 0.0) -> None:
        self.p = list(pos)
        self.v = list(vel)
        self.ground_z = ground_z

    def step(self, sp: TrajectorySetpoint | None, dt: float) -> None:
        for i in range(3):
            if sp is None:
                target_v = 0.0 if self.p[2] >= self.ground_z else self.v[i]
                if i == 2 and self.p[2] < self.ground_z:
                    target_v = self.v[2] + 9.8 * dt
            else:
                ps, vs = sp.position_ned_m[i], sp.velocity_ned_m_s[i]
                target_v = vs if math.isfinite(vs) else 0.0
                if math.isfinite(ps):
                    target_v += 3.0 * (ps - self.p[i])
            self.v[i] += max(-8.0 * dt, min(8.0 * dt, target_v - self.v[i]))
            self.p[i] += self.v[i] * dt
        if self.p[2] > self.ground_z:   # ground contact
            self.p[2] = self.ground_z
            self.v[2] = min(self.v[2], 0.0)
            if sp is None or self.v[2] == 0.0:
                self.v[0] = self.v[1] = 0.0 if sp is None else self.v[0]

    def est(self, t: float) -> EstimatedState:
        return est_at(t, self.p, self.v, h=self.ground_z - self.p[2])


class Sim:
    def __init__(self, params: ParamStore | None = None, **kw) -> None:
        self.params = params or ParamStore()
        self.c = Commander(self.params)
        self.v = PointMass(**kw)
        self.t = 0.0
        self.sp: TrajectorySetpoint | None = None

    def run(self, duration: float, stream: TrajectorySetpoint | None = None, stream_hz: float = 20.0,
            until=None) -> None:
        t_end = self.t + duration
        next_sp = self.t
        while self.t < t_end - 1e-9:
            if stream is not None and self.t >= next_sp - 1e-9:
                self.c.offboard_setpoint(self.t, stream)
                next_sp += 1.0 / stream_hz
            self.sp = self.c.update(self.t, self.v.est(self.t))
            self.v.step(self.sp, DT)
            self.t = round(self.t + DT, 9)
            if until is not None and until(self):
                return

    def takeoff_to_loiter(self) -> None:
        self.run(0.2)
        assert self.c.arm(self.t)[0] is MavResult.ACCEPTED
        assert self.c.takeoff(self.t)[0] is MavResult.ACCEPTED
        self.run(8.0, until=lambda s: s.c.mode is FlightMode.AUTO_LOITER)
        assert self.c.mode is FlightMode.AUTO_LOITER


# -- custom mode ------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode, custom", [
    (FlightMode.MANUAL, 65536), (FlightMode.POSCTL, 196608), (FlightMode.OFFBOARD, 393216),
    (FlightMode.AUTO_TAKEOFF, 33816576), (FlightMode.AUTO_LOITER, 50593792), (FlightMode.AUTO_RTL, 84148224),
    (FlightMode.AUTO_LAND, 100925440),
])
def test_custom_mode_values(mode: FlightMode, custom: int) -> None:
    assert mode.custom_mode == custom
    assert FlightMode.from_custom_mode(custom) is mode
    assert encode_custom_mode(*decode_custom_mode(custom)) == custom


def test_unknown_custom_modes() -> None:
    assert FlightMode.from_main_sub(2, 0) is None          # ALTCTL not implemented
    assert FlightMode.from_main_sub(4, 4) is None          # AUTO.MISSION
    assert FlightMode.from_main_sub(3, 7) is FlightMode.POSCTL   # sub ignored outside AUTO


# -- arming ------------------------------------------------------------------------------------------

def _prep_offboard_then_silence(c: Commander) -> None:
    for i in range(30):
        c.offboard_setpoint(i * 0.05, TrajectorySetpoint(position_ned_m=(0.0, 0.0, -1.0)))
    assert c.set_mode(1.5, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED


@pytest.mark.parametrize("case, prep, force, expected, reason_part", [
    ("healthy", None, False, MavResult.ACCEPTED, "armed"),
    ("estimator", lambda c: c.set_health(Health(estimator_ok=False)), False, MavResult.TEMPORARILY_REJECTED,
     "estimator"),
    ("gps", lambda c: c.set_health(Health(gps_ok=False)), False, MavResult.TEMPORARILY_REJECTED, "GPS"),
    ("gps_forced", lambda c: c.set_health(Health(gps_ok=False)), True, MavResult.ACCEPTED, "armed"),
    ("already", lambda c: c.arm(9.0), False, MavResult.ACCEPTED, "already armed"),
    ("land_mode", lambda c: c.land(9.0), False, MavResult.TEMPORARILY_REJECTED, "AUTO.LAND"),
    ("offboard_no_stream", _prep_offboard_then_silence, False, MavResult.TEMPORARILY_REJECTED, "offboard"),
    ("not_landed", lambda c: c.land_detector.reset(landed=False), False, MavResult.TEMPORARILY_REJECTED,
     "not landed"),
])
def test_arming_checks(case, prep, force, expected, reason_part) -> None:
    c = Commander(ParamStore())
    c.update(0.0, est_at(0.0))
    if prep is not None:
        prep(c)
    result, reason = c.arm(10.0, force=force)
    assert result is expected, (case, reason)
    assert reason_part in reason
    assert c.armed == (expected is MavResult.ACCEPTED)


def test_arm_in_offboard_with_active_stream() -> None:
    c = Commander(ParamStore())
    for i in range(30):
        c.offboard_setpoint(i * 0.05, TrajectorySetpoint(velocity_ned_m_s=(0.0, 0.0, 0.0)))
        c.update(i * 0.05, est_at(i * 0.05))
    assert c.set_mode(1.45, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED
    assert c.arm(1.45)[0] is MavResult.ACCEPTED
    assert c.system_status is SystemStatus.ACTIVE
    assert c.armed and c.mode is FlightMode.OFFBOARD


# -- offboard entry ------------------------------------------------------------------------------------
# PX4's OffboardChecks: the last setpoint younger than COM_OF_LOSS_T, the estimate its kinds need valid

POS_SP = TrajectorySetpoint(position_ned_m=(0.0, 0.0, -2.0))
VEL_SP = TrajectorySetpoint(velocity_ned_m_s=(1.0, 0.0, 0.0))
ACC_SP = TrajectorySetpoint(acceleration_ned_m_s2=(0.0, 0.5, 0.0))


def test_a_single_recent_setpoint_is_enough_for_offboard() -> None:
    c = Commander(ParamStore())
    assert c.offboard_setpoint(3.0, POS_SP)
    result, reason = c.set_mode(3.0, FlightMode.OFFBOARD)         # same instant: no history needed
    assert result is MavResult.ACCEPTED, reason
    assert c.mode is FlightMode.OFFBOARD
    c2 = Commander(ParamStore())
    c2.offboard_setpoint(3.0, POS_SP)
    assert c2.set_mode(3.99, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED   # 0.99 s < COM_OF_LOSS_T


@pytest.mark.parametrize("loss_t, age, expected", [
    (1.0, 0.999, MavResult.ACCEPTED),
    (1.0, 1.0, MavResult.TEMPORARILY_REJECTED),        # PX4: recent only while now < t + COM_OF_LOSS_T
    (1.0, 1.5, MavResult.TEMPORARILY_REJECTED),
    (0.3, 0.35, MavResult.TEMPORARILY_REJECTED),       # the parameter, not a constant
    (5.0, 4.0, MavResult.ACCEPTED),
])
def test_an_old_setpoint_is_not_enough(loss_t: float, age: float, expected: MavResult) -> None:
    c = Commander(ParamStore(overrides={"COM_OF_LOSS_T": loss_t}))
    c.offboard_setpoint(10.0, POS_SP)
    result, reason = c.set_mode(10.0 + age, FlightMode.OFFBOARD)
    assert result is expected, reason
    assert (c.mode is FlightMode.OFFBOARD) == (expected is MavResult.ACCEPTED)
    if expected is not MavResult.ACCEPTED:
        assert "COM_OF_LOSS_T" in reason


def test_no_setpoint_at_all_is_refused() -> None:
    result, reason = Commander(ParamStore()).set_mode(5.0, FlightMode.OFFBOARD)
    assert result is MavResult.TEMPORARILY_REJECTED and "no offboard setpoint" in reason


@pytest.mark.parametrize("health, sp, expected, why", [
    (Health(gps_ok=False), POS_SP, MavResult.TEMPORARILY_REJECTED, "local position"),
    (Health(gps_ok=False), VEL_SP, MavResult.TEMPORARILY_REJECTED, "local velocity"),
    (Health(gps_ok=False), ACC_SP, MavResult.ACCEPTED, ""),         # acceleration needs the attitude only
    (Health(estimator_ok=False), ACC_SP, MavResult.TEMPORARILY_REJECTED, "attitude"),
    (Health(), POS_SP, MavResult.ACCEPTED, ""),
])
def test_a_setpoint_kind_whose_estimate_is_invalid_is_refused(health, sp, expected, why) -> None:
    c = Commander(ParamStore())
    c.set_health(health)
    c.offboard_setpoint(1.0, sp)
    result, reason = c.set_mode(1.0, FlightMode.OFFBOARD)
    assert result is expected, reason
    assert why in reason


def test_the_last_setpoint_decides_the_kinds() -> None:
    """A velocity setpoint after a position one: only the velocity's estimate is checked (PX4 keeps the
    last offboard_control_mode)."""
    c = Commander(ParamStore())
    c.set_health(Health(gps_ok=False))
    c.offboard_setpoint(1.0, POS_SP)
    c.offboard_setpoint(1.02, ACC_SP)
    assert c.set_mode(1.02, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED


def test_all_nan_setpoints_are_not_proof_of_life() -> None:
    c = Commander(ParamStore())
    for i in range(40):
        assert not c.offboard_setpoint(i * 0.05, TrajectorySetpoint(yaw_rad=0.3))
    assert not c.offboard_available(2.0)[0]
    assert c.set_mode(2.0, FlightMode.OFFBOARD)[0] is MavResult.TEMPORARILY_REJECTED


def test_arming_in_offboard_follows_the_same_rule() -> None:
    c = Commander(ParamStore())
    c.update(0.0, est_at(0.0))
    c.offboard_setpoint(1.0, POS_SP)
    assert c.set_mode(1.0, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED
    result, reason = c.arm(2.5)                        # the setpoint is 1.5 s old now
    assert result is MavResult.TEMPORARILY_REJECTED and "no offboard signal" in reason
    c.offboard_setpoint(2.6, POS_SP)
    assert c.arm(2.6)[0] is MavResult.ACCEPTED          # one fresh setpoint again
    assert c.disarm(2.7)[0] is MavResult.ACCEPTED
    c.set_health(Health(gps_ok=False))
    c.offboard_setpoint(2.8, POS_SP)
    result, reason = c.arm(2.8, force=True)             # force skips the health checks, not the mode's rule
    assert result is MavResult.TEMPORARILY_REJECTED and "local position" in reason


# -- takeoff, land, disarm ---------------------------------------------------------------------------------

def test_takeoff_then_loiter_at_takeoff_altitude() -> None:
    s = Sim()
    s.run(0.2)
    assert s.c.landed_state is LandedState.ON_GROUND
    s.c.arm(s.t)
    s.c.takeoff(s.t)
    s.run(0.5)
    assert s.c.landed_state is LandedState.TAKEOFF
    vz_max = 0.0
    while s.c.mode is FlightMode.AUTO_TAKEOFF and s.t < 10.0:
        s.run(DT)
        vz_max = min(vz_max, s.sp.velocity_ned_m_s[2] if s.sp else 0.0)
    assert s.c.mode is FlightMode.AUTO_LOITER
    assert vz_max == pytest.approx(-1.5, abs=1e-6)            # MPC_TKO_SPEED
    assert s.c.mode_changes[-1].reason == "takeoff complete"
    s.run(3.0)
    assert s.v.p[2] == pytest.approx(-2.5, abs=0.05)          # MIS_TAKEOFF_ALT
    assert s.c.landed_state is LandedState.IN_AIR
    assert not s.c.landed


def test_takeoff_altitude_argument_and_param() -> None:
    s = Sim(ParamStore(overrides={"MIS_TAKEOFF_ALT": 4.0}))
    s.run(0.1)
    s.c.arm(s.t)
    s.c.takeoff(s.t)
    s.run(10.0, until=lambda s: s.c.mode is FlightMode.AUTO_LOITER)
    s.run(2.0)
    assert s.v.p[2] == pytest.approx(-4.0, abs=0.05)
    assert Commander(ParamStore()).takeoff(0.0, -3.0)[0] is MavResult.DENIED


def test_land_landed_auto_disarm() -> None:
    s = Sim()
    s.takeoff_to_loiter()
    s.run(1.0)
    assert s.c.land(s.t)[0] is MavResult.ACCEPTED
    s.run(0.5)
    assert s.c.landed_state is LandedState.LANDING
    assert s.sp.velocity_ned_m_s[2] == pytest.approx(0.7)       # MPC_LAND_SPEED
    assert math.isnan(s.sp.position_ned_m[2])
    s.run(10.0, until=lambda s: s.c.landed)
    assert s.c.landed and s.c.armed
    t_landed = s.t
    assert s.c.landed_state is LandedState.ON_GROUND
    s.run(5.0, until=lambda s: not s.c.armed)
    assert not s.c.armed
    assert s.t - t_landed == pytest.approx(2.0, abs=0.05)      # COM_DISARM_LAND
    assert "auto-disarm" in s.c.arming_changes[-1].reason
    assert s.sp is None
    assert s.c.system_status is SystemStatus.STANDBY


def test_disarm_in_air_denied_unless_forced() -> None:
    s = Sim()
    s.takeoff_to_loiter()
    result, reason = s.c.disarm(s.t)
    assert result is MavResult.TEMPORARILY_REJECTED and "not landed" in reason
    assert s.c.armed
    assert s.c.disarm(s.t, force=True)[0] is MavResult.ACCEPTED
    assert not s.c.armed


def test_disarm_on_ground_and_idempotent() -> None:
    c = Commander(ParamStore())
    c.update(0.0, est_at(0.0))
    c.arm(0.0)
    assert c.disarm(0.1)[0] is MavResult.ACCEPTED
    assert c.disarm(0.2) == (MavResult.ACCEPTED, "already disarmed")


# -- offboard loss failsafe -----------------------------------------------------------------------------

def _enter_offboard(s: Sim, target=(0.0, 0.0, -3.0)) -> TrajectorySetpoint:
    sp = TrajectorySetpoint(position_ned_m=target)
    s.run(1.5, stream=sp)
    s.c.offboard_setpoint(s.t, sp)
    assert s.c.set_mode(s.t, FlightMode.OFFBOARD)[0] is MavResult.ACCEPTED
    s.run(2.0, stream=sp)
    return sp


def test_offboard_tracks_setpoint() -> None:
    s = Sim()
    s.takeoff_to_loiter()
    _enter_offboard(s, (2.0, 1.0, -3.0))
    s.run(3.0, stream=TrajectorySetpoint(position_ned_m=(2.0, 1.0, -3.0)))
    assert s.v.p == pytest.approx([2.0, 1.0, -3.0], abs=0.05)
    assert s.c.mode is FlightMode.OFFBOARD and not s.c.failsafe


def test_offboard_loss_hold_then_land() -> None:
    s = Sim()
    s.takeoff_to_loiter()
    _enter_offboard(s)
    t_stop = s.t
    s.run(5.0, until=lambda s: s.c.mode is not FlightMode.OFFBOARD)
    assert s.c.mode is FlightMode.AUTO_LOITER
    assert s.c.failsafe and s.c.system_status is SystemStatus.CRITICAL
    assert s.t - t_stop == pytest.approx(1.0, abs=2 * DT + 0.05)   # COM_OF_LOSS_T (+ stream period)
    ch = s.c.mode_changes[-1]
    assert ch.failsafe and "offboard" in ch.reason and ch.previous is FlightMode.OFFBOARD
    t_hold = s.t
    # setpoints coming back do not leave the failsafe by themselves
    s.run(12.0, stream=TrajectorySetpoint(position_ned_m=(0.0, 0.0, -3.0)),
          until=lambda s: s.c.mode is FlightMode.AUTO_LAND)
    assert s.c.mode is FlightMode.AUTO_LAND
    assert s.t - t_hold == pytest.approx(10.0, abs=2 * DT)            # COM_OBL_LAND_T
    assert "Hold" in s.c.mode_changes[-1].reason
    s.run(15.0, until=lambda s: not s.c.armed)
    assert not s.c.armed and s.c.landed


def test_offboard_loss_new_command_cancels_land_timer() -> None:
    s = Sim()
    s.takeoff_to_loiter()
    _enter_offboard(s)
    s.run(5.0, until=lambda s: s.c.failsafe)
    s.run(3.0)
    assert s.c.set_mode(s.t, FlightMode.AUTO_LOITER)[0] is MavResult.ACCEPTED
    assert not s.c.failsafe and s.c.system_status is SystemStatus.ACTIVE
    s.run(12.0)
    assert s.c.mode is FlightMode.AUTO_LOITER


def test_offboard_signal_lost_by_an_invalid_estimate_is_the_same_failsafe() -> None:
    """PX4 raises offboard_control_signal_lost also when the setpoint's estimate turns invalid."""
    s = Sim()
    s.takeoff_to_loiter()
    sp = _enter_offboard(s)
    s.c.set_health(Health(gps_ok=False, detail="GPS lost"))
    s.run(0.1, stream=sp)
    assert s.c.mode is FlightMode.AUTO_LOITER and s.c.failsafe
    assert "local position" in s.c.mode_changes[-1].reason


@pytest.mark.parametrize("action, expected", [(5, FlightMode.AUTO_LOITER), (4, FlightMode.AUTO_LAND),
                                              (0, FlightMode.POSCTL), (3, FlightMode.AUTO_RTL)])
def test_offboard_loss_action_param(action, expected) -> None:
    s = Sim(ParamStore(overrides={"COM_OBL_RC_ACT": action, "COM_OF_LOSS_T": 0.5}))
    s.takeoff_to_loiter()
    _enter_offboard(s)
    t_stop = s.t
    s.run(3.0, until=lambda s: s.c.mode is not FlightMode.OFFBOARD)
    assert s.c.mode is expected
    assert s.t - t_stop == pytest.approx(0.5, abs=0.1)


def test_rtl_returns_home_and_lands() -> None:
    s = Sim()
    s.takeoff_to_loiter()
    _enter_offboard(s, (12.0, -5.0, -4.0))
    s.run(6.0, stream=TrajectorySetpoint(position_ned_m=(12.0, -5.0, -4.0)))
    assert s.c.set_mode(s.t, FlightMode.AUTO_RTL)[0] is MavResult.ACCEPTED
    z_min = 0.0
    while s.c.armed and s.t < 60.0:
        s.run(DT)
        z_min = min(z_min, s.v.p[2])
    assert not s.c.armed
    assert z_min == pytest.approx(-10.0, abs=0.3)           # RTL_RETURN_ALT
    assert math.hypot(s.v.p[0], s.v.p[1]) < 0.3


# -- hold / braking / airborne start -------------------------------------------------------------------

def test_hold_brakes_smoothly_to_stop_point() -> None:
    params = ParamStore()
    c = Commander(params)
    c.start_airborne(0.0, est_at(0.0, (0.0, 0.0, -5.0), (6.0, 0.0, 0.0), h=5.0), (6.0, 0.0, 0.0))
    sp = c.update(0.0, est_at(0.0, (0.0, 0.0, -5.0), (6.0, 0.0, 0.0), h=5.0))
    assert c.armed and c.mode is FlightMode.POSCTL
    assert sp.velocity_ned_m_s[0] == pytest.approx(6.0) and sp.position_ned_m[2] == pytest.approx(-5.0)
    assert math.isnan(sp.position_ned_m[0])
    c.set_mode(1.0, FlightMode.AUTO_LOITER)
    prev = None
    x_stop = 6.0 * (6.0 / params.get_float("MPC_ACC_HOR")) / 2.0
    for k in range(200):
        t = 1.0 + k * 0.02
        # pretend the vehicle follows the setpoint perfectly
        pos = prev.position_ned_m if prev else (0.0, 0.0, -5.0)
        vel = prev.velocity_ned_m_s if prev else (6.0, 0.0, 0.0)
        sp = c.update(t, est_at(t, pos, vel, h=5.0))
        if prev is not None:
            assert abs(sp.velocity_ned_m_s[0] - prev.velocity_ned_m_s[0]) <= 3.0 * 0.02 + 1e-9
            assert abs(sp.position_ned_m[0] - prev.position_ned_m[0]) <= 6.0 * 0.02 + 1e-9
        prev = sp
    assert sp.position_ned_m[0] == pytest.approx(x_stop, abs=1e-6)
    assert sp.velocity_ned_m_s[0] == pytest.approx(0.0)


def test_airborne_start_arming_state() -> None:
    c = Commander(ParamStore())
    e = est_at(0.0, (0.0, 0.0, -8.0), (3.0, 1.0, 0.0), h=8.0)
    c.start_airborne(0.0, e, (3.0, 1.0, 0.0))
    assert c.armed and c.landed_state is LandedState.IN_AIR
    assert c.mode_changes[-1].reason.startswith("airborne start")
    sp = c.update(0.02, e)
    assert sp.velocity_ned_m_s[:2] == (3.0, 1.0)


# -- land detector --------------------------------------------------------------------------------------

def _detect(samples, climb=False) -> list[bool]:
    d = LandDetector(landed=False)
    return [d.update(t, e, climb) for t, e in samples]


def test_land_detector_ground_descent() -> None:
    samples = []
    z = -2.0
    for k in range(400):
        t = k * 0.01
        z = min(0.0, z + 0.7 * 0.01)
        samples.append((t, est_at(t, (0, 0, z), (0, 0, 0.7 if z < 0 else 0.0))))
    out = _detect(samples)
    t_touch = next(t for t, e in samples if e.position_ned_m[2] >= 0.0)
    first = next(t for (t, _), landed in zip(samples, out, strict=True) if landed)
    assert 0.3 <= first - t_touch <= 0.6


def test_land_detector_moving_roof_latched() -> None:
    samples = [(k * 0.01, est_at(k * 0.01, (8.0 * k * 0.01, 0.0, -1.5 + 0.001 * math.sin(k)), (8.0, 0.0, 0.0),
                                 h=0.04 + 0.002 * math.sin(0.7 * k))) for k in range(100)]
    out = _detect(samples)
    assert out[-1] and not out[20]


@pytest.mark.parametrize("h, climb, expected", [
    (0.5, False, False),     # hovering low
    (0.06, True, False),     # on the surface but climb intended (takeoff)
    (0.06, False, True),
])
def test_land_detector_table(h, climb, expected) -> None:
    samples = [(k * 0.01, est_at(k * 0.01, (0, 0, -h), h=h)) for k in range(100)]
    assert _detect(samples, climb)[-1] is expected


def test_land_detector_fast_descent_through_band_not_landed() -> None:
    # passing the 0.12 m band at 1 m/s is not a landing (rate too high)
    samples = [(k * 0.01, est_at(k * 0.01, h=max(0.5 - 1.0 * k * 0.01, 0.0))) for k in range(45)]
    assert not any(_detect(samples))


def test_land_detector_radar_nan_falls_back_to_altitude() -> None:
    samples = [(k * 0.01, est_at(k * 0.01, (0, 0, 0.0), h=math.nan)) for k in range(100)]
    assert _detect(samples)[-1]


def test_land_detector_takeoff_hysteresis() -> None:
    d = LandDetector()
    assert d.update(0.0, est_at(0.0, h=0.15))
    assert not d.update(0.1, est_at(0.1, h=0.25))


# -- params ---------------------------------------------------------------------------------------------

def test_params_defaults_types_and_validation() -> None:
    p = ParamStore()
    assert p.get("COM_OF_LOSS_T") == 1.0 and p.definition("COM_OF_LOSS_T").type is ParamType.REAL32
    assert p.get("COM_OBL_RC_ACT") == 5 and isinstance(p.get("COM_OBL_RC_ACT"), int)
    assert p.get("MIS_TAKEOFF_ALT") == 2.5 and p.get("MPC_TKO_SPEED") == 1.5
    assert p.get("MPC_LAND_SPEED") == 0.7 and p.get("COM_DISARM_LAND") == 2.0
    assert p.get("COM_OBL_LAND_T") == 10
    assert p.get("MPC_TILTMAX_AIR") == 35.0 and p.get("MAV_SYS_ID") == 1
    with pytest.raises(ParamValueError):
        p.set("COM_OF_LOSS_T", 61.0)
    with pytest.raises(ParamValueError):
        p.set("COM_OBL_RC_ACT", 2.5)
    with pytest.raises(ParamValueError):
        p.set("MPC_LAND_SPEED", math.nan)
    with pytest.raises(UnknownParamError):
        p.get("NOPE")
    assert p.get("COM_OF_LOSS_T") == 1.0


def test_params_on_change_and_bytewise() -> None:
    p = ParamStore()
    seen = []
    p.on_change(lambda n, v: seen.append((n, v)))
    only = []
    p.on_change(lambda n, v: only.append(v), "MPC_LAND_SPEED")
    p.set("COM_OBL_RC_ACT", 4)
    p.set("COM_OBL_RC_ACT", 4)            # no change, no callback
    p.set("MPC_LAND_SPEED", 0.5)
    assert seen == [("COM_OBL_RC_ACT", 4.0), ("MPC_LAND_SPEED", 0.5)]
    assert only == [0.5]
    wire, ptype = p.to_wire("COM_OBL_RC_ACT")
    assert ptype == 6 and wire_to_int(wire) == 4 and wire != 4.0
    assert p.from_wire("COM_OBL_RC_ACT", int_to_wire(3), 6) == 3.0
    assert p.from_wire("MPC_LAND_SPEED", 0.9, 9) == 0.9
    for v in (0, 1, -1, 12345, -(2**31), 2**31 - 1):
        assert wire_to_int(int_to_wire(v)) == v
