"""The guidance's settings (SI units): one frozen value, validated where the app config is loaded.

The parameters, their units and ranges are described in docs/guidance.md; the reasons for the defaults
are there too. Frames: the guidance plans in the scenario/ENU frame (z up).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from companion.baseline import PrecisionLandingConfig
from companion.estimation.platform_kf import PlatformKfConfig, PredictionModel
from companion.guidance.budget import BudgetConfig
from companion.mission.flare import FlareConfig
from companion.mission.modes import MissionConfig
from companion.mission.safe_climb import SafeClimbConfig
from companion.mission.touchdown_gate import TouchdownGateConfig
from companion.mpc import MpcConfig


class GuidanceKind(enum.Enum):
    MPC = "mpc"                    # variable sampling time (the paper)
    MPC_FIXED_H = "mpc_fixed_h"    # same planner, fixed sampling time (benchmark baseline)
    BASELINE = "baseline"          # PX4/ArduPilot-style precision landing (the peer)

    @property
    def plans(self) -> bool:
        """Flies the MPC planner (and with it the touchdown gate, flare and off-roof floor)."""
        return self is not GuidanceKind.BASELINE


@dataclass(frozen=True)
class GuidanceConfig:
    """Guidance loop settings (SI units); see docs/guidance.md for each.

    kind: which planner flies the approach. loop_rate_hz: ``step`` call rate, Hz.
    setpoint_rate_hz: SET_POSITION_TARGET_LOCAL_NED rate, Hz (PX4 needs > 2 Hz).
    setpoint_lead_s: the plan is sampled this far ahead of now: a setpoint is flown until the next one
        replaces it, a link and a control tick later.
    accel_lead_s: the acceleration feed-forward is sampled this much further ahead: the autopilot's tilt
        follows a commanded acceleration ~0.1-0.2 s late; larger leads overshoot in turns.
    max_vehicle_speed_m_s: the vehicle's top horizontal speed (PX4: MPC_XY_VEL_MAX): a plan or a platform
        faster than this is infeasible.
    plan_in_thread: solve replans (and detect frames) on worker threads while the loop keeps streaming
        (real time); False solves inline (lockstep: deterministic).
    takeoff_altitude_m: ground start: AUTO.TAKEOFF to this height above home.
    abort_climb_m: ABORT brakes and climbs this much above the current altitude (``safe_climb``), then holds.
    recovery_height_m: back in SEARCHING without a usable plan (the landing plan's end has passed), brake
        and climb to at least this height above the roof until a new plan.
    max_landing_exits, max_recapture_s, max_search_s, strain_*: the platform is out of reach (ABORT) when it
        got away (LANDING -> SEARCHING) this many times, or is not back in landing range this long after it
        got away, or SEARCHING lasts this long without reaching landing range, or the vehicle spends
        max_strain_s at strain_tilt_deg of tilt low (strain_height_m) beside the roof (strain_distance_m).
    off_roof_floor_m, off_roof_floor_radius_m: SEARCHING / LANDING setpoints never go lower than this above
        the touchdown point while the vehicle is farther than the radius from the roof (linear in between).
    max_setpoint_speed_m_s, max_setpoint_accel_m_s2: a setpoint beyond these is not sent.
    fixed_h_s, fixed_h_knots: sampling time and knots of the fixed-h baseline (its horizon is their product).
    gear_height_m: height of the vehicle's reference point above the bottom of its landing gear.
    replan_from_plan_m, replan_from_plan_landing_m: replan from the flown plan's state (not the measured one)
        while the vehicle is within this distance (and twice this in m/s) of it, in SEARCHING / LANDING.
    touchdown_max_offset_m: the autopilot's landed state counts as touchdown only this close (horizontally)
        to the platform estimate.
    radar_height, radar_max_height_m, radar_footprint_m, radar_gate_m: over the roof, the height above it
        comes from the radar (DISTANCE_SENSOR) when it is below the maximum height, the vehicle within the
        footprint of the roof centre and the radar within the gate of the estimated height.
    reanchor_final_approach: fly the final approach relative to the platform's latest prediction.
    touchdown_gate, touchdown_flare: see companion.mission.touchdown_gate / companion.mission.flare.
    budget: the CPU budget's degraded mode (real time; ``companion.guidance.budget``).
    vehicle_ballistic_coefficient_kg_m2: horizontal drag model (PX4: EKF2_BCOEF_XY) for the gate's
        prediction of the wind's tilt at touchdown.
    """

    kind: GuidanceKind = GuidanceKind.MPC
    loop_rate_hz: float = 100.0
    setpoint_rate_hz: float = 50.0
    setpoint_lead_s: float = 0.02
    accel_lead_s: float = 0.05
    plan_in_thread: bool = False
    max_vehicle_speed_m_s: float = 15.0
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
    budget: BudgetConfig = field(default_factory=BudgetConfig)

    @property
    def horizontal_axes(self) -> list[int]:
        """The horizontal axes (a list: numpy fancy indexing)."""
        return [ax for ax in range(3) if ax != self.mpc.up_axis]
