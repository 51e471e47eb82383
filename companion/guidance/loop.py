"""The guidance loop: its parts stepped in a fixed order on a given clock.

``Guidance.step(now_s)``, at ``loop_rate_hz``: the link is polled; the platform source takes what arrived;
the vehicle's state, the reach watchdogs and the touchdown gate's observations make the mission inputs; the
mode machine steps; then the mode's action: BEGINNING / ABORT / ENDING procedures, or in SEARCHING / LANDING
the touchdown phase, the replan schedule and the plan's reference, shaped and streamed as
SET_POSITION_TARGET_LOCAL_NED. Planning works in the scenario/ENU frame; the link speaks NED (the
conversions are ``companion.common.frames``').

Safety: every setpoint is finite and within the configured limits or it is not sent (the last good one is
held); a failed solve keeps the last valid plan; ABORT climbs and holds.
"""

from __future__ import annotations

import math

from companion.baseline import PrecisionLandingBaseline
from companion.estimation.platform_kf import PlatformKalmanFilter
from companion.guidance.config import GuidanceConfig
from companion.guidance.planning import Replanner, Solve
from companion.guidance.prediction import PlatformPredictor
from companion.guidance.procedures import Procedures
from companion.guidance.reach import ReachWatch
from companion.guidance.records import GuidanceLog, Setpoint
from companion.guidance.shaping import SetpointShaper
from companion.guidance.sources import PlatformSource
from companion.guidance.touchdown import TouchdownPhase
from companion.guidance.vehicle import MAV_LANDED_STATE_ON_GROUND, VehicleState, tilt_deg, vehicle_enu
from companion.link.protocol import GuidanceLink
from companion.mission.flare import DisturbanceObserver
from companion.mission.modes import MissionInputs, MissionMode, MissionStateMachine, Transition
from companion.mission.touchdown_gate import GateState
from companion.mpc import PlanStatus, PlatformPrediction


class Guidance:
    """The companion's landing guidance over one link, its platform estimate from ``source``."""

    def __init__(self, config: GuidanceConfig, link: GuidanceLink, source: PlatformSource,
                 log: GuidanceLog, t0_s: float = 0.0) -> None:
        self.config, self.link, self.source, self.log = config, link, source, log
        self.fsm = MissionStateMachine(config.mission, t0_s)
        self._predictor = PlatformPredictor(config)
        fl = config.touchdown_flare
        self.disturbance = DisturbanceObserver(fl.observer_time_constant_s, fl.max_sample_gap_s,
                                               up_axis=config.mpc.up_axis)
        self.replanner = Replanner(config, log)
        self.touchdown = TouchdownPhase(config, log, self.replanner, self.prediction, self.disturbance)
        self.shaper = SetpointShaper(config, log)
        self.procedures = Procedures(config)
        self.reach = ReachWatch(config, log)
        self.baseline = PrecisionLandingBaseline(config.baseline)
        self._veh: VehicleState | None = None
        self._land_requested = self._abort_requested = self._reset_requested = False

    # ------------------------------------------------------------------ operator commands and views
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

    @property
    def kf(self) -> PlatformKalmanFilter:
        return self.source.kf

    def vehicle_enu(self) -> VehicleState | None:
        return vehicle_enu(self.link.snapshot, self.kf, self.config)

    def prediction(self, now_s: float) -> PlatformPrediction | None:
        return self._predictor.predict(self.kf, now_s)

    def close(self) -> None:
        """Stop the worker threads (real time); idempotent."""
        self.source.close()
        self.replanner.close()

    # ------------------------------------------------------------------ the loop
    def step(self, now_s: float) -> None:
        link = self.link
        link.poll(now_s)
        if self.source.ingest(now_s, link, self.fsm.mode):
            self.replanner.wanted = True
        snap = link.snapshot
        veh = self._veh = self.vehicle_enu()
        if veh is not None:      # the drag estimate (a new velocity sample: the observer skips repeats)
            self.disturbance.update(snap.position_rx_s, veh[1], snap.roll_rad, snap.pitch_rad, snap.yaw_rad)
        est = self.kf.predict(now_s) if self.kf.initialised else None
        dist = height = None
        if veh is not None and est is not None and est.valid:
            dist = math.hypot(veh[0][0] - est.position_m[0], veh[0][1] - est.position_m[1])
            height = veh[0][2] - est.position_m[2]
            self.log.platform_estimates.append((now_s, est.position_m, est.velocity_m_s))
        tilt = tilt_deg(snap.roll_rad, snap.pitch_rad)
        self.touchdown.gate.observe(now_s, (est.acceleration_m_s2[0], est.acceleration_m_s2[1])
                                    if est is not None and est.valid else None, tilt)
        mode = self.fsm.mode
        self.reach.watch(now_s, mode, dist, height, tilt)
        landed = snap.landed_state == MAV_LANDED_STATE_ON_GROUND
        rp = self.replanner
        inputs = MissionInputs(
            now_s=now_s, land_requested=self._land_requested, abort_requested=self._abort_requested,
            reset_requested=self._reset_requested, modules_ready=snap.armed and snap.flight_mode == "OFFBOARD",
            last_platform_update_s=self.source.last_update_s,
            last_telemetry_s=snap.position_rx_s if math.isfinite(snap.position_rx_s) else None,
            distance_to_platform_m=dist, height_above_roof_m=height,
            # the autopilot's land detector cannot tell a roof at ground level from the ground: accept its
            # "landed" only when our own relative estimate puts us over the roof
            touchdown_detected=(landed and mode is MissionMode.LANDING and dist is not None
                                and dist <= self.config.touchdown_max_offset_m),
            landed_off_platform=self.reach.landed_off_platform(now_s, mode, landed, dist), tilt_deg=tilt,
            consecutive_planner_failures=rp.failures,
            platform_reachable=rp.reachable and not self.reach.out_of_reach,
            touchdown_gate_expired=self.touchdown.gate.state is GateState.EXPIRED,
            offboard_active=snap.flight_mode == "OFFBOARD", **self.source.mission_inputs(now_s, link, mode))
        self._land_requested = self._abort_requested = self._reset_requested = False
        solve = rp.collect()
        if solve is not None:
            self._apply(solve)
        self.fsm.config = self.source.mission_config
        tr = self.fsm.step(inputs)
        if tr is not None:
            self.log.event(now_s, f"{tr.mode.name}: {tr.reason.name}")
            self._on_transition(now_s, tr)
        self._act(now_s, veh)

    def _on_transition(self, now_s: float, tr: Transition) -> None:
        gate_was, held = self.touchdown.on_transition(now_s)
        if held:
            self.procedures.restart_carry_on()      # no plan after a hold: carry on from where the vehicle is
        rp, pr = self.replanner, self.procedures
        if tr.mode is MissionMode.BEGINNING:
            rp.reset()
            pr.stream_since_s = None
            self.baseline.reset()
            pr.climb = None
        elif tr.mode is MissionMode.ABORT:
            pr.enter_abort(now_s, self.vehicle_enu(), self.shaper.last)
        elif tr.mode is MissionMode.LANDING:
            rp.wanted = True                        # replan at once with the landing objective
        elif tr.mode is MissionMode.SEARCHING and tr.from_mode is MissionMode.LANDING:
            # after a hold (or a flown-out final approach) the landing plan and its committed touchdown time
            # are in the past: flown on in SEARCHING, its extrapolation leads below the roof
            t_sp = now_s + self.config.setpoint_lead_s
            if (gate_was not in (GateState.PENDING, GateState.COMMITTED) or rp.final_approach
                    or rp.plan is None or t_sp >= rp.plan.t_end_s):
                self._recover(now_s, f"back to SEARCHING ({tr.reason.value})")
        self.reach.on_transition(now_s, tr)
        self.source.on_transition(now_s, tr)

    def _recover(self, now_s: float, why: str) -> None:
        """No usable plan in SEARCHING: forget the plan and the committed touchdown time, brake and climb to
        at least ``recovery_height_m`` above the roof, replan at once."""
        veh = self._veh if self._veh is not None else self.vehicle_enu()
        self.replanner.drop()
        if veh is None:
            return
        pred = self.prediction(now_s)
        roof = pred.roof_height_m if pred is not None else veh[0][self.config.mpc.up_axis]
        pr = self.procedures
        pr.start_climb(now_s, veh, roof + self.config.recovery_height_m, self.shaper.last)
        assert pr.climb is not None
        self.log.event(now_s, f"recovery: {why}, landing plan dropped; brake and climb to "
                              f"{pr.climb.target_height_m - roof:.1f} m above the roof")

    def _apply(self, solve: Solve) -> None:
        def excuse(pred: PlatformPrediction, status: PlanStatus) -> bool:
            return self.touchdown.hold_on_failure(solve.t_s, pred, status, self.fsm.mode, self.vehicle_enu)
        if self.replanner.apply(solve, excuse) and self.fsm.mode is not MissionMode.ABORT:
            self.procedures.climb = None

    def _replan(self, now_s: float, veh: VehicleState) -> bool:
        """Start a replan; False if none could start (no prediction, or the planner thread is busy)."""
        rp = self.replanner
        if rp.busy:
            return False
        pred = self.prediction(now_s)
        if pred is None:
            return False
        solve = rp.start(now_s, veh, pred, self.fsm.mode is MissionMode.LANDING, self.link.position_time_s())
        if solve is not None:
            self._apply(solve)
        return True

    def _stream(self, now_s: float, sp: Setpoint) -> None:
        sh = self.shaper
        if not sh.due(now_s):
            return
        mode = self.fsm.mode
        sp = sh.off_roof_floor(now_s, self.touchdown.flared(now_s, sp, mode, self._veh), mode, self._veh,
                               self.prediction)
        sh.send(now_s, sp, self.link)

    def _act(self, now_s: float, veh: VehicleState | None) -> None:
        mode, pr, rp = self.fsm.mode, self.procedures, self.replanner
        if mode is MissionMode.IDLE or veh is None:
            return
        if mode is MissionMode.ENDING:
            pr.end(now_s, self.link)
            return
        if mode is MissionMode.BEGINNING:
            pr.begin(now_s, veh, self.link, self._stream)
            return
        if mode is MissionMode.ABORT:
            pr.abort(now_s, veh, self.link, self._stream, self.shaper.last)
            return
        if not self.config.kind.plans:
            cmd = self.baseline.update(now_s, veh[0], veh[1], self.kf.predict(now_s))
            self._stream(now_s, (cmd.position_m, cmd.velocity_m_s, cmd.acceleration_m_s2))
            return
        if mode is MissionMode.LANDING and self.touchdown.enabled:
            st = self.touchdown.step(now_s, veh, self.shaper.last, self.shaper.due(now_s))
            if st.out_of_reach:
                self.reach.out_of_reach = True
            if st.holding:
                rp.wanted = False
            if st.handled:
                if st.setpoint is not None:
                    self._stream(now_s, st.setpoint)
                return
        if mode is MissionMode.SEARCHING and rp.plan is not None and \
                now_s + self.config.setpoint_lead_s > rp.plan.t_end_s:
            # a SEARCHING plan flown past its end extrapolates its touchdown state: replan from scratch
            self._recover(now_s, "the plan ran out before LANDING")
        if rp.wanted and not rp.final_approach:
            if self._replan(now_s, veh) or not rp.busy:
                rp.wanted = False
        else:
            rp.wanted = False
        if rp.plan is None:
            self._stream(now_s, pr.climb_reference(now_s) if pr.climb is not None else pr.carry_on(now_s, veh))
        elif self.shaper.due(now_s):
            latest = (lambda: self.prediction(now_s) if self.kf.initialised else None)
            self._stream(now_s, rp.reference(now_s, latest))
