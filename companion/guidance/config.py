"""The guidance's settings (SI units): one frozen value, validated where the app config is loaded.

The parameters, their units and ranges are described in docs/guidance.md; the reasons for the defaults
are there too. Frames: the guidance plans in the scenario/ENU frame (z up).
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

from companion.baseline import PrecisionLandingConfig
from companion.estimation.platform_kf import PlatformKfConfig, PredictionModel
from companion.guidance.budget import BudgetConfig
from companion.guidance.vehicle_spec import DerivedLimits, VehicleSpec, derive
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
    vehicle: what the vehicle can do (``VehicleSpec``, ``[vehicle]``); touchdown_attitude_deg: the touchdown's
        roll and pitch limit (``[limits] attitude_deg``). Every threshold that depends on them is derived
        from them when the config is built (``companion.guidance.vehicle_spec.derive``), whatever the
        sub-configs held: ``mpc.max_speed_m_s``, the touchdown gate's and flare's tilts,
        ``mission.missed_approach_tilt_deg``, and the read-only ``max_vehicle_speed_m_s`` (a plan or a
        platform faster than this is infeasible), ``vehicle_ballistic_coefficient_kg_m2``,
        ``max_setpoint_speed_m_s``, ``max_setpoint_accel_m_s2``, ``strain_tilt_deg``.
    max_setpoint_speed_factor, max_setpoint_accel_factor: a setpoint faster than this many times the vehicle's
        speed limit, or asking for more than this many times its tilt-limited acceleration on an axis, is not
        sent (5/3: 20 m/s for 12 m/s; 1.165: 8.0 m/s^2 for 35 deg).
    strain_tilt_fraction: the reach watchdog's strain tilt over the vehicle's tilt limit (6/7: 30 of 35 deg).
    speed_reserve_accel_m_s2: the horizontal acceleration the tilt limit must still leave beyond the drag at
        the plans' top speed, m/s^2 (0: plans up to the autopilot's speed limit); it lowers the derived
        ``mpc.max_speed_m_s`` (``VehicleSpec.top_speed_with_reserve_m_s``) and with it the rendezvous test.
    unreachable_confirm_updates: SEARCHING, this many platform updates in a row with no rendezvous within the
        vehicle's limits (``companion.guidance.feasibility``): the platform is out of reach (one noisy fix
        does not abort).
    plan_in_thread: solve replans (and detect frames) on worker threads while the loop keeps streaming
        (real time); False solves inline (lockstep: deterministic).
    takeoff_altitude_m: ground start: AUTO.TAKEOFF to this height above home.
    abort_climb_m: ABORT brakes and climbs this much above the current altitude (``safe_climb``), then holds.
    recovery_height_m: back in SEARCHING without a usable plan (the landing plan's end has passed), brake
        and climb to at least this height above the roof until a new plan.
    max_landing_exits, max_recapture_s, max_search_s, strain_*: the platform is out of reach (ABORT) when it
        got away (LANDING -> SEARCHING) this many times, or is not back in landing range this long after it
        got away, or SEARCHING lasts this long without reaching landing range, or the vehicle spends
        max_strain_s at strain_tilt_deg of tilt low (strain_height_m) beside the roof (strain_distance_m), or
        no rendezvous exists (unreachable_confirm_updates).
    off_roof_floor_m, off_roof_floor_radius_m: SEARCHING / LANDING setpoints never go lower than this above
        the touchdown point while the vehicle is farther than the radius from the roof (linear in between).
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
    vehicle_ballistic_coefficient_kg_m2 (derived): horizontal drag model (PX4: EKF2_BCOEF_XY) for the gate's
        prediction of the wind's tilt at touchdown.
    """

    kind: GuidanceKind = GuidanceKind.MPC
    loop_rate_hz: float = 100.0
    setpoint_rate_hz: float = 50.0
    setpoint_lead_s: float = 0.02
    accel_lead_s: float = 0.05
    plan_in_thread: bool = False
    vehicle: VehicleSpec = field(default_factory=VehicleSpec)
    touchdown_attitude_deg: float = 6.0
    max_setpoint_speed_factor: float = 5.0 / 3.0
    max_setpoint_accel_factor: float = 1.165
    strain_tilt_fraction: float = 6.0 / 7.0
    speed_reserve_accel_m_s2: float = 0.0
    unreachable_confirm_updates: int = 3
    takeoff_altitude_m: float = 5.0
    abort_climb_m: float = 5.0
    safe_climb: SafeClimbConfig = field(default_factory=SafeClimbConfig)
    recovery_height_m: float = 3.0
    max_landing_exits: int = 3
    max_recapture_s: float = 20.0
    max_search_s: float = 45.0
    strain_height_m: float = 3.0
    strain_distance_m: float = 3.0
    max_strain_s: float = 4.0
    off_roof_floor_m: float = 0.5
    off_roof_floor_radius_m: tuple[float, float] = (2.0, 4.0)
    fixed_h_s: float = 0.1
    fixed_h_knots: int = 200
    gear_height_m: float = 0.08
    replan_from_plan_m: float = 1.0
    replan_from_plan_landing_m: float = 1.0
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
    baseline: PrecisionLandingConfig = field(default_factory=PrecisionLandingConfig)
    budget: BudgetConfig = field(default_factory=BudgetConfig)
    derived: DerivedLimits = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = derive(self.vehicle, self.touchdown_attitude_deg, self.max_setpoint_speed_factor,
                   self.max_setpoint_accel_factor, self.strain_tilt_fraction, self.speed_reserve_accel_m_s2)
        if not (isinstance(self.unreachable_confirm_updates, int) and self.unreachable_confirm_updates >= 1):
            raise ValueError(f"GuidanceConfig.unreachable_confirm_updates: expected an integer >= 1, got "
                             f"{self.unreachable_confirm_updates!r}")
        t = d.tilt_deg
        for name, value in (
            ("derived", d),
            ("mpc", dataclasses.replace(self.mpc, max_speed_m_s=d.max_speed_m_s)),
            ("touchdown_gate", dataclasses.replace(
                self.touchdown_gate, max_tilt_deg=t("touchdown_gate.max_tilt_deg"),
                flared_max_tilt_deg=t("touchdown_gate.flared_max_tilt_deg"),
                timeout_max_tilt_deg=t("touchdown_gate.timeout_max_tilt_deg"),
                hold_in_wind_deg=t("touchdown_gate.hold_in_wind_deg"))),
            ("touchdown_flare", dataclasses.replace(self.touchdown_flare,
                                                    max_tilt_deg=t("touchdown_flare.max_tilt_deg"))),
            ("mission", dataclasses.replace(self.mission,
                                            missed_approach_tilt_deg=t("mission.missed_approach_tilt_deg"))),
        ):
            object.__setattr__(self, name, value)

    # derived from ``vehicle`` (read-only: set the vehicle, not these)
    @property
    def max_vehicle_speed_m_s(self) -> float:
        return self.derived.max_speed_m_s

    @property
    def vehicle_ballistic_coefficient_kg_m2(self) -> float:
        return self.derived.ballistic_coefficient_kg_m2

    @property
    def max_setpoint_speed_m_s(self) -> float:
        return self.derived.max_setpoint_speed_m_s

    @property
    def max_setpoint_accel_m_s2(self) -> float:
        return self.derived.max_setpoint_accel_m_s2

    @property
    def strain_tilt_deg(self) -> float:
        return self.derived.strain_tilt_deg

    @property
    def horizontal_axes(self) -> list[int]:
        """The horizontal axes (a list: numpy fancy indexing)."""
        return [ax for ax in range(3) if ax != self.mpc.up_axis]
