"""Decision layer wiring: platform estimate -> mission mode -> plan -> interpolated setpoint.

``Guidance.step(now_s)`` is called by the app loop (lockstep harness or real-time service) at
``GuidanceConfig.loop_rate_hz``; time is always an argument. It drains the MAVLink link, fuses the
platform's DGPS, steps the mission state machine, replans whenever new platform information arrived
(until the planner reports its final approach), and streams SET_POSITION_TARGET_LOCAL_NED at
``setpoint_rate_hz`` with position, velocity and acceleration sampled from the current plan.

Frames: planning, estimation and the mission logic work in the scenario/ENU frame (z up); the link
speaks the autopilot's local NED. The only conversions are ``companion.common.frames.enu_to_ned`` /
``ned_to_enu`` calls at this boundary.

Safety: every setpoint is finite and within the configured limits or it is not sent (the last good
one is repeated); a failed solve keeps the last valid plan; ABORT climbs and holds.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from companion.baseline import PrecisionLandingBaseline, PrecisionLandingConfig
from companion.common.frames import Vec3, enu_to_ned, ned_to_enu
from companion.estimation.platform_kf import (
    FusionStatus,
    PlatformKalmanFilter,
    PlatformKfConfig,
    PlatformMeasurement,
    PredictionModel,
    predict_constant_turn,
)
from companion.link.mavlink_link import MavlinkLink
from companion.mission.flare import DisturbanceObserver, FlareConfig, TouchdownFlare, predicted_drag_tilt_deg
from companion.mission.modes import (
    MissionConfig,
    MissionInputs,
    MissionMode,
    MissionStateMachine,
    Reason,
    Transition,
)
from companion.mission.safe_climb import SafeClimb, SafeClimbConfig
from companion.mission.touchdown_gate import (
    GateReason,
    GateState,
    TouchdownGate,
    TouchdownGateConfig,
    descent_profile,
)
from companion.mpc import (
    FixedStepPlanner,
    LandingPlanner,
    MpcConfig,
    Plan,
    PlannerMode,
    PlanResult,
    PlanStatus,
    PlatformPrediction,
    VehicleKinematics,
)

MAV_LANDED_STATE_ON_GROUND = 1
LANDED_OFF_PLATFORM_S = 1.0     # landed state held this long away from the roof ends the mission
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_DO_SET_MODE = 176


def _tilt_deg(roll_rad: float, pitch_rad: float) -> float | None:
    """Angle between the body z axis and the vertical (deg); None when the attitude is unknown."""
    if not (math.isfinite(roll_rad) and math.isfinite(pitch_rad)):
        return None
    return math.degrees(math.acos(max(-1.0, min(1.0, math.cos(roll_rad) * math.cos(pitch_rad)))))


class GuidanceKind(enum.Enum):
    MPC = "mpc"                    # variable sampling time (the paper)
    MPC_FIXED_H = "mpc_fixed_h"    # same planner, fixed sampling time (benchmark baseline)
    BASELINE = "baseline"          # PX4/ArduPilot-style precision landing (the peer)


@dataclass(frozen=True)
class GuidanceConfig:
    """Guidance loop settings (SI units).

    kind: which planner flies the approach. loop_rate_hz: ``step`` call rate, Hz, [20, 1000].
    setpoint_rate_hz: SET_POSITION_TARGET_LOCAL_NED rate, Hz, [20, 200] (PX4 needs > 2 Hz).
    setpoint_lead_s: the plan is sampled this far ahead of now, s, [0, 0.1]: about half a setpoint period
        plus the link and the autopilot's setpoint handling, the age of a setpoint while it is flown.
    accel_lead_s: the acceleration feed-forward is sampled this much further ahead, s, [0, 0.2]: the
        autopilot's tilt follows a commanded acceleration ~0.1-0.2 s late, so a plan whose acceleration
        changes quickly (the last second's braking) is flown behind and the position loop catches up by
        tilting at touchdown. 0.05 s measured: Sim A touchdown 0.07 -> 0.05 m (seed 1), 0.02-0.05 m over
        seeds 1-6; the seeded sweep 18 -> 19 of 20. Larger leads (0.1) overshoot in figure-eight turns.
    max_vehicle_speed_m_s: the vehicle's top horizontal speed, m/s, (0, 40] (PX4: MPC_XY_VEL_MAX): a plan
        faster than this, or a platform faster than this, counts as infeasible (ABORT after
        max_planner_failures in a row: the platform is out of reach).
    plan_in_thread: solve replans in a worker thread while the loop keeps streaming the current plan (real
        time: ``sitl fly --realtime``, ``companion run``); False solves inline (lockstep: deterministic).
    offboard_warmup_s: setpoints streamed before requesting OFFBOARD, s (PX4: > 1 s).
    takeoff_altitude_m: ground start: AUTO.TAKEOFF to this height above home, m.
    abort_climb_m: ABORT climbs this much above the current altitude and holds, m: on ``safe_climb``, a
        reference that brakes and climbs from the vehicle's own state (not a step: see
        companion.mission.safe_climb).
    safe_climb: limits of that brake-and-climb reference (ABORT, and SEARCHING without a usable plan).
    recovery_height_m: back in SEARCHING from LANDING (the platform got away, e.g. out of range after a
        hold it could not keep up with), the landing plan is dropped (its end has passed: flown on, its
        extrapolation led metres below the roof, into the ground: envelope campaign, 7 crashes) and the
        vehicle brakes and climbs to at least this height above the roof until a new plan, m, [0, 50];
        the same when a SEARCHING plan runs out.
    max_landing_exits: the platform got away (LANDING -> SEARCHING) this many times in one mission: it is
        out of reach (ABORT, platform unreachable) instead of chasing it around its path until the mission
        times out (envelope campaign seed 71: a figure eight at 8.9 m/s, five landings in 90 s), [1, 100].
    max_recapture_s: the platform got away (LANDING -> SEARCHING) and is not back in landing range within
        this long: it is out of reach (ABORT, platform unreachable), s, > 0 (envelope campaign seed 14: a
        figure eight at 9.9 m/s in 9.9 m/s of wind, chased 36 s in SEARCHING before it came back in
        range; a platform the vehicle can catch is back in range within seconds).
    max_search_s: SEARCHING for this long in one go without reaching landing range: out of reach (ABORT,
        platform unreachable), s, > 0 (envelope campaign: figure eights at 11.6-13.7 m/s chased for the
        whole 90 s of the run; campaign_ab's longest landing, hold included, took 38 s).
    strain_tilt_deg, strain_height_m, strain_distance_m, max_strain_s: SEARCHING / LANDING, the vehicle
        tilted at least strain_tilt_deg (deg; the autopilot's limit is 35) below strain_height_m above
        the roof (m) farther than strain_distance_m from it (m) for max_strain_s in all (s) in a mission:
        it cannot follow the platform, which is out of reach (ABORT). Such flight left no thrust margin
        for the height (envelope campaign: figure eights at 6-8 m/s chased 1-2 m above the roof's level at
        35-70 deg of tilt); campaign_ab seeds 0-99: at most 0.8 s (a braking burst in the approach).
    off_roof_floor_m, off_roof_floor_radius_m: SEARCHING / LANDING setpoints (MPC kinds) never go lower
        than off_roof_floor_m above the touchdown point while the vehicle is farther than
        off_roof_floor_radius_m[1] from the roof centre horizontally (linearly less from
        off_roof_floor_radius_m[0]): below the roof's level beside the platform is its side or the
        ground. m, [0, 10]; m, 0 <= r0 < r1. A plan never needs it (campaign_ab: never active).
    max_setpoint_speed_m_s, max_setpoint_accel_m_s2: a setpoint beyond these is not sent.
    fixed_h_s: sampling time of the fixed-h baseline, s; fixed_h_knots: its knots (the horizon it can see
        is fixed_h_s * fixed_h_knots, the longest T_A it can choose). Defaults: h = 0.1 s, the replan
        period (DGPS fixes at 10 Hz), and 200 knots, so the horizon covers the variable-h planner's whole
        T_A search range N h_max = 20 s (see companion.mpc.planner, "Fixed sampling time").
    gear_height_m: height of the vehicle's reference point above the bottom of its landing gear, m.
    replan_from_plan_m: replan from the current plan's position/velocity (instead of the measured ones)
        while the vehicle is within this distance (and twice this in m/s) of it; 0: always measured.
        Replanning from the measured state lets a small tracking bias (e.g. the vertical one under a
        large horizontal acceleration) accumulate: every replan restarts the reference at the vehicle,
        so the autopilot's feedback never pulls it back and the plan drifts (SEARCHING, Sim A).
        2 m (4 m/s): over real-time UDP a transient past the old 0.5 m / 1 m/s made a replan start from the
        measured (lagged) state, the new plan jumped, the vehicle answered, and the replans fed the
        tracking error back (a loop through the telemetry delay): ~1 Sim A run in 4 oscillated at +-1 m/s
        and aborted; 5 of 5 land with 2 m. Lockstep never reaches either threshold (same results).
    replan_from_plan_landing_m: the same in LANDING. 0 (measured) was tried: the last plans then chase
        the noisy/lagged measured state and Sim B touched down 0.5-0.7 m off at ~1 m/s.
    touchdown_max_offset_m: the autopilot's landed state counts as touchdown only within this horizontal
        distance of the platform estimate, m (about the roof's half-size).
    radar_height: over the roof, take the height above it from the radar (DISTANCE_SENSOR);
        radar_max_height_m (m), radar_footprint_m (horizontal distance to the roof centre, m) and
        radar_gate_m (agreement with the estimated height, m) say when.
    reanchor_final_approach: during the final approach (no more replans) the last plan is flown
        *relative to the platform*: its horizontal setpoint is shifted by the difference between the
        platform's current prediction (latest fixes) and the prediction the plan was made with
        (position, velocity and acceleration), so the vehicle keeps following the roof when the
        predictor is wrong (figure-eight turns: 0.1 m / 0.4 m/s over the last 0.7 s) and descends
        velocity-matched after the plan's end. False: the last plan is flown open loop.
    touchdown_gate: hold above the roof until the touchdown can meet its limits (platform not turning,
        vehicle tilt low), see companion.mission.touchdown_gate. MPC kinds only.
    vehicle_ballistic_coefficient_kg_m2: the vehicle's horizontal drag model (PX4: EKF2_BCOEF_XY), drag
        acceleration rho v^2 / (2 BC), kg/m^2, [1, 1000]; the touchdown gate predicts the wind's tilt at
        touchdown from it (29.4: the SITL's 0.96 kg vehicle, 0.02 N s^2/m^2).
    touchdown_flare: cap the commanded thrust tilt for the last fraction of a second before contact and
        let the drag slow the vehicle relative to the roof meanwhile (a level touchdown in wind), see
        companion.mission.flare. MPC kinds only.
    """

    kind: GuidanceKind = GuidanceKind.MPC
    loop_rate_hz: float = 100.0
    setpoint_rate_hz: float = 50.0
    setpoint_lead_s: float = 0.02
    accel_lead_s: float = 0.05
    plan_in_thread: bool = False
    max_vehicle_speed_m_s: float = 15.0
    offboard_warmup_s: float = 1.2
    takeoff_altitude_m: float = 5.0
    abort_climb_m: float = 5.0
    safe_climb: SafeClimbConfig = field(default_factory=SafeClimbConfig)
    recovery_height_m: float = 3.0
    max_landing_exits: int = 3
    max_recapture_s: float = 20.0
    max_search_s: float = 45.0
    strain_tilt_deg: float = 30.0
    strain_height_m: float = 3.0
    strain_distance_m: float = 3.0
    max_strain_s: float = 4.0
    off_roof_floor_m: float = 0.5
    off_roof_floor_radius_m: tuple[float, float] = (2.0, 4.0)
    max_setpoint_speed_m_s: float = 20.0
    max_setpoint_accel_m_s2: float = 8.0
    fixed_h_s: float = 0.1
    fixed_h_knots: int = 200
    gear_height_m: float = 0.08
    replan_from_plan_m: float = 2.0
    replan_from_plan_landing_m: float = 2.0
    touchdown_max_offset_m: float = 0.75
    radar_height: bool = True
    radar_max_height_m: float = 10.0
    radar_footprint_m: float = 0.6
    radar_gate_m: float = 0.5
    reanchor_final_approach: bool = True
    prediction_model: PredictionModel = PredictionModel.CONSTANT_TURN
    mpc: MpcConfig = field(default_factory=MpcConfig)
    mission: MissionConfig = field(default_factory=lambda: MissionConfig(landing_start_distance_m=15.0,
                                                                         landing_exit_distance_m=30.0))
    platform_kf: PlatformKfConfig = field(default_factory=PlatformKfConfig)
    touchdown_gate: TouchdownGateConfig = field(default_factory=TouchdownGateConfig)
    touchdown_flare: FlareConfig = field(default_factory=FlareConfig)
    vehicle_ballistic_coefficient_kg_m2: float = 29.4
    baseline: PrecisionLandingConfig = field(default_factory=PrecisionLandingConfig)


@dataclass(frozen=True, slots=True)
class PlanRecord:
    """One replan, for reports and plots (scenario frame)."""

    t_s: float
    status: str
    solve_time_s: float
    h_s: float
    t_go_s: float
    mode: str
    plan: Plan | None


@dataclass(frozen=True, slots=True)
class SetpointRecord:
    t_s: float
    position_m: Vec3
    velocity_m_s: Vec3
    acceleration_m_s2: Vec3


@dataclass
class GuidanceLog:
    plans: list[PlanRecord] = field(default_factory=list)
    setpoints: list[SetpointRecord] = field(default_factory=list)
    platform_updates_s: list[float] = field(default_factory=list)
    platform_estimates: list[tuple[float, Vec3, Vec3]] = field(default_factory=list)
    events: list[tuple[float, str]] = field(default_factory=list)


class Guidance:
    """The companion's landing guidance over one MAVLink link."""

    def __init__(self, config: GuidanceConfig, link: MavlinkLink, t0_s: float = 0.0) -> None:
        self.config = config
        self.link = link
        self.fsm = MissionStateMachine(config.mission, t0_s)
        self.kf = PlatformKalmanFilter(config.platform_kf)
        if config.kind is GuidanceKind.MPC_FIXED_H:
            self.planner: LandingPlanner | FixedStepPlanner = FixedStepPlanner(
                config.mpc, config.fixed_h_s, config.fixed_h_knots)
        else:
            self.planner = LandingPlanner(config.mpc)
        self.baseline = PrecisionLandingBaseline(config.baseline)
        self.log = GuidanceLog()
        self.plan: Plan | None = None
        self._plan_prediction: PlatformPrediction | None = None     # the prediction self.plan was made with
        self.final_approach = False
        self.planner_failures = 0
        self.platform_reachable = True
        self.out_of_reach = False       # sticky (this mission): the hold or the chase showed it cannot follow
        self._land_requested = False
        self._abort_requested = False
        self._reset_requested = False
        self._stream_since_s: float | None = None
        self._last_sp_s = -math.inf
        self._last_mode_request_s = -math.inf
        self._last_arm_request_s = -math.inf
        self._last_platform_s: float | None = None
        self._new_platform_info = False
        self._hold: tuple[Vec3, float] | None = None        # (position ENU, since) for ABORT/hold
        self._last_sp: tuple[Vec3, Vec3, Vec3] | None = None
        self._disarm_sent_s = -math.inf
        self._takeoff_sent_s = -math.inf
        self._streams_configured = 0
        self._infeasible_in_a_row = 0
        self._streams_configured_s = -math.inf
        # real time: replans in one worker thread (``plan_in_thread``); lockstep: inline, deterministic
        self._executor = (ThreadPoolExecutor(1, thread_name_prefix="planner") if config.plan_in_thread
                          else None)
        self._pending: tuple[float, PlatformPrediction, PlannerMode, int, Future] | None = None
        self._generation = 0
        self._off_platform_since_s: float | None = None
        self._held: tuple[float, Vec3, Vec3] | None = None
        self.gate = TouchdownGate(config.touchdown_gate)
        # hold reference: (since, position error, velocity error) of the plan against the hold point
        self._gate_blend: tuple[float, np.ndarray, np.ndarray] | None = None
        self._gate_descent: tuple[float, float] | None = None    # (since, height above touchdown point)
        self._hold_a: tuple[float, np.ndarray] | None = None      # last hold feed-forward (t, a)
        self._pred_cache: tuple[object, float, PlatformPrediction] | None = None
        up = config.mpc.up_axis
        self._h_axes = [ax for ax in range(3) if ax != up]   # the horizontal axes (a list: numpy indexing)
        self.flare = TouchdownFlare(config.touchdown_flare, up_axis=up)
        self.disturbance = DisturbanceObserver(config.touchdown_flare.observer_time_constant_s,
                                               config.touchdown_flare.max_sample_gap_s, up_axis=up)
        self._veh: tuple[Vec3, Vec3] | None = None
        self._climb: SafeClimb | None = None          # brake-and-climb reference (ABORT, recovery)
        self.landing_exits = 0                          # LANDING -> SEARCHING in this mission
        self._got_away_s: float | None = None           # when the platform last got away (LANDING exit)
        self._searching_since_s: float | None = None    # when SEARCHING was entered (None: not in it)
        self.strain_s = 0.0                             # time at the tilt limit low beside the roof
        self._strain_at_s: float | None = None
        self.floor_active_s: list[float] = []           # when the off-roof floor lifted a setpoint

    # ------------------------------------------------------------------ operator commands
    def request_land(self) -> None:
        self._land_requested = True

    def request_abort(self) -> None:
        self._abort_requested = True

    def request_reset(self) -> None:
        self._reset_requested = True

    @property
    def mode(self) -> MissionMode:
        return self.fsm.mode

    @property
    def history(self) -> list[Transition]:
        return list(self.fsm.history)

    # ------------------------------------------------------------------ vehicle state helpers
    def vehicle_enu(self) -> tuple[Vec3, Vec3] | None:
        """The vehicle's position and velocity (ENU) as guidance uses them. Over the roof, the height
        comes from the millimetre-wave radar (DISTANCE_SENSOR, 0.01 m) on top of the platform's roof
        estimate: the autopilot's own height (baro + GPS) is centimetres off, which makes touchdown come
        early or late (the paper feeds the radar to the altitude loop for the same reason)."""
        s = self.link.snapshot
        if not all(math.isfinite(c) for c in s.position_ned_m + s.velocity_ned_m_s):
            return None
        p = ned_to_enu(s.position_ned_m)
        d = s.distance_bottom_m
        c = self.config
        if (c.radar_height and math.isfinite(d) and 0.0 < d < c.radar_max_height_m and self.kf.initialised
                and math.isfinite(s.roll_rad) and math.isfinite(s.position_rx_s)):
            est = self.kf.predict(s.position_rx_s)
            near = math.hypot(p[0] - est.position_m[0], p[1] - est.position_m[1]) < c.radar_footprint_m
            if est.valid and near:
                h = d * math.cos(s.roll_rad) * math.cos(s.pitch_rad)
                roof = est.position_m[2]
                if abs((p[2] - roof) - h) < c.radar_gate_m:
                    p = (p[0], p[1], roof + h)
        return p, ned_to_enu(s.velocity_ned_m_s)

    # ------------------------------------------------------------------ main step
    def step(self, now_s: float) -> None:
        link = self.link
        link.poll(now_s)
        self._fuse_platform(now_s)
        snap = link.snapshot
        veh = self.vehicle_enu()
        self._veh = veh
        if veh is not None:
            # drag/wind estimate for the touchdown flare (a new velocity sample: the observer skips repeats)
            self.disturbance.update(snap.position_rx_s, veh[1], snap.roll_rad, snap.pitch_rad, snap.yaw_rad)
        est = self.kf.predict(now_s) if self.kf.initialised else None
        dist = height = None
        if veh is not None and est is not None and est.valid:
            dist = math.hypot(veh[0][0] - est.position_m[0], veh[0][1] - est.position_m[1])
            height = veh[0][2] - est.position_m[2]
            self.log.platform_estimates.append((now_s, est.position_m, est.velocity_m_s))
        self.gate.observe(now_s, (est.acceleration_m_s2[0], est.acceleration_m_s2[1])
                          if est is not None and est.valid else None,
                          _tilt_deg(snap.roll_rad, snap.pitch_rad))
        mode = self.fsm.mode
        self._watch_strain(now_s, mode, dist, height, _tilt_deg(snap.roll_rad, snap.pitch_rad))
        if (mode is MissionMode.SEARCHING and self._got_away_s is not None and not self.out_of_reach
                and now_s - self._got_away_s >= self.config.max_recapture_s):
            self.out_of_reach = True
            self.log.events.append((now_s, f"platform out of reach: it got away and is not back in range "
                                           f"after {now_s - self._got_away_s:.0f} s"))
        if (mode is MissionMode.SEARCHING and self._searching_since_s is not None and not self.out_of_reach
                and now_s - self._searching_since_s >= self.config.max_search_s):
            self.out_of_reach = True
            self.log.events.append((now_s, f"platform out of reach: {now_s - self._searching_since_s:.0f} s "
                                           f"in SEARCHING without reaching landing range"))
        offboard = snap.flight_mode == "OFFBOARD"
        ready = snap.armed and offboard
        inputs = MissionInputs(
            now_s=now_s, land_requested=self._land_requested, abort_requested=self._abort_requested,
            reset_requested=self._reset_requested, modules_ready=ready,
            last_platform_update_s=self._last_platform_s,
            last_telemetry_s=snap.position_rx_s if math.isfinite(snap.position_rx_s) else None,
            distance_to_platform_m=dist, height_above_roof_m=height,
            # the autopilot's land detector cannot tell a roof at ground level from the ground: accept
            # its "landed" only when our own relative estimate puts us over the roof
            touchdown_detected=(snap.landed_state == MAV_LANDED_STATE_ON_GROUND
                                and mode is MissionMode.LANDING and dist is not None
                                and dist <= self.config.touchdown_max_offset_m),
            landed_off_platform=self._landed_off_platform(now_s, mode, dist),
            tilt_deg=_tilt_deg(snap.roll_rad, snap.pitch_rad),
            consecutive_planner_failures=self.planner_failures,
            platform_reachable=self.platform_reachable and not self.out_of_reach,
            touchdown_gate_expired=self.gate.state is GateState.EXPIRED,
            offboard_active=offboard, **self.mission_extra_inputs(now_s))
        self._land_requested = self._abort_requested = self._reset_requested = False
        self._collect_plan()
        tr = self.fsm.step(inputs)
        if tr is not None:
            self.log.events.append((now_s, f"{tr.mode.name}: {tr.reason.name}"))
            self._on_transition(now_s, tr)
        self._act(now_s, veh)

    def _watch_strain(self, now_s: float, mode: MissionMode, dist: float | None, height: float | None,
                      tilt: float | None) -> None:
        """The vehicle at its tilt limit, low, beside the platform: the guidance asks more than it can
        give (it cannot follow the platform), and at the limit the autopilot has no margin left for the
        height. ``max_strain_s`` of it in a mission: the platform is out of reach (ABORT, with a climb)."""
        c = self.config
        strained = (mode in (MissionMode.SEARCHING, MissionMode.LANDING)
                    and c.kind is not GuidanceKind.BASELINE and tilt is not None
                    and tilt >= c.strain_tilt_deg and height is not None and height < c.strain_height_m
                    and dist is not None and dist > c.strain_distance_m)
        if strained and self._strain_at_s is not None:
            self.strain_s += max(0.0, now_s - self._strain_at_s)
            if self.strain_s >= c.max_strain_s and not self.out_of_reach:
                self.out_of_reach = True
                self.log.events.append((now_s, f"platform out of reach: {self.strain_s:.1f} s at "
                                               f"{c.strain_tilt_deg:g}+ deg of tilt below "
                                               f"{c.strain_height_m:g} m, {dist:.1f} m from the roof"))
        self._strain_at_s = now_s if strained else None

    def _landed_off_platform(self, now_s: float, mode: MissionMode, dist: float | None) -> bool:
        """The autopilot has said "landed" for LANDED_OFF_PLATFORM_S while we are not over the roof."""
        snap = self.link.snapshot
        on_ground = (snap.landed_state == MAV_LANDED_STATE_ON_GROUND
                     and mode in (MissionMode.SEARCHING, MissionMode.LANDING)
                     and (dist is None or dist > self.config.touchdown_max_offset_m))
        if not on_ground:
            self._off_platform_since_s = None
            return False
        if self._off_platform_since_s is None:
            self._off_platform_since_s = now_s
        return now_s - self._off_platform_since_s >= LANDED_OFF_PLATFORM_S

    def mission_extra_inputs(self, now_s: float) -> dict[str, object]:
        """More MissionInputs fields from subclasses (vision: marker_verified, marker_last_seen_s)."""
        return {}

    # ------------------------------------------------------------------ platform
    def _fuse_platform(self, now_s: float) -> None:
        for fix in self.link.take_platform_fixes():
            m = PlatformMeasurement(fix.measured_at_s, ned_to_enu(fix.position_ned_m),
                                    ned_to_enu(fix.velocity_ned_m_s))
            st = self.kf.update(m)
            if st in (FusionStatus.FUSED, FusionStatus.INITIALISED, FusionStatus.REINITIALISED):
                self._last_platform_s = now_s
                self._new_platform_info = True
                self.log.platform_updates_s.append(now_s)

    def _prediction(self, now_s: float) -> PlatformPrediction | None:
        """The platform's state now and a predictor frozen at this instant (later fixes don't change a
        plan's prediction). Vertically a road vehicle's roof height changes slowly: the filter's vertical
        acceleration is noise that would bend the predicted roof over a 10 s horizon, so it is dropped."""
        est = self.kf.predict(now_s)
        if not est.valid:
            return None
        cached = self._pred_cache
        if cached is not None and cached[0] is est and cached[1] == now_s:
            return cached[2]       # the filter returned its cached estimate: same prediction (hold: 100 Hz)
        # the touchdown point is the roof centre raised by the gear height: that is where the vehicle's
        # reference point (what LOCAL_POSITION_NED reports) is when the gear touches the roof
        p = (est.position_m[0], est.position_m[1], est.position_m[2] + self.config.gear_height_m)
        v = est.velocity_m_s
        a = (est.acceleration_m_s2[0], est.acceleration_m_s2[1], 0.0)
        if self.config.prediction_model is PredictionModel.CONSTANT_TURN:
            kc = self.config.platform_kf

            def predictor(t_s: float) -> tuple[Vec3, Vec3]:
                return predict_constant_turn(p, v, a, max(0.0, t_s - now_s),
                                             min_speed_m_s=kc.min_turn_speed_m_s,
                                             max_turn_rate_rad_s=kc.max_turn_rate_rad_s)
            pred = PlatformPrediction(now_s, p, v, a, roof_height_m=p[2], predictor=predictor)
        else:
            pred = PlatformPrediction(now_s, p, v, a, roof_height_m=p[2])
        self._pred_cache = (est, now_s, pred)
        return pred

    # ------------------------------------------------------------------ modes
    def _on_transition(self, now_s: float, tr: Transition) -> None:
        self.flare.reset()
        self._searching_since_s = now_s if tr.mode is MissionMode.SEARCHING else None
        gate_was = self.gate.state
        if self.gate.state is not GateState.PENDING:
            if self.gate.state in (GateState.HOLDING, GateState.RELEASING):
                self._held = None          # no plan after a hold: "carry on" from where the vehicle is
            self.gate.reset(now_s)
            self._gate_blend = None
            self._gate_descent = None
        if tr.mode is MissionMode.BEGINNING:
            self._generation += 1          # a plan still being solved belongs to the previous mission
            if self._pending is not None:
                self._pending[4].result()  # let it finish before the planner is reset under it
                self._pending = None
            self.plan = None
            self._plan_prediction = None
            self.final_approach = False
            self.planner_failures = 0
            self._stream_since_s = None
            self.baseline.reset()
            if hasattr(self.planner, "reset"):
                self.planner.reset()
            self._climb = None
            self.landing_exits = 0
            self._got_away_s = None
            self.out_of_reach = False
            self.strain_s = 0.0
        elif tr.mode is MissionMode.ABORT:
            veh = self.vehicle_enu()
            if veh is not None:
                p = veh[0]
                self._hold = ((p[0], p[1], p[2] + self.config.abort_climb_m), now_s)
                self._start_climb(now_s, veh, p[2] + self.config.abort_climb_m)
        elif tr.mode is MissionMode.LANDING:
            self._new_platform_info = True      # replan at once with the landing objective
            self._got_away_s = None
        elif tr.mode is MissionMode.SEARCHING and tr.from_mode is MissionMode.LANDING:
            # after a hold (or a flown-out final approach) the landing plan and the planner's committed
            # touchdown time are in the past: flown on in SEARCHING, the plan's extrapolation led below the
            # roof. Drop them, brake and climb until a new plan (a fresh plan is kept, as before)
            t_sp = now_s + self.config.setpoint_lead_s
            if (gate_was not in (GateState.PENDING, GateState.COMMITTED) or self.final_approach
                    or self.plan is None or t_sp >= self.plan.t_end_s):
                self._recover(now_s, f"back to SEARCHING ({tr.reason.value})")
            if tr.reason is Reason.PLATFORM_OUT_OF_RANGE:
                self._got_away_s = now_s
                self.landing_exits += 1
                if self.landing_exits >= self.config.max_landing_exits:
                    self.out_of_reach = True
                    self.log.events.append((now_s, f"platform out of reach: it got away {self.landing_exits}"
                                                   f" times (LANDING -> SEARCHING)"))

    def _start_climb(self, now_s: float, veh: tuple[Vec3, Vec3], height_m: float) -> None:
        """Start the brake-and-climb reference from the vehicle's state (and the last setpoint's
        acceleration) to ``height_m`` (the up coordinate), or above where the vehicle is."""
        up = self.config.mpc.up_axis
        a0 = self._last_sp[2] if self._last_sp is not None else (0.0, 0.0, 0.0)
        self._climb = SafeClimb(now_s + self.config.setpoint_lead_s, veh[0], veh[1],
                                max(height_m, veh[0][up]), a0, self.config.safe_climb, up,
                                self.config.mpc.a_max_m_s2)

    def _recover(self, now_s: float, why: str) -> None:
        """No usable plan in SEARCHING: forget the plan and the committed touchdown time, brake and climb
        to at least ``recovery_height_m`` above the roof, replan at once."""
        veh = self._veh if self._veh is not None else self.vehicle_enu()
        if self._pending is not None:
            self._pending[4].result()      # real time: let the solve finish before the planner is reset,
            self._pending = None           # and drop it (it tracked the old touchdown time)
        self.plan = None
        self._plan_prediction = None
        self.final_approach = False
        self._new_platform_info = True
        if hasattr(self.planner, "reset"):
            self.planner.reset()
        if veh is None:
            return
        up = self.config.mpc.up_axis
        pred = self._prediction(now_s)
        roof = pred.roof_height_m if pred is not None else veh[0][up]
        self._start_climb(now_s, veh, roof + self.config.recovery_height_m)
        self.log.events.append((now_s, f"recovery: {why}, landing plan dropped; brake and climb to "
                                       f"{self._climb.target_height_m - roof:.1f} m above the roof"
                                       if self._climb is not None else f"recovery: {why}"))

    def _act(self, now_s: float, veh: tuple[Vec3, Vec3] | None) -> None:
        mode = self.fsm.mode
        snap = self.link.snapshot
        if mode is MissionMode.IDLE or veh is None:
            return
        if mode is MissionMode.ENDING:
            if snap.armed and now_s - self._disarm_sent_s > 1.0:
                self._disarm_sent_s = now_s
                self.link.disarm()
            return
        if mode is MissionMode.BEGINNING:
            self._begin(now_s, veh)
            return
        if mode is MissionMode.ABORT:
            if self._hold is None:
                self._hold = ((veh[0][0], veh[0][1], veh[0][2] + self.config.abort_climb_m), now_s)
            if self._climb is None:
                self._start_climb(now_s, veh, self._hold[0][self.config.mpc.up_axis])
            assert self._climb is not None
            self._stream(now_s, self._climb.sample(now_s + self.config.setpoint_lead_s))
            if snap.flight_mode == "OFFBOARD" and now_s - self._hold[1] > 5.0 and \
                    now_s - self._last_mode_request_s > 1.0:
                self._last_mode_request_s = now_s
                self.link.set_mode("AUTO.LOITER")
            return
        # SEARCHING / LANDING
        if self.config.kind is GuidanceKind.BASELINE:
            self._baseline_step(now_s, veh)
            return
        if (mode is MissionMode.LANDING and self.config.touchdown_gate.enabled
                and self.config.kind in (GuidanceKind.MPC, GuidanceKind.MPC_FIXED_H)
                and self._gate_step(now_s, veh)):
            return
        if (mode is MissionMode.SEARCHING and self.plan is not None
                and now_s + self.config.setpoint_lead_s > self.plan.t_end_s):
            # a SEARCHING plan flown past its end extrapolates its touchdown state (descending, at the
            # platform's old velocity): not a reference to fly; replan from scratch
            self._recover(now_s, "the plan ran out before LANDING")
        if self._new_platform_info and not self.final_approach:
            if self._replan(now_s, veh) or self._pending is None:
                self._new_platform_info = False
        else:
            self._new_platform_info = False
        if self.plan is None:
            if self._climb is not None:
                self._stream(now_s, self._climb.sample(now_s + self.config.setpoint_lead_s))
            else:
                self._stream(now_s, self._held_reference(now_s, veh))
        elif self._setpoint_due(now_s):
            # a setpoint is used until the next one replaces it, a transport and a control tick later:
            # sample the plan that far ahead, or a moving target is chased v * age behind
            t_sp = now_s + self.config.setpoint_lead_s
            p, v, a = self.plan.sample(t_sp)
            if self.config.accel_lead_s > 0.0:
                a = self.plan.sample(t_sp + self.config.accel_lead_s)[2]
            if self.final_approach and self.config.reanchor_final_approach:
                p, v, a = self._reanchored(now_s, t_sp, p, v, a)
            self._stream(now_s, (tuple(map(float, p)), tuple(map(float, v)), tuple(map(float, a))))

    def _gate_step(self, now_s: float, veh: tuple[Vec3, Vec3]) -> bool:
        """The touchdown gate's part of a LANDING step; True if it streamed the hold reference."""
        gate = self.gate
        gc = self.config.touchdown_gate
        if gate.state is GateState.PENDING and self.plan is not None and self._pending is None:
            t_go = self.plan.t_end_s - now_s
            if t_go <= gc.commit_t_go_s:
                d = gate.at_commit(now_s, t_go, self._touchdown_drag_tilt(now_s, veh))
                if not d.go:
                    self._start_hold(now_s, veh)
                    self.log.events.append((now_s, f"touchdown gate: hold {gc.hold_height_m:g} m above the "
                                            f"roof ({d.reason.value}: platform accel "
                                            f"{d.predicted_accel_m_s2:.2f} m/s^2)"))
        if gate.state is GateState.COMMITTED and self.plan is not None:
            t_go = self.plan.t_end_s - now_s
            if gate.should_balk(now_s, t_go, math.inf):
                self._balk(now_s, veh, f"{t_go:.1f} s before touchdown")
        elif gate.state is GateState.RELEASING and self._gate_descent is not None:
            height = self._descent(now_s + self.config.setpoint_lead_s)[0]
            if gate.should_balk(now_s, gc.descent_time_s, height):
                self._balk(now_s, veh, f"{height:.1f} m above the roof")
        if gate.state is GateState.HOLDING:
            pred = self._prediction(now_s)
            if pred is not None:
                h = self._h_axes
                pp, vp = pred.predict(now_s)
                off = math.hypot(veh[0][h[0]] - pp[h[0]], veh[0][h[1]] - pp[h[1]])
                rel_v = math.hypot(veh[1][h[0]] - vp[h[0]], veh[1][h[1]] - vp[h[1]])
                since = gate.hold_since_s if gate.hold_since_s is not None else now_s
                d = gate.in_hold(now_s, off, rel_v, flared=self.config.touchdown_flare.enabled)
                if gate.state is GateState.EXPIRED and d.reason is GateReason.OUT_OF_REACH:
                    # the hold cannot keep station: the platform outruns (out-turns) the vehicle
                    self.out_of_reach = True
                    self.log.events.append((now_s, f"touchdown gate: platform out of reach "
                                            f"({gate.lost_s:.1f} s more than {gc.lost_offset_m:g} m off the "
                                            f"roof while holding, offset {off:.1f} m, platform accel "
                                            f"{d.predicted_accel_m_s2:.2f} m/s^2)"))
                elif gate.state is GateState.EXPIRED:
                    self.log.events.append((now_s, f"touchdown gate: no calm moment in "
                                            f"{gc.give_up_s:g} s (platform accel {d.predicted_accel_m_s2:.2f}"
                                            f" m/s^2)"))
                if d.go:
                    self.log.events.append((now_s, f"touchdown gate: descend after {now_s - since:.1f} s "
                                            f"({d.reason.value}: platform accel {d.predicted_accel_m_s2:.2f} "
                                            f"m/s^2, tilt {d.tilt_deg:.1f} deg, offset {off:.2f} m)"))
                    self._start_descent(now_s)
        if gate.state in (GateState.HOLDING, GateState.RELEASING, GateState.EXPIRED):
            self._new_platform_info = False
            if not self._setpoint_due(now_s):
                return True                 # the hold streams at the setpoint rate: nothing to compute
            sp = self._hold_reference(now_s)
            if sp is not None:
                self._stream(now_s, sp)
                return True
        return False

    def _touchdown_drag_tilt(self, now_s: float, veh: tuple[Vec3, Vec3]) -> float | None:
        """The tilt (deg) moving with the platform through the air will take at touchdown: the wind from
        the drag estimated now (``vehicle_ballistic_coefficient_kg_m2``), the airspeed from the platform's
        velocity (None without a drag estimate or a platform estimate)."""
        dist = self.disturbance.estimate_m_s2
        pred = self._prediction(now_s)
        if dist is None or pred is None:
            return None
        h = self._h_axes
        vp = pred.predict(now_s)[1]
        return predicted_drag_tilt_deg(dist, (veh[1][h[0]], veh[1][h[1]]), (float(vp[h[0]]), float(vp[h[1]])),
                                       self.config.vehicle_ballistic_coefficient_kg_m2)

    def _balk(self, now_s: float, veh: tuple[Vec3, Vec3], where: str) -> None:
        d = self.gate.hold(now_s, GateReason.PLATFORM_TURNING)
        sp = self._last_sp
        descending = sp is not None and self._gate_descent is not None
        self._start_hold(now_s, veh, (sp[0], sp[1]) if sp is not None and descending else None)
        self._gate_descent = None
        self.log.events.append((now_s, f"touchdown gate: balk {where}, back to the hold (platform accel "
                                       f"{d.predicted_accel_m_s2:.2f} m/s^2)"))

    def _start_descent(self, now_s: float) -> None:
        """Leave the hold: the descent starts from the hold reference's current height (the hold height
        plus what is left of the blend)."""
        t_sp = now_s + self.config.setpoint_lead_s
        h0 = self.config.touchdown_gate.hold_height_m
        if self._gate_blend is not None:
            h0 += float(self._blend(t_sp)[0][self.config.mpc.up_axis])
        self._gate_descent = (t_sp, h0)

    def _descent(self, t_sp: float) -> tuple[float, float, float]:
        """The descent profile at ``t_sp``: height above the touchdown point, its rate and acceleration."""
        assert self._gate_descent is not None
        t_d, h0 = self._gate_descent
        gc = self.config.touchdown_gate
        return descent_profile(h0, t_sp - t_d, gc.descent_speed_m_s, gc.descent_accel_m_s2,
                               self.config.mpc.touchdown_vertical_speed_m_s)

    def _blend(self, t_sp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The hold reference's offset from the hold point at ``t_sp`` (position, velocity, acceleration):
        err(s) = (e0 + (e0' + e0/tau) s) exp(-s/tau), critically damped from where the plan was."""
        assert self._gate_blend is not None
        t0, e0, ed0 = self._gate_blend
        tau = self.config.touchdown_gate.blend_time_constant_s
        s = max(0.0, t_sp - t0)
        c1 = ed0 + e0 / tau
        ex = math.exp(-s / tau)
        return ((e0 + c1 * s) * ex, (ed0 - c1 * s / tau) * ex,
                (-(c1 + ed0) / tau + c1 * s / (tau * tau)) * ex)

    def _start_hold(self, now_s: float, veh: tuple[Vec3, Vec3],
                    reference: tuple[Vec3, Vec3] | None = None) -> None:
        """Blend from ``reference`` (position, velocity), else the current plan, else the vehicle, onto
        the hold point above the roof."""
        t_sp = now_s + self.config.setpoint_lead_s
        target = self._hold_target(now_s, t_sp)
        if reference is not None:
            p, v = np.array(reference[0], dtype=float), np.array(reference[1], dtype=float)
        elif self.plan is not None:
            p, v, _ = self.plan.sample(t_sp)
        else:
            p, v = np.array(veh[0], dtype=float), np.array(veh[1], dtype=float)
        self.flare.reset()
        self._hold_a = (None if self.plan is None
                        else (t_sp, np.asarray(self.plan.sample(t_sp)[2], dtype=float)))
        if target is None:
            self._gate_blend = (t_sp, np.zeros(3), np.zeros(3))
        else:
            self._gate_blend = (t_sp, np.asarray(p, dtype=float) - target[0],
                                np.asarray(v, dtype=float) - target[1])
        self.final_approach = False

    def _hold_target(self, now_s: float, t_sp: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Hold point (hold_height_m above the touchdown point) at ``t_sp``: position, velocity and
        horizontal acceleration of the platform's current prediction."""
        pred = self._prediction(now_s)
        if pred is None:
            return None
        d = 0.01
        pn, vn = pred.predict_many(np.array([t_sp - d, t_sp, t_sp + d]))
        if not (np.all(np.isfinite(pn)) and np.all(np.isfinite(vn))):
            return None
        up = self.config.mpc.up_axis
        p = np.array(pn[1], dtype=float)
        p[up] += self.config.touchdown_gate.hold_height_m
        v = np.array(vn[1], dtype=float)
        v[up] = 0.0
        a = (vn[2] - vn[0]) / (2.0 * d)
        a[up] = 0.0
        return p, v, a

    def _hold_reference(self, now_s: float) -> tuple[Vec3, Vec3, Vec3] | None:
        """The hold point plus the blend (``_blend``) from where the plan was when the hold began, so
        position, velocity and acceleration stay consistent and continuous with the plan; during the
        descent (RELEASING) the vertical follows ``descent_profile`` instead. Acceleration within a_max."""
        t_sp = now_s + self.config.setpoint_lead_s
        tgt = self._hold_target(now_s, t_sp)
        if tgt is None or self._gate_blend is None:
            return None
        ep, ev, ea = self._blend(t_sp)
        p, v, a = tgt[0] + ep, tgt[1] + ev, tgt[2] + ea
        # a platform turning harder than a_max (figure eight at 5 m/s: 6 m/s^2) is followed at a_max:
        # the vehicle lags in the turn and catches up after it (horizontal norm, not per axis)
        a_max = self.config.mpc.a_max_m_s2
        h = self._h_axes
        norm = math.hypot(a[h[0]], a[h[1]])
        if norm > a_max:
            a[h] *= a_max / norm
        a = np.clip(a, -a_max, a_max)
        # jerk-limited feed-forward: the prediction's acceleration steps with every DGPS fix in a hard
        # turn (10 Hz); fed raw, the attitude loop chased the steps and the vehicle rocked +-50 deg at
        # 1.3 m above the roof (campaign seed 725, figure eight at 4.1 m/s)
        prev = self._hold_a
        if prev is not None and t_sp >= prev[0]:
            # from the hold's first step on (dt = 0 then: it starts at the plan's acceleration; a '>' here
            # let the first step jump to the blend's full acceleration, 0.7 -> 5 m/s^2 in one setpoint,
            # and the rotors saturated into a tumble: campaign run 611)
            step = self.config.mpc.j_max_m_s3 * (t_sp - prev[0])
            a = prev[1] + np.clip(a - prev[1], -step, step)
        self._hold_a = (t_sp, a.copy())
        if self.gate.state is GateState.RELEASING and self._gate_descent is not None:
            up = self.config.mpc.up_axis
            z, zd, zdd = self._descent(t_sp)
            p[up] = tgt[0][up] - self.config.touchdown_gate.hold_height_m + z
            v[up], a[up] = zd, zdd
        return ((float(p[0]), float(p[1]), float(p[2])), (float(v[0]), float(v[1]), float(v[2])),
                (float(a[0]), float(a[1]), float(a[2])))

    def _reanchored(self, now_s: float, t_sp: float, p: np.ndarray, v: np.ndarray, a: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The plan's setpoint at ``t_sp`` moved (horizontally) with the platform's current prediction.

        The plan is a trajectory relative to the platform's prediction at plan time; flying it relative
        to the latest prediction instead closes the loop on the platform (not on the vehicle) during the
        final approach. Vertical: unchanged (the roof height estimate's noise would enter the descent).
        """
        old = self._plan_prediction
        if old is None or not self.kf.initialised:
            return p, v, a
        new = self._prediction(now_s)
        if new is None:
            return p, v, a
        # after the plan's end: hold its terminal state *relative to the platform* (velocity-matched
        # descent at the touchdown speed), not the absolute extrapolation at the old terminal velocity
        t_q = min(t_sp, self.plan.t_end_s) if self.plan is not None else t_sp
        d = 0.01
        pn, vn = new.predict_many(np.array([t_sp - d, t_sp, t_sp + d]))
        po, vo = old.predict_many(np.array([t_q - d, t_q, t_q + d]))
        an = (vn[2] - vn[0]) / (2.0 * d)
        ao = (vo[2] - vo[0]) / (2.0 * d)
        if not (np.all(np.isfinite(pn)) and np.all(np.isfinite(vn)) and np.all(np.isfinite(po))
                and np.all(np.isfinite(vo))):
            return p, v, a
        h = self._h_axes
        p, v, a = np.array(p, dtype=float), np.array(v, dtype=float), np.array(a, dtype=float)
        if t_sp > t_q and self.plan is not None:
            # past the plan's end (touchdown late, e.g. a height bias): follow the platform at the plan's
            # terminal relative state, but with the vehicle's horizontal acceleration capped at the
            # touchdown tilt budget (matching a 2 m/s^2 turn would touch down tilted ~12 deg): the
            # relative drift this leaves is planned (p, v, a consistent), so the autopilot does not fight it
            p_e, v_e, a_e = self.plan.sample(t_q)
            rel_p, rel_v = p_e - po[1], v_e - vo[1]
            dt = t_sp - t_q
            a_h = an[h]
            cap = self.config.mpc.landing_terminal_accel_max_m_s2
            norm = float(np.hypot(a_h[0], a_h[1]))
            a_v = a_h * (cap / norm) if norm > cap else a_h
            p[h] = pn[1, h] + rel_p[h] + rel_v[h] * dt + 0.5 * (a_v - a_h) * dt * dt
            v[h] = vn[1, h] + rel_v[h] + (a_v - a_h) * dt
            a[h] = a_v
        else:
            p[h] += pn[1, h] - po[1, h]
            v[h] += vn[1, h] - vo[1, h]
            # the acceleration correction may not tilt the vehicle beyond the plan's own tilt or the
            # touchdown tilt budget, whichever is larger (the plan ramps down to the budget)
            lim = max(float(np.hypot(a[h[0]], a[h[1]])), self.config.mpc.landing_terminal_accel_max_m_s2)
            a_new = a[h] + an[h] - ao[h]
            norm = float(np.hypot(a_new[0], a_new[1]))
            a[h] = a_new * (lim / norm) if norm > lim else a_new
        return p, v, a

    def _held_reference(self, now_s: float, veh: tuple[Vec3, Vec3]) -> tuple[Vec3, Vec3, Vec3]:
        """'Keep doing what you are doing' before there is a plan: the state when it started, carried on at
        constant velocity (open loop). Echoing the latest telemetry back as the setpoint closes a loop
        through the link's latency, which is unstable: with 30 ms latency and 20 % loss the vehicle
        oscillated into a tumble before OFFBOARD was even entered."""
        if self._held is None:
            self._held = (now_s, veh[0], veh[1])
        t0, p0, v0 = self._held
        dt = now_s - t0
        return ((p0[0] + v0[0] * dt, p0[1] + v0[1] * dt, p0[2] + v0[2] * dt), v0, (0.0, 0.0, 0.0))

    def _begin(self, now_s: float, veh: tuple[Vec3, Vec3]) -> None:
        snap = self.link.snapshot
        if self._streams_configured < 3 and now_s - self._streams_configured_s > 0.5:
            # three times: SET_MESSAGE_INTERVAL is fire-and-forget here, datagrams can be lost
            self._streams_configured += 1
            self._streams_configured_s = now_s
            self.link.configure_streams()
        if not snap.armed:
            if snap.landed_state == MAV_LANDED_STATE_ON_GROUND and now_s - self._last_arm_request_s > 1.0:
                self._last_arm_request_s = now_s
                self.link.arm()
            return
        if snap.landed_state == MAV_LANDED_STATE_ON_GROUND or snap.flight_mode == "AUTO.TAKEOFF":
            if snap.flight_mode != "AUTO.TAKEOFF" and now_s - self._takeoff_sent_s > 2.0:
                self._takeoff_sent_s = now_s
                self.link.takeoff(self.config.takeoff_altitude_m)
            return
        # airborne: stream "keep doing what you are doing", then ask for OFFBOARD
        if self._stream_since_s is None:
            self._stream_since_s = now_s
            self._held = None
        self._stream(now_s, self._held_reference(now_s, veh))
        if snap.flight_mode != "OFFBOARD" and now_s - self._stream_since_s >= self.config.offboard_warmup_s \
                and now_s - self._last_mode_request_s > 0.5:
            self._last_mode_request_s = now_s
            self.link.set_mode("OFFBOARD")

    def _replan(self, now_s: float, veh: tuple[Vec3, Vec3]) -> bool:
        """Start a replan from the vehicle's state now; False if none could start (no prediction, or
        one is still being solved in the planner thread)."""
        if self._pending is not None:
            return False
        pred = self._prediction(now_s)
        if pred is None:
            return False
        pos, vel, acc = np.array(veh[0]), np.array(veh[1]), np.zeros(3)
        # the telemetry describes the vehicle a little in the past (50 Hz stream, link latency): compare
        # and propagate at its own time, or at speed the vehicle looks metres behind its plan
        t_meas = self.link.position_time_s()
        age = now_s - t_meas if math.isfinite(t_meas) else 0.0
        age = min(max(age, 0.0), 0.2)
        if self.plan is not None:
            p_pl, v_pl, a_pl = self.plan.sample(now_s)
            p_then, v_then, _ = self.plan.sample(now_s - age)
            acc = np.asarray(a_pl, dtype=float)        # continuity of the jerk-limited plan
            tol = (self.config.replan_from_plan_landing_m if self.fsm.mode is MissionMode.LANDING
                   else self.config.replan_from_plan_m)
            if tol > 0 and np.linalg.norm(pos - p_then) <= tol and np.linalg.norm(vel - v_then) <= 2.0 * tol:
                # tracking error is small: replan from the flown plan's state (no noise-driven jumps)
                pos, vel = np.asarray(p_pl, dtype=float), np.asarray(v_pl, dtype=float)
            else:
                pos = pos + vel * age + 0.5 * acc * age * age
                vel = vel + acc * age
        else:
            pos = pos + vel * age
        vk = VehicleKinematics(pos, vel, acc)
        pmode = PlannerMode.LANDING if self.fsm.mode is MissionMode.LANDING else PlannerMode.SEARCHING
        if self._executor is None:
            t0 = time.perf_counter()
            res: PlanResult = self.planner.plan(now_s, vk, pred, pmode)
            self._apply_plan(now_s, pred, pmode, res, time.perf_counter() - t0)
        else:
            # real time: the solve runs beside the loop, which keeps streaming the current plan (a
            # search under CPU load can take 100s of ms; PX4 drops OFFBOARD after COM_OF_LOSS_T)
            self._pending = (now_s, pred, pmode, self._generation,
                             self._executor.submit(self._timed_plan, now_s, vk, pred, pmode))
        return True

    def _timed_plan(self, now_s: float, vk: VehicleKinematics, pred: PlatformPrediction,
                    pmode: PlannerMode) -> tuple[PlanResult, float]:
        t0 = time.perf_counter()
        res = self.planner.plan(now_s, vk, pred, pmode)
        return res, time.perf_counter() - t0

    def _collect_plan(self) -> None:
        """Apply a plan the planner thread has finished (real-time mode)."""
        if self._pending is None or not self._pending[4].done():
            return
        t_plan, pred, pmode, gen, fut = self._pending
        self._pending = None
        if gen != self._generation:
            return                       # solved for a mission that has since been reset
        try:
            res, dt = fut.result()
        except Exception as e:           # the planner never raises on bad numbers; anything else is a bug
            self.log.events.append((t_plan, f"planner thread error: {e!r}"))
            self.planner_failures += 1
            return
        self._apply_plan(t_plan, pred, pmode, res, dt)

    def _apply_plan(self, now_s: float, pred: PlatformPrediction, pmode: PlannerMode, res: PlanResult,
                    dt: float) -> None:
        status = res.status
        vmax = self.config.max_vehicle_speed_m_s
        if status is PlanStatus.SOLVED and res.plan is not None:
            h = self._h_axes
            v_h = np.hypot(res.plan.velocity_m_s[:, h[0]], res.plan.velocity_m_s[:, h[1]])
            p_speed = math.hypot(pred.velocity_m_s[h[0]], pred.velocity_m_s[h[1]])
            if float(np.max(v_h)) > vmax or p_speed > vmax:
                # the rendezvous needs more speed than this vehicle has (the platform outruns it):
                # infeasible for the mission logic, which aborts (climb and hold) instead of chasing
                status = PlanStatus.INFEASIBLE
                res = dataclasses.replace(res, status=status, plan=None)
        if status is PlanStatus.SOLVED and res.plan is not None:
            self.plan = res.plan
            self._plan_prediction = pred
            self.planner_failures = 0
            self.platform_reachable = True
            if self.fsm.mode is not MissionMode.ABORT:
                self._climb = None
        elif status is PlanStatus.FINAL_APPROACH:
            self.final_approach = True
        elif self._hold_on_failure(now_s, pred, status):
            pass
        else:
            self.planner_failures += 1
            if status is PlanStatus.INFEASIBLE:
                self._infeasible_in_a_row += 1
            # unreachable: the planner finds no feasible rendezvous for a while (not one bad replan)
            self.platform_reachable = self._infeasible_in_a_row < self.config.mission.max_planner_failures
        if status is not PlanStatus.INFEASIBLE:
            self._infeasible_in_a_row = 0
        self.log.plans.append(PlanRecord(now_s, status.value, res.solve_time_s or dt, res.h_s, res.t_go_s,
                                         pmode.value, res.plan if status is PlanStatus.SOLVED else None))

    def _hold_on_failure(self, now_s: float, pred: PlatformPrediction, status: PlanStatus) -> bool:
        """A landing plan failed close to the roof (e.g. the platform turns harder than the vehicle can
        follow): hold above the roof and wait for a calm moment instead of counting towards ABORT.
        Not for a platform faster than the vehicle (that is unreachable, and aborts)."""
        gc = self.config.touchdown_gate
        if not (gc.enabled and self.config.kind in (GuidanceKind.MPC, GuidanceKind.MPC_FIXED_H)
                and self.fsm.mode is MissionMode.LANDING
                and self.gate.state in (GateState.PENDING, GateState.COMMITTED)):
            return False
        veh = self.vehicle_enu()
        h = self._h_axes
        p_speed = math.hypot(pred.velocity_m_s[h[0]], pred.velocity_m_s[h[1]])
        if veh is None or p_speed > 0.8 * self.config.max_vehicle_speed_m_s:
            return False
        pp, _ = pred.predict(now_s)
        if math.hypot(veh[0][h[0]] - pp[h[0]], veh[0][h[1]] - pp[h[1]]) > gc.hold_on_failure_distance_m:
            return False
        self.gate.hold(now_s)
        self._start_hold(now_s, veh)
        self.log.events.append((now_s, f"touchdown gate: hold {gc.hold_height_m:g} m above the roof "
                                       f"(landing plan {status.value})"))
        return True

    def close(self) -> None:
        """Stop the planner thread (real-time mode); idempotent."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
            self._pending = None

    def _baseline_step(self, now_s: float, veh: tuple[Vec3, Vec3]) -> None:
        est = self.kf.predict(now_s)
        cmd = self.baseline.update(now_s, veh[0], veh[1], est)
        self._stream(now_s, (cmd.position_m, cmd.velocity_m_s, cmd.acceleration_m_s2))

    # ------------------------------------------------------------------ output
    def _flared(self, now_s: float, sp: tuple[Vec3, Vec3, Vec3]) -> tuple[Vec3, Vec3, Vec3]:
        """The touchdown flare's transform of a LANDING setpoint (MPC kinds; see companion.mission.flare)."""
        fl = self.flare
        if (not self.config.touchdown_flare.enabled or self.fsm.mode is not MissionMode.LANDING
                or self.config.kind is GuidanceKind.BASELINE or self._veh is None):
            return sp
        if self.gate.state in (GateState.HOLDING, GateState.EXPIRED):
            # holding means "not now": a hold low over the roof after a balk is no touchdown to flare
            # (capped at 3.5 deg in a 0.9 m/s^2 turn, the vehicle drifted 0.5 m off the roof and touched
            # down there on the next descent: campaign_ab #724, #130)
            fl.reset()
            return sp
        pred = self._prediction(now_s)
        if pred is None:
            return sp
        up = self.config.mpc.up_axis
        pp, vp = pred.predict(now_s)
        (pv, vv) = self._veh
        height = float(pv[up] - pp[up])
        descent = float(vp[up] - vv[up])
        if fl.active and height > self.config.touchdown_flare.max_height_m + 0.5:
            fl.reset()                      # went back up (balk, missed approach): start afresh
        was = fl.active
        out = fl.apply(now_s, sp[0], sp[1], sp[2], self.disturbance.estimate_m_s2, height, descent)
        if out.active and not was:
            d = self.disturbance.estimate_m_s2 or (0.0, 0.0)
            cap, drag = self.config.touchdown_flare.max_tilt_deg, math.hypot(d[0], d[1])
            self.log.events.append((now_s, f"touchdown flare: {height:.2f} m above the roof, thrust tilt"
                                           f" capped at {cap:g} deg (drag {drag:.2f} m/s^2)"))
        return out.position_m, out.velocity_m_s, out.acceleration_m_s2

    def _off_roof_floor(self, now_s: float, sp: tuple[Vec3, Vec3, Vec3]) -> tuple[Vec3, Vec3, Vec3]:
        """SEARCHING / LANDING (MPC kinds): lift a setpoint below ``off_roof_floor_m`` above the touchdown
        point while the vehicle is away from the roof (``off_roof_floor_radius_m``); no descent there."""
        c = self.config
        if (c.off_roof_floor_m <= 0.0 or c.kind is GuidanceKind.BASELINE or self._veh is None
                or self.fsm.mode not in (MissionMode.SEARCHING, MissionMode.LANDING)):
            return sp
        pred = self._prediction(now_s)
        if pred is None:
            return sp
        up = c.mpc.up_axis
        h = self._h_axes
        pp, _ = pred.predict(now_s)
        pv = self._veh[0]
        d = math.hypot(pv[h[0]] - pp[h[0]], pv[h[1]] - pp[h[1]])
        r0, r1 = c.off_roof_floor_radius_m
        w = min(1.0, max(0.0, (d - r0) / (r1 - r0)))
        floor = float(pp[up]) + w * c.off_roof_floor_m
        p, v, a = sp
        if w <= 0.0 or not (p[up] < floor):
            return sp
        p, v, a = list(p), list(v), list(a)
        p[up], v[up], a[up] = floor, max(v[up], 0.0), max(a[up], 0.0)
        if not self.floor_active_s or now_s - self.floor_active_s[-1] > 1.0:
            lift = w * c.off_roof_floor_m
            self.log.events.append((now_s, f"off-roof floor: setpoint lifted to {lift:.2f} m above the roof "
                                           f"({d:.1f} m off it)"))
        self.floor_active_s.append(now_s)
        return (p[0], p[1], p[2]), (v[0], v[1], v[2]), (a[0], a[1], a[2])

    def _setpoint_due(self, now_s: float) -> bool:
        """A setpoint is due at ``now_s`` (the loop runs faster than the setpoint stream)."""
        return now_s - self._last_sp_s >= 1.0 / self.config.setpoint_rate_hz - 1e-9

    def _stream(self, now_s: float, sp: tuple[Vec3, Vec3, Vec3]) -> None:
        if not self._setpoint_due(now_s):
            return
        p, v, a = self._off_roof_floor(now_s, self._flared(now_s, sp))
        c = self.config
        ok = (all(math.isfinite(x) for x in (*p, *v, *a))
              and math.sqrt(sum(x * x for x in v)) <= c.max_setpoint_speed_m_s
              and max(abs(x) for x in a) <= c.max_setpoint_accel_m_s2)
        if not ok:
            if self._last_sp is None:
                return
            p, v, a = self._last_sp[0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
            self.log.events.append((now_s, "setpoint refused: non-finite or out of limits"))
        self._last_sp_s = now_s
        self._last_sp = (p, v, a)
        snap = self.link.snapshot
        if self.link.send_setpoint(snap.time_boot_ms, enu_to_ned(p), enu_to_ned(v), enu_to_ned(a)):
            self.log.setpoints.append(SetpointRecord(now_s, p, v, a))
