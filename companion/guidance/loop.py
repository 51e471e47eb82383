"""The guidance loop: its parts stepped in a fixed order (``Guidance.step(now_s)``, at ``loop_rate_hz``).

Poll the link; the platform source takes what arrived; vehicle state, reach watchdogs and the gate's
observations make the mission inputs; the mode machine steps (the link reports the mode, ``announce``); then
the mode's action: the BEGINNING / ABORT / ENDING procedures, or in SEARCHING / LANDING the touchdown phase,
the replan schedule and the plan's reference, shaped and streamed (ENU here, NED on the link).
"""

from __future__ import annotations

from companion.baseline import PrecisionLandingBaseline
from companion.common.clock import Clock
from companion.estimation.platform_kf import PlatformKalmanFilter
from companion.guidance.announce import mission_status
from companion.guidance.config import GuidanceConfig
from companion.guidance.inputs import OperatorRequests, mission_inputs, relative_geometry, relative_rates
from companion.guidance.planning import Replanner, Solve
from companion.guidance.prediction import PlatformPredictor
from companion.guidance.procedures import Procedures
from companion.guidance.reach import ReachWatch
from companion.guidance.records import GuidanceLog, Setpoint
from companion.guidance.shaping import SetpointShaper, StreamFiller
from companion.guidance.sources import PlatformSource
from companion.guidance.touchdown import TouchdownPhase
from companion.guidance.vehicle import MAV_LANDED_STATE_ON_GROUND, VehicleState, tilt_deg, vehicle_enu
from companion.link.protocol import GuidanceLink
from companion.mission.modes import MissionMode, MissionStateMachine, Transition
from companion.mission.touchdown_gate import GateState
from companion.mpc import PlanStatus, PlatformPrediction


class Guidance:
    """The companion's landing guidance over one link, its platform estimate from ``source``."""

    def __init__(self, config: GuidanceConfig, link: GuidanceLink, source: PlatformSource,
                 log: GuidanceLog, t0_s: float = 0.0) -> None:
        self.config, self.link, self.source, self.log = config, link, source, log
        self.fsm = MissionStateMachine(config.mission, t0_s)
        self._predictor = PlatformPredictor(config)
        self.replanner = Replanner(config, log)
        self.touchdown = TouchdownPhase(config, log, self.replanner, self.prediction)
        self.shaper = SetpointShaper(config, log)
        self.procedures = Procedures(config)
        self.reach = ReachWatch(config, log)
        self.baseline = PrecisionLandingBaseline(config.baseline)
        self._veh: VehicleState | None = None
        self.requests = OperatorRequests()
        self.filler: StreamFiller | None = None         # real time: the stream's own thread (``fill_stream``)

    def fill_stream(self, clock: Clock) -> None:
        """Real time: fill the setpoint slots the loop is late for from a thread of the stream's own
        (``SetpointShaper.fill``), on ``clock``: the clock ``step`` is called with."""
        if self.filler is None and self.config.budget.fill_max_s > 0.0:
            self.filler = StreamFiller(self.shaper, self.link, clock)

    def request_land(self) -> None:
        self.requests.land = True

    def request_abort(self) -> None:
        self.requests.abort = True

    def request_reset(self) -> None:
        self.requests.reset = True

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

    def close(self) -> None:          # the worker threads (real time); idempotent
        if self.filler is not None:
            self.filler.close()
        self.source.close()
        self.replanner.close()

    def step(self, now_s: float) -> None:
        if self.source.sheds(now_s):        # a tick the CPU budget's degraded mode gives up (real time)
            return
        link, rp = self.link, self.replanner
        link.poll(now_s)
        fresh = self.source.ingest(now_s, link, self.fsm.mode)
        rp.wanted = rp.wanted or fresh
        snap = link.snapshot
        veh = self._veh = self.vehicle_enu()
        if veh is not None:      # the drag estimate (a new velocity sample: the observer skips repeats)
            self.touchdown.disturbance.update(snap.position_rx_s, veh[1], snap.roll_rad, snap.pitch_rad,
                                              snap.yaw_rad)
        est = self.kf.predict(now_s) if self.kf.initialised else None
        (dist, height), (closing, descent) = relative_geometry(veh, est), relative_rates(veh, est)
        if dist is not None and est is not None:
            self.log.platform_estimates.append((now_s, est.position_m, est.velocity_m_s))
        tilt = tilt_deg(snap.roll_rad, snap.pitch_rad)
        self.touchdown.gate.observe(now_s, (est.acceleration_m_s2[0], est.acceleration_m_s2[1])
                                    if est is not None and est.valid else None, tilt)
        mode = self.fsm.mode
        self.reach.watch(now_s, mode, dist, height, tilt, veh, est if fresh else None,
                         planned=rp.plan is not None and now_s < rp.plan.t_end_s)
        landed = snap.landed_state == MAV_LANDED_STATE_ON_GROUND
        inputs = mission_inputs(
            now_s, snap, mode, self.requests.take(), distance_m=dist, height_m=height, tilt_deg=tilt,
            closing_m_s=closing, descent_m_s=descent, last_platform_update_s=self.source.last_update_s,
            landed_off_platform=self.reach.landed_off_platform(now_s, mode, landed, dist),
            planner_failures=rp.failures, platform_reachable=rp.reachable and not self.reach.out_of_reach,
            gate_expired=self.touchdown.gate.state is GateState.EXPIRED,
            touchdown_max_offset_m=self.config.touchdown_max_offset_m,
            extra=self.source.mission_inputs(now_s, link, mode))
        if (solve := rp.collect()) is not None:
            self._apply(solve)
        self.fsm.config = self.source.mission_config
        tr = self.fsm.step(inputs)
        link.report_mission(mission_status(self.fsm.mode, tr))     # every step: a new link learns it too
        if tr is not None:
            self.log.event(now_s, f"{tr.mode.name}: {tr.reason.name}")
            self._on_transition(now_s, tr)
        self._act(now_s, veh)

    def _on_transition(self, now_s: float, tr: Transition) -> None:
        gate_was, held = self.touchdown.on_transition(now_s)
        if held:
            self.procedures.restart_carry_on()      # no plan after a hold: carry on from where the vehicle is
        rp, pr = self.replanner, self.procedures
        if tr.mode in (MissionMode.ENDING, MissionMode.IDLE):
            self.shaper.close_stream()              # the loop streams no more: nothing to fill
        if tr.mode is MissionMode.BEGINNING:
            rp.reset()
            pr.new_mission()
            self.baseline.reset()
        elif tr.mode is MissionMode.ABORT:
            pr.enter_abort(now_s, self.vehicle_enu(), self.shaper.last)
        elif tr.mode is MissionMode.LANDING:
            rp.wanted = True                        # replan at once with the landing objective
        elif tr.mode is MissionMode.SEARCHING and tr.from_mode is MissionMode.LANDING:
            # after a hold (or a flown-out final approach) the landing plan and its committed touchdown time
            # are in the past: flown on in SEARCHING, its extrapolation leads below the roof
            if gate_was not in (GateState.PENDING, GateState.COMMITTED) or \
                    rp.spent(now_s + self.config.setpoint_lead_s):
                self._recover(now_s, f"back to SEARCHING ({tr.reason.value})")
        self.reach.on_transition(now_s, tr)
        self.source.on_transition(now_s, tr)

    def _recover(self, now_s: float, why: str) -> None:
        """No usable plan in SEARCHING: forget it and its touchdown time, brake and climb, replan at once."""
        veh = self._veh if self._veh is not None else self.vehicle_enu()
        self.replanner.drop()
        if veh is not None:
            pred = self.prediction(now_s)
            self.procedures.recover(now_s, why, veh, None if pred is None else pred.roof_height_m,
                                    self.shaper.last, self.log)

    def _apply(self, solve: Solve) -> None:
        def excuse(pred: PlatformPrediction, status: PlanStatus) -> bool:
            return self.touchdown.hold_on_failure(solve.t_s, pred, status, self.fsm.mode, self.vehicle_enu)
        if self.replanner.apply(solve, excuse) and self.fsm.mode is not MissionMode.ABORT:
            self.procedures.climb = None

    def _stream(self, now_s: float, sp: Setpoint) -> bool:
        return self.shaper.stream(now_s, sp, self.link, self.fsm.mode, self._veh, self.prediction,
                                  self.touchdown.flared)

    def _act(self, now_s: float, veh: VehicleState | None) -> None:
        mode, pr, rp = self.fsm.mode, self.procedures, self.replanner
        if mode is MissionMode.IDLE or veh is None or pr.act(now_s, mode, veh, self.link, self._stream,
                                                             self.shaper.last):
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
            # a replan starts unless there is no prediction (dropped) or the planner thread is busy (kept)
            pred = None if rp.busy else self.prediction(now_s)
            if pred is not None:
                solve = rp.start(now_s, veh, pred, mode is MissionMode.LANDING, self.link.position_time_s(),
                                 cautious=self.shaper.regularity.irregular(now_s))
                if solve is not None:
                    self._apply(solve)
            if pred is not None or not rp.busy:
                rp.wanted = False
        else:
            rp.wanted = False
        if rp.plan is None:
            self._stream(now_s, pr.climb_reference(now_s) if pr.climb is not None
                         else pr.carry_on(now_s, veh))
        elif self.shaper.due(now_s):
            self._stream(now_s, rp.reference(now_s, lambda: self.prediction(now_s) if self.kf.initialised
                                             else None))
