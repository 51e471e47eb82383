"""The guidance's parts on their own (companion/guidance/), and the loop over a fake link (the link protocol,
not the MAVLink class): reach watchdogs, mission inputs, setpoint shaping, the replan start state, the
BEGINNING / ABORT procedures, the factory's choice of source."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace

import numpy as np
import pytest

from companion.common.frames import enu_to_ned
from companion.estimation.platform_kf import PlatformKalmanFilter, PlatformKfConfig, PlatformMeasurement
from companion.guidance import GuidanceConfig, GuidanceKind, GuidanceLog, make_guidance
from companion.guidance.inputs import OperatorRequests, mission_inputs, relative_geometry
from companion.guidance.planning import outruns, replan_start
from companion.guidance.procedures import ABORT_LOITER_AFTER_S, Procedures
from companion.guidance.reach import LANDED_OFF_PLATFORM_S, ReachWatch, on_ground_off_roof, strained
from companion.guidance.shaping import (
    MAX_CORRECTION_M_S,
    SetpointShaper,
    StreamFiller,
    carried_forward,
    within_limits,
)
from companion.guidance.sources import DgpsSource
from companion.guidance.vehicle import MAV_LANDED_STATE_ON_GROUND, tilt_deg, vehicle_enu
from companion.link.protocol import MissionStatus, PlatformFix, VehicleSnapshot
from companion.mission.modes import MissionMode, Reason, Transition
from companion.mpc import Plan, PlatformPrediction

M, R = MissionMode, Reason
CFG = GuidanceConfig()


class FakeLink:
    """The guidance's link protocol in memory: a settable snapshot, queued fixes, recorded commands."""

    def __init__(self, snapshot: VehicleSnapshot | None = None) -> None:
        self.snapshot = snapshot or VehicleSnapshot()
        self.gimbal_status: deque = deque()
        self.fixes: list[PlatformFix] = []
        self.sent: list[tuple] = []
        self.reports: list[MissionStatus] = []

    def poll(self, now_s: float) -> None:
        pass

    def position_time_s(self) -> float:
        return self.snapshot.position_rx_s

    def take_platform_fixes(self) -> list[PlatformFix]:
        out, self.fixes = self.fixes, []
        return out

    def configure_streams(self) -> None:
        self.sent.append(("streams",))

    def arm(self, force: bool = False) -> None:
        self.sent.append(("arm",))

    def disarm(self, force: bool = False) -> None:
        self.sent.append(("disarm",))

    def set_mode(self, name: str) -> None:
        self.sent.append(("mode", name))

    def request_heartbeat(self) -> None:
        self.sent.append(("heartbeat?",))

    def takeoff(self, altitude_m: float = math.nan) -> None:
        self.sent.append(("takeoff", altitude_m))

    def send_setpoint(self, time_boot_ms: int, p: tuple, v: tuple, a: tuple,
                      yaw_rad: float = math.nan) -> bool:
        self.sent.append(("setpoint", p, v, a))
        return True

    def send_gimbal_pitchyaw(self, pitch_rad: float, yaw_rad: float, pitch_rate_rad_s: float = math.nan,
                             yaw_rate_rad_s: float = math.nan) -> None:
        self.sent.append(("gimbal", pitch_rad, yaw_rad))

    def send_landing_target(self, time_usec: int, target_position_ned_m: tuple) -> bool:
        self.sent.append(("landing_target", target_position_ned_m))
        return True

    def report_mission(self, status: MissionStatus) -> None:
        self.reports.append(status)

    def kinds(self) -> list[str]:
        return [s[0] for s in self.sent]


def airborne(**kw: object) -> VehicleSnapshot:
    base = dict(heartbeat_rx_s=0.0, armed=True, flight_mode="AUTO.LOITER", landed_state=2,
                position_ned_m=(0.0, 0.0, -10.0), velocity_ned_m_s=(0.0, 0.0, 0.0), position_rx_s=0.0,
                roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, attitude_rx_s=0.0, time_boot_ms=1000)
    base.update(kw)
    return VehicleSnapshot(**base)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------- vehicle
def test_tilt_is_the_angle_of_the_body_z_axis_and_unknown_without_attitude() -> None:
    assert tilt_deg(0.0, 0.0) == 0.0
    assert tilt_deg(math.radians(30), 0.0) == pytest.approx(30.0)
    assert tilt_deg(math.radians(30), math.radians(30)) == pytest.approx(
        math.degrees(math.acos(math.cos(math.radians(30)) ** 2)))
    assert tilt_deg(math.nan, 0.0) is None


def test_the_radar_gives_the_height_only_over_the_roof_and_near_the_estimate() -> None:
    kf = PlatformKalmanFilter(PlatformKfConfig())
    kf.update(PlatformMeasurement(0.0, (0.0, 0.0, 1.5), (0.0, 0.0, 0.0)))
    # 3.0 m above ground by the autopilot, 1.6 m above a 1.5 m roof by the radar: the radar wins
    snap = airborne(position_ned_m=(0.0, 0.0, -3.0), distance_bottom_m=1.6, position_rx_s=0.0)
    veh = vehicle_enu(snap, kf, CFG)
    assert veh is not None and veh[0][2] == pytest.approx(1.5 + 1.6)
    # away from the roof centre (beyond the footprint) the radar sees something else: ignored
    off = vehicle_enu(replace(snap, position_ned_m=(2.0, 0.0, -3.0)), kf, CFG)
    assert off is not None and off[0][2] == pytest.approx(3.0)
    # disagreeing with the estimate by more than the gate: ignored
    far = vehicle_enu(replace(snap, distance_bottom_m=0.2), kf, CFG)
    assert far is not None and far[0][2] == pytest.approx(3.0)
    assert vehicle_enu(VehicleSnapshot(), kf, CFG) is None


# ---------------------------------------------------------------------------------------------- reach
def test_strain_needs_tilt_low_height_and_distance_together() -> None:
    assert strained(CFG, M.SEARCHING, 31.0, 1.0, 5.0)
    assert not strained(CFG, M.SEARCHING, 29.0, 1.0, 5.0)
    assert not strained(CFG, M.SEARCHING, 31.0, 4.0, 5.0)
    assert not strained(CFG, M.SEARCHING, 31.0, 1.0, 2.0)
    assert not strained(CFG, M.ABORT, 31.0, 1.0, 5.0)
    assert not strained(replace(CFG, kind=GuidanceKind.BASELINE), M.SEARCHING, 31.0, 1.0, 5.0)


def test_max_strain_s_accumulated_makes_the_platform_out_of_reach() -> None:
    log = GuidanceLog()
    w = ReachWatch(CFG, log)
    t = 0.0
    while t < CFG.max_strain_s + 0.05:
        w.watch(t, M.LANDING, 5.0, 1.0, 35.0)
        t += 0.01
    assert w.out_of_reach and w.strain_s >= CFG.max_strain_s
    assert [e for _, e in log.events if e.startswith("platform out of reach")]


def test_searching_too_long_or_not_recaptured_is_out_of_reach() -> None:
    w = ReachWatch(CFG, GuidanceLog())
    w.on_transition(0.0, Transition(M.SEARCHING, 0.0, R.MODULES_READY, M.BEGINNING))
    w.watch(CFG.max_search_s - 0.01, M.SEARCHING, 50.0, 5.0, 5.0)
    assert not w.out_of_reach
    w.watch(CFG.max_search_s, M.SEARCHING, 50.0, 5.0, 5.0)
    assert w.out_of_reach
    w = ReachWatch(CFG, GuidanceLog())
    w.on_transition(10.0, Transition(M.SEARCHING, 10.0, R.PLATFORM_OUT_OF_RANGE, M.LANDING))
    assert w.landing_exits == 1 and not w.out_of_reach
    w.watch(10.0 + CFG.max_recapture_s, M.SEARCHING, 50.0, 5.0, 5.0)
    assert w.out_of_reach


def test_the_platform_getting_away_max_landing_exits_times_is_out_of_reach() -> None:
    w = ReachWatch(CFG, GuidanceLog())
    for k in range(CFG.max_landing_exits):
        assert not w.out_of_reach
        w.on_transition(float(k), Transition(M.SEARCHING, float(k), R.PLATFORM_OUT_OF_RANGE, M.LANDING))
    assert w.out_of_reach
    w.on_transition(9.0, Transition(M.BEGINNING, 9.0, R.LAND_COMMANDED, M.IDLE))
    assert not w.out_of_reach and w.landing_exits == 0


def test_landed_off_the_roof_counts_after_it_is_held() -> None:
    assert on_ground_off_roof(CFG, M.LANDING, True, 5.0)
    assert not on_ground_off_roof(CFG, M.LANDING, True, 0.1)
    assert on_ground_off_roof(CFG, M.SEARCHING, True, None)
    assert not on_ground_off_roof(CFG, M.ABORT, True, 5.0)
    w = ReachWatch(CFG, GuidanceLog())
    assert not w.landed_off_platform(0.0, M.SEARCHING, True, 5.0)
    assert not w.landed_off_platform(LANDED_OFF_PLATFORM_S - 0.01, M.SEARCHING, True, 5.0)
    assert w.landed_off_platform(LANDED_OFF_PLATFORM_S, M.SEARCHING, True, 5.0)
    assert not w.landed_off_platform(LANDED_OFF_PLATFORM_S + 0.1, M.SEARCHING, False, 5.0)   # resets


# ---------------------------------------------------------------------------------------------- inputs
def test_operator_requests_are_taken_once() -> None:
    r = OperatorRequests(land=True)
    assert r.take() == (True, False, False) and r.take() == (False, False, False)


def test_touchdown_is_the_autopilots_landed_state_only_over_the_roof_in_landing() -> None:
    snap = airborne(landed_state=MAV_LANDED_STATE_ON_GROUND, flight_mode="OFFBOARD")

    def inputs(mode: MissionMode, dist: float | None) -> bool:
        return mission_inputs(1.0, snap, mode, (False, False, False), distance_m=dist, height_m=0.0,
                              tilt_deg=0.0, last_platform_update_s=None, landed_off_platform=False,
                              planner_failures=0, platform_reachable=True, gate_expired=False,
                              touchdown_max_offset_m=0.75, extra={}).touchdown_detected
    assert inputs(M.LANDING, 0.5) and not inputs(M.LANDING, 1.0) and not inputs(M.SEARCHING, 0.5)
    assert not inputs(M.LANDING, None)


def test_relative_geometry_needs_both_estimates() -> None:
    kf = PlatformKalmanFilter(PlatformKfConfig())
    kf.update(PlatformMeasurement(0.0, (3.0, 4.0, 1.0), (0.0, 0.0, 0.0)))
    est = kf.predict(0.0)
    assert relative_geometry(((0.0, 0.0, 6.0), (0.0, 0.0, 0.0)), est) == pytest.approx((5.0, 5.0))
    assert relative_geometry(None, est) == (None, None)


# ---------------------------------------------------------------------------------------------- shaping
def test_a_non_finite_or_out_of_limit_setpoint_is_never_sent() -> None:
    sh, link = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne())
    zero = (0.0, 0.0, 0.0)
    sh.send(0.0, ((math.nan, 0.0, 0.0), zero, zero), link)
    assert link.sent == []                             # nothing good to hold yet: nothing sent
    sh.send(0.1, ((1.0, 2.0, 3.0), (1.0, 0.0, 0.0), zero), link)
    sh.send(0.2, ((1.0, 2.0, 3.0), (CFG.max_setpoint_speed_m_s + 1, 0.0, 0.0), zero), link)
    assert link.sent[-1] == ("setpoint", (2.0, 1.0, -3.0), zero, zero)     # the last good position, NED
    assert sh.log.events[-1][1].startswith("setpoint refused")
    assert not within_limits(((0.0,) * 3, zero, (0.0, 0.0, CFG.max_setpoint_accel_m_s2 + 0.1)), 20.0, 8.0)


def test_the_stream_keeps_its_rate() -> None:
    sh = SetpointShaper(CFG, GuidanceLog())
    assert sh.due(0.0)
    sh.send(0.0, ((0.0,) * 3, (0.0,) * 3, (0.0,) * 3), FakeLink(airborne()))
    assert not sh.due(0.5 / CFG.setpoint_rate_hz) and sh.due(1.0 / CFG.setpoint_rate_hz)


def test_the_stream_keeps_its_slot_when_the_loop_ticks_jitter() -> None:
    """A real-time 100 Hz tick wakes a little late, the next one a little less late: the 50 Hz stream must
    not wait for a third tick (it fell to ~35 Hz when a setpoint was due only a whole slot after the last)."""
    sh, link = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne())
    rng = np.random.default_rng(0)
    sent = []
    for i in range(1, 1001):
        t = i / CFG.loop_rate_hz + rng.uniform(0.0, 0.003)
        if sh.due(t):
            sh.send(t, ((0.0,) * 3, (0.0,) * 3, (0.0,) * 3), link)
            sent.append(t)
    assert len(sent) == 500 and np.diff(sent).max() < 0.024


def test_a_slot_the_loop_is_late_for_is_filled_with_its_last_setpoint_carried_forward() -> None:
    """Real time: the autopilot holds the last position setpoint; a vehicle at 11 m/s overflies it by 0.8 m
    in a 70 ms gap. The stream's thread fills the slot with the loop's last setpoint carried to the send
    time, for ``fill_max_s`` at most (then the autopilot holds and its offboard failsafe follows)."""
    sh, link = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne())
    b, period = CFG.budget, 1.0 / CFG.setpoint_rate_hz
    sp = ((1.0, 2.0, 10.0), (11.0, 0.0, -1.0), (-2.0, 0.0, 0.5))
    assert sh.fill(0.0, link) == pytest.approx(period) and link.sent == []     # nothing made yet
    sh.send(0.0, sp, link)
    wait = sh.fill(0.02, link)                           # on time: not filled, told when to look again
    assert len(link.sent) == 1 and wait == pytest.approx(b.fill_after_periods * period - 0.02)
    t = b.fill_after_periods * period
    sh.fill(t, link)
    p, v, a = carried_forward(sp, t)
    assert p[0] == pytest.approx(1.0 + 11.0 * t - t * t) and v[0] == pytest.approx(11.0 - 2.0 * t)
    assert link.sent[-1] == ("setpoint", enu_to_ned(p), enu_to_ned(v), enu_to_ned(a))
    assert sh.log.setpoints[-1].filled and not sh.log.setpoints[0].filled and sh.filled == 1
    assert not sh.due(t + 0.5 * period) and sh.due(t + period)        # the loop's next slot counts from it
    tk, fills = t, 1
    while (tk := tk + b.fill_after_periods * period + 1e-9) <= b.fill_max_s:
        sh.fill(tk, link)
        fills += 1
    n = len(link.sent)
    assert n == 1 + fills == 1 + sh.filled
    assert sh.fill(b.fill_max_s + 0.05, link) == pytest.approx(period) and len(link.sent) == n   # stalled
    sh.send(1.0, sp, link)                               # the loop is back; then stops streaming on purpose
    sh.close_stream()
    sh.fill(1.1, link)
    assert len(link.sent) == n + 1


def test_a_fill_that_would_leave_the_limits_is_not_sent() -> None:
    sh, link = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne())
    top = CFG.max_setpoint_speed_m_s
    sh.send(0.0, ((0.0,) * 3, (top - 0.05, 0.0, 0.0), (CFG.max_setpoint_accel_m_s2 - 0.1, 0.0, 0.0)), link)
    sh.fill(0.1, link)                                   # v + a dt beyond the speed limit
    assert len(link.sent) == 1 and sh.filled == 0


def test_the_stream_thread_fills_a_stalled_loop_and_stops_on_close() -> None:
    """The thread on the wall clock (its timing is the benchmark's; here: it fills, and it stops)."""
    import os
    import threading
    import time

    from companion.common.clock import WallClock

    clock, link = WallClock(), FakeLink(airborne())
    sh = SetpointShaper(CFG, GuidanceLog())
    sh.send(clock.now(), ((0.0, 0.0, 10.0), (5.0, 0.0, 0.0), (0.0,) * 3), link)
    filler = StreamFiller(sh, link, clock)
    try:
        deadline = time.monotonic() + 5.0
        while sh.filled < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sh.filled >= 2
        xs = [s[1][1] for s in link.sent]                # NED east = ENU x: carried forward, increasing
        assert all(b > a for a, b in zip(xs, xs[1:], strict=False))
        # at the budget's nice (CAP_SYS_NICE), or said why not
        nice = os.getpriority(os.PRIO_PROCESS, filler._thread.native_id or 0)
        assert nice == CFG.budget.stream_nice or any("nice -10 not set" in e for _, e in sh.log.events)
    finally:
        filler.close()
    assert not any(t.name == "setpoints" and t.is_alive() for t in threading.enumerate())


def test_an_irregular_stream_turns_velocity_setpoints_on_for_the_hold() -> None:
    """A gap over ``irregular_gap_periods`` (and under a second: longer is a stream starting again) turns
    velocity setpoints on for ``irregular_hold_s``: the plan's velocity plus the gain times its lead on
    the vehicle, position ignored."""
    sh, link = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne(position_rx_s=0.0))
    b, lead = CFG.budget, CFG.setpoint_lead_s
    veh = ((0.0, 0.0, 10.0), (3.0, 0.0, 0.0))
    sp = ((0.5, 0.0, 10.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    sh.send(0.0, sp, link, veh)
    sh.send(0.02, sp, link, veh)
    assert not sh.velocity.active(0.02) and link.sent[-1][1] is not None
    t = 0.02 + b.irregular_gap_periods / CFG.setpoint_rate_hz + 0.001       # a late slot
    sh.send(t, sp, link, veh)
    assert sh.velocity.active(t) and link.sent[-1][1] is None and sh.log.setpoints[-1].by_velocity
    assert any("velocity setpoints" in e for _, e in sh.log.events)
    # the plan carried back by the lead, the vehicle's sample (at 0) forward to now
    lead_m = (0.5 - 3.0 * lead) - (0.0 + 3.0 * t)
    assert link.sent[-1][2][1] == pytest.approx(3.0 + b.velocity_gain_1_s * lead_m)        # NED north = x
    far = ((40.0, 0.0, 10.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    sh.send(t + 0.02, far, link, veh)                   # the correction is capped
    assert link.sent[-1][2][1] == pytest.approx(3.0 + MAX_CORRECTION_M_S)
    end = t + b.irregular_hold_s
    assert sh.velocity.active(end - 0.01) and not sh.velocity.active(end + 0.01)
    sh2, link2 = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne())
    sh2.send(0.0, sp, link2, veh)
    sh2.send(2.0, sp, link2, veh)                       # a stream starting again, not a late slot
    assert not sh2.velocity.active(2.0) and link2.sent[-1][1] is not None


def test_a_lossy_link_turns_velocity_setpoints_on_for_the_hold() -> None:
    """A link losing more than ``irregular_loss_fraction`` of the autopilot's position stream loses
    setpoints too: velocity setpoints for ``irregular_hold_s``, though the stream itself is regular."""
    b = CFG.budget
    veh = ((0.0, 0.0, 10.0), (3.0, 0.0, 0.0))
    sp = ((0.5, 0.0, 10.0), (3.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    sh, link = SetpointShaper(CFG, GuidanceLog()), FakeLink(airborne())
    link.snapshot = replace(link.snapshot, position_loss_fraction=b.irregular_loss_fraction)
    sh.send(0.0, sp, link, veh)
    sh.send(0.02, sp, link, veh)
    assert not sh.velocity.active(0.02) and link.sent[-1][1] is not None      # at the threshold: not yet
    link.snapshot = replace(link.snapshot, position_loss_fraction=0.1)
    sh.send(0.04, sp, link, veh)
    assert sh.velocity.active(0.04) and link.sent[-1][1] is None
    assert any("loses 10 % of the position stream" in e for _, e in sh.log.events)
    link.snapshot = replace(link.snapshot, position_loss_fraction=0.0)
    assert sh.velocity.active(0.04 + b.irregular_hold_s - 0.01)
    assert not sh.velocity.active(0.04 + b.irregular_hold_s + 0.01)
    never = replace(CFG, budget=replace(b, velocity_setpoints="never"))
    sh2, link2 = SetpointShaper(never, GuidanceLog()), FakeLink(airborne(position_loss_fraction=0.5))
    sh2.send(0.0, sp, link2, veh)
    assert not sh2.velocity.active(0.0) and link2.sent[-1][1] is not None


def test_velocity_setpoints_always_or_never() -> None:
    veh = ((0.0, 0.0, 10.0), (0.0, 0.0, 0.0))
    sp = ((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for pol, by_velocity in (("always", True), ("never", False)):
        cfg = replace(CFG, budget=replace(CFG.budget, velocity_setpoints=pol))
        sh, link = SetpointShaper(cfg, GuidanceLog()), FakeLink(airborne())
        for t in (0.0, 0.1, 0.2):                       # 100 ms gaps
            sh.send(t, sp, link, veh)
        assert all((s[1] is None) is by_velocity for s in link.sent), pol
    with pytest.raises(ValueError, match="velocity_setpoints"):
        replace(CFG.budget, velocity_setpoints="sometimes")


def test_the_off_roof_floor_lifts_a_low_setpoint_away_from_the_roof() -> None:
    sh = SetpointShaper(CFG, GuidanceLog())
    pred = PlatformPrediction(0.0, np.array([0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), roof_height_m=1.0)
    low = ((10.0, 0.0, 0.8), (0.0, 0.0, -1.0), (0.0, 0.0, -0.5))
    veh = ((10.0, 0.0, 2.0), (0.0, 0.0, 0.0))
    p, v, a = sh.off_roof_floor(0.0, low, M.SEARCHING, veh, lambda t: pred)
    assert p[2] == pytest.approx(1.0 + CFG.off_roof_floor_m) and v[2] == 0.0 and a[2] == 0.0
    over = ((0.0, 0.0, 0.8), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sh.off_roof_floor(0.0, over, M.SEARCHING, ((0.5, 0.0, 2.0), (0.0,) * 3), lambda t: pred) == over
    assert sh.off_roof_floor(0.0, low, M.ABORT, veh, lambda t: pred) == low


# ---------------------------------------------------------------------------------------------- planning
def _plan() -> Plan:
    t = np.linspace(0.0, 2.0, 21)
    n = t.size
    pos = np.column_stack([t, np.zeros(n), np.full(n, 5.0)])
    vel = np.column_stack([np.ones(n), np.zeros(n), np.zeros(n)])
    return Plan(t0_s=0.0, h_s=0.1, position_m=pos, velocity_m_s=vel, acceleration_m_s2=np.zeros((n, 3)),
                jerk_m_s3=np.zeros((n - 1, 3)))


def test_a_replan_starts_from_the_flown_plan_while_it_is_tracked() -> None:
    plan = _plan()
    near = ((1.05, 0.0, 5.0), (1.0, 0.0, 0.0))
    vk = replan_start(near, plan, 1.0, 0.0, 2.0)
    assert vk.position_m[0] == pytest.approx(1.0)            # the plan's state, not the measured one
    far = ((4.0, 0.0, 5.0), (1.0, 0.0, 0.0))
    vk = replan_start(far, plan, 1.0, 0.1, 2.0)
    assert vk.position_m[0] == pytest.approx(4.0 + 0.1)      # measured, propagated over its age
    vk = replan_start(far, None, 1.0, 0.1, 2.0)
    assert vk.position_m[0] == pytest.approx(4.1) and np.all(vk.acceleration_m_s2 == 0.0)


def test_a_plan_faster_than_the_vehicle_outruns_it() -> None:
    pred = PlatformPrediction(0.0, np.zeros(3), np.array([3.0, 0.0, 0.0]), np.zeros(3), roof_height_m=0.0)
    assert not outruns(_plan(), pred, 15.0, [0, 1])
    assert outruns(_plan(), pred, 0.5, [0, 1])
    fast = PlatformPrediction(0.0, np.zeros(3), np.array([16.0, 0.0, 0.0]), np.zeros(3), roof_height_m=0.0)
    assert outruns(_plan(), fast, 15.0, [0, 1])


# ---------------------------------------------------------------------------------------------- procedures
def test_beginning_arms_takes_off_then_asks_for_offboard_with_its_first_setpoint() -> None:
    pr = Procedures(CFG)
    streamed: list[float] = []

    def stream(t: float, sp: tuple) -> bool:
        streamed.append(t)
        return True
    link = FakeLink(airborne(armed=False, landed_state=MAV_LANDED_STATE_ON_GROUND))
    veh = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    pr.begin(0.0, veh, link, stream)
    assert link.kinds() == ["streams", "arm"]
    link.snapshot = replace(link.snapshot, armed=True)
    pr.begin(0.1, veh, link, stream)
    assert link.kinds()[-1] == "takeoff" and not streamed
    link.snapshot = airborne()
    pr.begin(5.0, veh, link, stream)
    # PX4 accepts OFFBOARD on one recent setpoint: the request goes out right behind the first one
    assert streamed == [5.0] and link.sent[-1] == ("mode", "OFFBOARD")
    t = 5.0
    for _ in range(10):                      # then the mode is polled (PX4's heartbeat is 1 Hz), no repeat
        t += 0.01
        pr.begin(t, veh, link, stream)
    assert link.kinds().count("mode") == 1 and link.kinds().count("heartbeat?") == 2
    t += 0.5
    pr.begin(t, veh, link, stream)
    assert link.kinds().count("mode") == 2   # not OFFBOARD yet: asked again after OFFBOARD_RETRY_S
    link.snapshot = airborne(flight_mode="OFFBOARD")
    n = len(link.sent)
    pr.begin(t + 0.1, veh, link, stream)
    assert link.kinds()[n:] == []            # in OFFBOARD: nothing more to ask


def test_beginning_does_not_ask_for_offboard_before_a_setpoint_went_out() -> None:
    pr = Procedures(CFG)
    link = FakeLink(airborne())
    veh = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    for k in range(20):
        pr.begin(k * 0.01, veh, link, lambda t, sp: False)      # the shaper refused it: none went out
    assert ("mode", "OFFBOARD") not in link.sent
    pr.begin(0.2, veh, link, lambda t, sp: True)
    assert link.sent[-1] == ("mode", "OFFBOARD")


def test_abort_climbs_then_hands_over_to_px4_hold() -> None:
    pr = Procedures(CFG)
    link = FakeLink(airborne(flight_mode="OFFBOARD"))
    veh = ((0.0, 0.0, 10.0), (2.0, 0.0, 0.0))
    refs: list[tuple] = []
    pr.enter_abort(0.0, veh, None)
    t = 0.0
    while t <= ABORT_LOITER_AFTER_S + 0.2:
        pr.abort(t, veh, link, lambda now, sp: refs.append(sp), None)
        t += 0.02
    assert ("mode", "AUTO.LOITER") in link.sent
    assert refs[-1][0][2] > veh[0][2] and refs[-1][0][2] <= veh[0][2] + CFG.abort_climb_m + 1e-6


# ---------------------------------------------------------------------------------------------- the loop
def test_the_loop_flies_on_the_link_protocol_and_the_factory_picks_the_source() -> None:
    link = FakeLink(airborne(flight_mode="AUTO.LOITER"))
    g = make_guidance(CFG, link, 0.0)
    assert isinstance(g.source, DgpsSource) and g.source.vision is None and not g.config.plan_in_thread
    assert make_guidance(CFG, link, 0.0, realtime=True).config.plan_in_thread
    g.request_land()

    def step(t: float) -> None:            # fresh telemetry, a DGPS fix every step; OFFBOARD once asked for
        mode = "OFFBOARD" if ("mode", "OFFBOARD") in link.sent else link.snapshot.flight_mode
        link.snapshot = replace(link.snapshot, flight_mode=mode, position_rx_s=t, attitude_rx_s=t,
                                heartbeat_rx_s=t)
        link.fixes.append(PlatformFix(t, t, (3.0 * t, 20.0, -1.0), (3.0, 0.0, 0.0)))
        g.step(t)

    t = 0.0
    while g.mode is not M.SEARCHING and t < 5.0:
        step(t)
        t += 0.01
    assert g.mode is M.SEARCHING
    assert [tr.mode for tr in g.history] == [M.BEGINNING, M.SEARCHING]
    # the link hears the mode every step and each change once, with its reason (the ground station's view)
    assert [(r.text, r.severity) for r in link.reports if r.text] == [
        ("BEGINNING: land commanded", 5), ("SEARCHING: modules ready", 5)]
    assert link.reports[0].system_status == 4
    for _ in range(20):
        step(t)
        t += 0.01
    assert link.reports[-1] == MissionStatus(4, 2)          # ACTIVE, SEARCHING; nothing more to say
    assert g.log.plans and g.log.plans[0].status == "solved" and g.replanner.plan is not None
    sps = [s for s in link.sent if s[0] == "setpoint"]
    assert len(sps) > 10 and all(math.isfinite(x) for s in sps for x in (*s[1], *s[2], *s[3]))
