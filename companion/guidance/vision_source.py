"""The platform estimate from the camera fused with the platform's DGPS (paper §3, §4.2).

The marker seen by the gimbaled camera and the DGPS fixes go into one filter (``PlatformFusion``); LANDING
starts when the CNN-verified marker has been seen and falls back to SEARCHING after the configured loss
time (the mission rules with ``use_vision``); the gimbal tracks the marker (or points at the DGPS estimate
while it is not seen); the estimate goes to the autopilot as LANDING_TARGET.

Timing: a frame arrives a readout/transfer after its exposure; every state it is combined with (vehicle
pose, gimbal attitude, radar, the estimate's roof height) is taken from histories AT THE EXPOSURE, and the
fix enters the fusion at its exposure time (out-of-order replay). New platform information triggers a
replan at most every ``REPLAN_PERIOD_S``.

Camera faults: the capture's stall detection is watched every step and logged (``camera stalled`` /
``camera frames again``). A marker still not verified ``marker_loss_s`` after the vehicle came within the
DGPS-only landing start distance of the platform in SEARCHING switches the mission to the DGPS-only rules for
the rest of this landing (``vision fallback`` event, ``dgps_fallback_at_s``): LANDING on PLATFORM_IN_RANGE,
with its touchdown gate and flare, on the fused estimate (vision fixes are still fused when frames come
back). Without it the SEARCHING approach, whose altitude floor is the roof, would fly on down onto the roof.

CPU budget (real time only): the degraded mode's governor (``companion.guidance.budget``) watches the loop's
ticks, the setpoints sent and the detections; when it falls behind, ``sheds`` gives up every other tick (the
loop at the setpoint rate), the pipeline looks at the tracker's ROI only, the planner re-searches T_A less
often (its own ``search_every_n_replans``, through ``attach_planner``) and, from level 2, a detection starts
only at ``next_detection_s``; the interpreter's GIL switch interval is lowered so that a worker's Python
code holds the loop thread up for at most ``gil_switch_interval_s``, and the objects alive at the start are
frozen out of the garbage collector's full passes (``gc.freeze``).
"""

from __future__ import annotations

import dataclasses
import gc
import math
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Protocol

from companion.camera.capture import Capture, CaptureStatus
from companion.common.frames import enu_to_ned, euler_to_quat, ned_to_enu
from companion.estimation.fusion import FusionConfig, PlatformFusion
from companion.estimation.platform_kf import PlatformKalmanFilter
from companion.guidance.budget import BudgetGovernor, LevelChange, next_detection_s, shed_tick
from companion.guidance.config import GuidanceConfig
from companion.guidance.records import GuidanceLog
from companion.guidance.sources import ACCEPTED
from companion.guidance.vehicle import vehicle_enu
from companion.link.protocol import GuidanceLink
from companion.mission.modes import MissionConfig, MissionMode, Transition
from companion.mpc import MpcConfig
from companion.vision.pipeline import FrameJob, VisionConfig, VisionPipeline, VisionResult

GIMBAL_COMMAND_PERIOD_S = 1.0 / 30.0
LANDING_TARGET_PERIOD_S = 0.1
# replan at the DGPS rate, not on every 30 Hz vision fix: the fused estimate is fresh either way, and more
# solves only make the plans jitter
REPLAN_PERIOD_S = 0.1
COMMIT_HEIGHT_M = 3.0          # below this height above the roof in LANDING, marker loss no longer aborts


class TunablePlanner(Protocol):
    config: MpcConfig


class VisionSource:
    def __init__(self, config: GuidanceConfig, log: GuidanceLog, capture: Capture,
                 vision: VisionConfig | None = None, fusion: FusionConfig | None = None) -> None:
        self.config = config
        self.log = log
        self.capture = capture
        self.fusion = PlatformFusion(fusion)
        self.vision = VisionPipeline(vision)
        self.last_update_s: float | None = None
        self.last_vision: VisionResult | None = None
        self.last_frame_exposure_s = math.nan       # exposure time (s) of the newest processed frame
        self._last_gimbal_cmd_s = -math.inf
        self._last_lt_s = -math.inf
        self._last_radar_m = math.nan
        self._last_replan_trigger_s = -math.inf
        self._vision_mission = config.mission
        self._dgps_mission = dataclasses.replace(config.mission, use_vision=False)
        self.dgps_fallback_at_s: float | None = None     # when this landing fell back to the DGPS rules
        self._in_range_unverified_s: float | None = None
        self.camera_stalled = False
        self._camera_stalled_since_s = math.nan
        # real time (``plan_in_thread``): detection on a worker thread; lockstep: inline, deterministic
        self._detect_pool = (ThreadPoolExecutor(1, thread_name_prefix="vision") if config.plan_in_thread
                             else None)
        self._detect_job: tuple[FrameJob, Future[Any], float] | None = None     # + its start (s)
        # the degraded mode (real time only: lockstep's inline detections take no time on its clock)
        self.budget = (BudgetGovernor(config.budget, 1.0 / config.loop_rate_hz, 1.0 / config.setpoint_rate_hz)
                       if config.plan_in_thread and config.budget.enabled else None)
        self._planner: TunablePlanner | None = None
        self._setpoints_seen = 0
        self._last_step_s = -math.inf
        self._next_detect_s = -math.inf
        self._frame_period_s = 1.0 / max(float(getattr(capture.source, "nominal_fps", 30.0)), 1.0)
        self._switch_interval_s: float | None = None
        if self.budget is not None:
            # what is alive at the flight's start (modules, configs, the detector's model) leaves the
            # collector's generations: a full collection in flight, which stops every thread, then walks only
            # what the flight allocated (bench.cpu_budget saw 98 ms and 270 ms ones in 2 of 15 flights)
            gc.freeze()
        if self.budget is not None and config.budget.gil_switch_interval_s > 0.0:
            # the loop thread waits at most this for the GIL a worker's Python code holds (5 ms by default,
            # a quarter of a setpoint slot: more on a slower core)
            self._switch_interval_s = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval_s, config.budget.gil_switch_interval_s))

    def attach_planner(self, planner: TunablePlanner) -> None:
        """The planner whose T_A re-search period the degraded mode lengthens (its own setting,
        ``MpcConfig.search_every_n_replans``)."""
        self._planner = planner

    # The planner, the mission logic and the gimbal predict from the FUSED filter, read every time: the
    # fusion's out-of-order replay replaces its filter object (rewind to a snapshot), and a reference taken
    # once would keep predicting from a stale filter that no fix reaches any more.
    @property
    def kf(self) -> PlatformKalmanFilter:
        return self.fusion.kf

    @property
    def mission_config(self) -> MissionConfig:
        return self._dgps_mission if self.dgps_fallback_at_s is not None else self._vision_mission

    # ------------------------------------------------------------------ mission inputs
    def mission_inputs(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> dict[str, Any]:
        self._watch_camera(now_s)
        self._check_dgps_fallback(now_s, link, mode)
        seen = self.vision.stats.marker_last_seen_s
        if mode is MissionMode.LANDING:
            veh = vehicle_enu(link.snapshot, self.kf, self.config)
            if veh is not None and self.kf.initialised:
                est = self.kf.predict(now_s)
                if est.valid and veh[0][2] - est.position_m[2] < COMMIT_HEIGHT_M:
                    # committed: this close the marker leaves the view (or fills it); don't go back
                    seen = now_s
        return {"marker_verified": self.vision.verified,
                "marker_last_seen_s": seen if math.isfinite(seen) else None}

    def _watch_camera(self, now_s: float) -> None:
        """Log the capture's stall detection (transitions both ways)."""
        stalled = self.capture.status is CaptureStatus.STALLED
        if stalled == self.camera_stalled:
            return
        self.camera_stalled = stalled
        if stalled:
            self._camera_stalled_since_s = now_s
            last = self.capture.stats.last_frame_s
            age = f"{now_s - last:.2f} s" if math.isfinite(last) else "ever"
            self.log.event(now_s, f"camera stalled: no frame for {age}")
        else:
            dt = now_s - self._camera_stalled_since_s
            self.log.event(now_s, f"camera frames again after {dt:.1f} s stalled")

    def _check_dgps_fallback(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> None:
        """SEARCHING within the DGPS-only landing start distance without a verified marker: land on the DGPS
        rules (see the module doc)."""
        if self.dgps_fallback_at_s is not None:
            return
        veh = vehicle_enu(link.snapshot, self.kf, self.config)
        est = self.kf.predict(now_s) if self.kf.initialised else None
        dist = (math.hypot(veh[0][0] - est.position_m[0], veh[0][1] - est.position_m[1])
                if veh is not None and est is not None and est.valid else math.inf)
        if (mode is not MissionMode.SEARCHING or self.vision.verified
                or dist > self._dgps_mission.landing_start_distance_m):
            self._in_range_unverified_s = None
            return
        if self._in_range_unverified_s is None:
            self._in_range_unverified_s = now_s
        if now_s - self._in_range_unverified_s <= self._vision_mission.marker_loss_s:
            return           # the camera's chance to (re-)verify it
        self.dgps_fallback_at_s = now_s
        seen = self.vision.stats.marker_last_seen_s
        why = ("camera stalled" if self.camera_stalled else
               f"marker last seen {now_s - seen:.1f} s ago" if math.isfinite(seen) else "marker never seen")
        self.log.event(now_s, f"vision fallback: no verified marker {dist:.1f} m from the platform ({why}): "
                              f"landing on the DGPS rules")

    def on_transition(self, now_s: float, tr: Transition) -> None:
        if tr.mode in (MissionMode.BEGINNING, MissionMode.IDLE) and self.dgps_fallback_at_s is not None:
            self.dgps_fallback_at_s = None           # a new landing: on the camera again
            self._in_range_unverified_s = None
        if tr.mode is MissionMode.SEARCHING and tr.from_mode is MissionMode.LANDING:
            # LANDING again only on a fresh confirmation; one made while taking off / waiting for OFFBOARD
            # stands
            self.vision.reset_verification()

    # ------------------------------------------------------------------ the CPU budget (real time)
    def sheds(self, now_s: float) -> bool:
        """Every loop tick: the degraded mode's inputs (this tick, the setpoints sent since the last) and
        its level; True: the loop gives this tick up (``shed_tick``)."""
        b = self.budget
        if b is None:
            return False
        b.on_tick(now_s)
        sps = self.log.setpoints
        for rec in sps[self._setpoints_seen:]:
            b.on_setpoint(rec.t_s)
        self._setpoints_seen = len(sps)
        ch = b.update(now_s)
        if ch is not None:
            self._apply_level(ch)
        if shed_tick(now_s, self._last_step_s, b.level, b.setpoint_period_s, b.loop_period_s):
            return True
        self._last_step_s = now_s
        return False

    def _apply_level(self, ch: LevelChange) -> None:
        self.log.event(ch.t_s, ch.event())
        self.vision.full_frame_looks = ch.level == 0
        if self._planner is not None:
            base = self.config.mpc.search_every_n_replans
            n = max(base, self.config.budget.search_every_n_replans) if ch.level > 0 else base
            self._planner.config = dataclasses.replace(self._planner.config, search_every_n_replans=n)

    # ------------------------------------------------------------------ measurements
    def ingest(self, now_s: float, link: GuidanceLink, mode: MissionMode) -> bool:
        snap = link.snapshot
        replan = False
        # the vehicle's pose history (to pair frames with where we were at the exposure), keyed by the time
        # the position was VALID (the autopilot's time_boot_ms mapped to our clock), not by its arrival
        t_pos = link.position_time_s()
        if math.isfinite(t_pos) and math.isfinite(snap.roll_rad):
            q = euler_to_quat(snap.roll_rad, snap.pitch_rad, snap.yaw_rad)
            self.vision.add_pose(t_pos, snap.position_ned_m, q)
        while link.gimbal_status:
            t, g = link.gimbal_status.popleft()
            self.vision.add_gimbal(t, g.pitch_rad, g.yaw_earth_rad, g.roll_rad)
        for fix in link.take_platform_fixes():
            st = self.fusion.add_dgps(fix.measured_at_s, ned_to_enu(fix.position_ned_m),
                                      ned_to_enu(fix.velocity_ned_m_s))
            if st in ACCEPTED:
                replan = self._mark_update(now_s) or replan
        if math.isfinite(snap.distance_bottom_m) and snap.distance_bottom_m != self._last_radar_m:
            self._last_radar_m = snap.distance_bottom_m
            self.vision.add_radar(now_s, snap.distance_bottom_m)
        result: VisionResult | None = None
        if self._detect_pool is not None:
            result = self._threaded_vision(now_s, link)
        else:
            frame = self.capture.latest()
            if frame is not None:
                job = self._prepare(frame, link)
                result = job if isinstance(job, VisionResult) else self.vision.finish(job, job.detect())
        if result is not None:
            self.last_vision = result
            if result.fix is not None:
                st = self.fusion.add_vision(result.fix.measured_at_s, result.fix.position_enu_m,
                                            result.fix.std_enu_m)
                if st in ACCEPTED:
                    replan = self._mark_update(now_s) or replan
        self._gimbal_and_target(now_s, result, link)
        if mode is MissionMode.LANDING and not self.fusion.vision_active(now_s):
            c = self.config
            # degraded, a step stands for the ticks shed since the last
            shed = self.budget is not None and self.budget.level >= 1
            ticks = max(1, round(c.loop_rate_hz / c.setpoint_rate_hz)) if shed else 1
            self.vision.stats.marker_lost_s += ticks / c.loop_rate_hz
        return replan

    def _mark_update(self, now_s: float) -> bool:
        self.last_update_s = now_s
        self.log.platform_updates_s.append(now_s)
        if now_s - self._last_replan_trigger_s >= REPLAN_PERIOD_S - 1e-9:
            self._last_replan_trigger_s = now_s
            return True
        return False

    def _prepare(self, frame: Any, link: GuidanceLink) -> FrameJob | VisionResult:
        t_exp = self._exposure_time(frame, link)
        self.last_frame_exposure_s = t_exp
        # everything paired with the frame is taken at its EXPOSURE (it arrives a frame or more later)
        est = self.kf.predict(t_exp) if self.kf.initialised else None
        plat_ned = enu_to_ned(est.position_m) if est is not None and est.valid else None
        roof = plat_ned[2] if plat_ned is not None else None
        return self.vision.prepare(frame.image, t_exp, roof_down_m=roof, platform_estimate_ned_m=plat_ned)

    def _threaded_vision(self, now_s: float, link: GuidanceLink) -> VisionResult | None:
        """Real time: the detection of one frame at a time runs on a worker thread while the loop keeps its
        rate (a full-frame search costs tens of ms, the loop period is 10 ms); the frame is paired with the
        state at its exposure before, and its result fused after, on this thread. Frames that arrive
        meanwhile are skipped (the capture keeps the newest); degraded, until ``next_detection_s``."""
        result: VisionResult | None = None
        if self._detect_job is not None and self._detect_job[1].done():
            job, fut, started_s = self._detect_job
            self._detect_job = None
            try:
                dets = fut.result()
            except Exception as e:          # the detector never raises on image content: a bug
                self.log.event(self.last_frame_exposure_s, f"vision thread error: {e!r}")
                dets = ()
            result = self.vision.finish(job, dets)
            if self.budget is not None:
                self.budget.on_detection(started_s, now_s)
                self._next_detect_s = next_detection_s(started_s, now_s, self.budget.level,
                                                       self._frame_period_s)
        if self._detect_job is None and self._detect_pool is not None and now_s >= self._next_detect_s:
            frame = self.capture.latest()
            if frame is not None:
                prepared = self._prepare(frame, link)
                if isinstance(prepared, VisionResult):
                    result = result or prepared
                else:
                    self._detect_job = (prepared, self._detect_pool.submit(prepared.detect), now_s)
        return result

    def _exposure_time(self, frame: Any, link: GuidanceLink) -> float:
        """The frame's exposure on our clock. A frame that states its exposure on the autopilot's boot clock
        (the SITL camera's frame strip, ``sitl://``) is mapped like the autopilot's own timestamps (the link's
        smallest-latency offset of ``time_boot_ms``); otherwise the capture's stamp (arrival minus the
        configured latency, or the exposure itself for in-memory frames)."""
        t_src = getattr(frame, "source_time_s", math.nan)
        boot_ms = link.snapshot.time_boot_ms
        if math.isfinite(t_src) and boot_ms:
            offset = link.position_time_s() - boot_ms / 1000.0
            if math.isfinite(offset):
                return float(t_src + offset)
        return float(frame.timestamp_s)

    def _gimbal_and_target(self, now_s: float, result: VisionResult | None, link: GuidanceLink) -> None:
        veh = vehicle_enu(link.snapshot, self.kf, self.config)
        if veh is None:
            return
        direction = None
        if self.kf.initialised:
            est = self.kf.predict(now_s)
            if est.valid:
                d_enu = tuple(a - b for a, b in zip(est.position_m, veh[0]))
                direction = enu_to_ned((d_enu[0], d_enu[1], d_enu[2]))
                if now_s - self._last_lt_s >= LANDING_TARGET_PERIOD_S:
                    self._last_lt_s = now_s
                    link.send_landing_target(int(now_s * 1e6), enu_to_ned(est.position_m))
        if now_s - self._last_gimbal_cmd_s >= GIMBAL_COMMAND_PERIOD_S or (result and result.marker):
            cmd = self.vision.gimbal_command(now_s, result, direction)
            if cmd is not None:
                self._last_gimbal_cmd_s = now_s
                link.send_gimbal_pitchyaw(cmd.pitch_cmd_rad, cmd.yaw_cmd_rad)

    def close(self) -> None:
        if self._detect_pool is not None:
            self._detect_pool.shutdown(wait=True, cancel_futures=True)
            self._detect_pool = None
            self._detect_job = None
        if self._switch_interval_s is not None:
            sys.setswitchinterval(self._switch_interval_s)
            self._switch_interval_s = None
