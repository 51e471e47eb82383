"""Guidance with the vision layer (paper §3, §4.2): the platform estimate fuses the marker seen by the
gimbaled camera with the platform's DGPS; LANDING starts when the CNN-verified marker has been seen,
and falls back to SEARCHING after the configured loss time; the gimbal tracks the marker (or points at
the DGPS estimate while it is not seen); our estimate goes to the autopilot as LANDING_TARGET.

Everything else (modes, planner, setpoints) is ``Guidance``'s; this subclass only replaces where the
platform information comes from.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from companion.camera.capture import Capture
from companion.estimation.fusion import FusionConfig, PlatformFusion
from companion.estimation.platform_kf import FusionStatus
from companion.frames import enu_to_ned, euler_to_quat, ned_to_enu
from companion.guidance import Guidance, GuidanceConfig
from companion.link.mavlink_link import MavlinkLink
from companion.mission.modes import MissionMode
from companion.vision.pipeline import VisionConfig, VisionPipeline, VisionResult

GIMBAL_COMMAND_PERIOD_S = 1.0 / 30.0
LANDING_TARGET_PERIOD_S = 0.1
COMMIT_HEIGHT_M = 3.0          # below this height above the roof in LANDING, marker loss no longer aborts
ACCEPTED = (FusionStatus.FUSED, FusionStatus.INITIALISED, FusionStatus.REINITIALISED)


class VisionGuidance(Guidance):
    def __init__(self, config: GuidanceConfig, link: MavlinkLink, capture: Capture, t0_s: float = 0.0,
                 vision: VisionConfig | None = None, fusion: FusionConfig | None = None) -> None:
        if not config.mission.use_vision:
            config = dataclasses.replace(config, mission=dataclasses.replace(config.mission, use_vision=True))
        super().__init__(config, link, t0_s)
        self.capture = capture
        self.fusion = PlatformFusion(fusion)
        self.kf = self.fusion.kf          # the planner predicts from the fused filter
        self.vision = VisionPipeline(vision)
        self.last_vision: VisionResult | None = None
        self._last_gimbal_cmd_s = -math.inf
        self._last_lt_s = -math.inf
        self._gimbal_seen = 0
        self._lost_since: float | None = None
        self.estimate_errors: list[tuple[float, tuple[float, float, float]]] = []

    # the mission logic reads these through MissionInputs
    def mission_extra_inputs(self, now_s: float) -> dict[str, Any]:
        seen = self.vision.stats.marker_last_seen_s
        if self.fsm.mode is MissionMode.LANDING:
            veh = self.vehicle_enu()
            if veh is not None and self.kf.initialised:
                est = self.kf.predict(now_s)
                if est.valid and veh[0][2] - est.position_m[2] < COMMIT_HEIGHT_M:
                    # committed: this close the marker leaves the view (or fills it); don't go back
                    seen = now_s
        return {"marker_verified": self.vision.verified,
                "marker_last_seen_s": seen if math.isfinite(seen) else None}

    def _on_transition(self, now_s: float, tr: Any) -> None:
        super()._on_transition(now_s, tr)
        if tr.mode is MissionMode.SEARCHING:
            self.vision.reset_verification()      # LANDING again only on a fresh confirmation

    def _fuse_platform(self, now_s: float) -> None:
        link = self.link
        snap = link.snapshot
        # the vehicle's pose history (for pairing frames with where we were at the exposure)
        if math.isfinite(snap.position_rx_s) and math.isfinite(snap.roll_rad):
            q = euler_to_quat(snap.roll_rad, snap.pitch_rad, snap.yaw_rad)
            self.vision.add_pose(snap.position_rx_s, snap.position_ned_m, q)
        while link.gimbal_status:
            t, g = link.gimbal_status.popleft()
            self.vision.add_gimbal(t, g.pitch_rad, g.yaw_earth_rad)
        # DGPS
        for fix in link.take_platform_fixes():
            st = self.fusion.add_dgps(fix.measured_at_s, ned_to_enu(fix.position_ned_m),
                                      ned_to_enu(fix.velocity_ned_m_s))
            if st in ACCEPTED:
                self._mark_update(now_s)
        # camera
        frame = self.capture.latest()
        result: VisionResult | None = None
        if frame is not None:
            est = self.kf.predict(frame.timestamp_s) if self.kf.initialised else None
            h = None
            if est is not None and est.valid and math.isfinite(snap.position_ned_m[2]):
                h = -snap.position_ned_m[2] - (est.position_m[2] + 0.0)
            plat_ned = enu_to_ned(est.position_m) if est is not None and est.valid else None
            result = self.vision.process(frame.image, frame.timestamp_s, height_above_roof_m=h,
                                         radar_distance_m=snap.distance_bottom_m,
                                         platform_estimate_ned_m=plat_ned)
            self.last_vision = result
            if result.fix is not None:
                st = self.fusion.add_vision(result.fix.measured_at_s, result.fix.position_enu_m,
                                            result.fix.std_enu_m)
                if st in ACCEPTED:
                    self._mark_update(now_s)
        self._gimbal_and_target(now_s, result)
        if self.fsm.mode is MissionMode.LANDING and not self.fusion.vision_active(now_s):
            self.vision.stats.marker_lost_s += 1.0 / self.config.loop_rate_hz

    def _mark_update(self, now_s: float) -> None:
        self._last_platform_s = now_s
        self._new_platform_info = True
        self.log.platform_updates_s.append(now_s)

    def _gimbal_and_target(self, now_s: float, result: VisionResult | None) -> None:
        veh = self.vehicle_enu()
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
                    self.link.send_landing_target(int(now_s * 1e6), enu_to_ned(est.position_m))
        if now_s - self._last_gimbal_cmd_s >= GIMBAL_COMMAND_PERIOD_S or (result and result.marker):
            cmd = self.vision.gimbal_command(now_s, result, direction)
            if cmd is not None:
                self._last_gimbal_cmd_s = now_s
                self.link.send_gimbal_pitchyaw(cmd.pitch_cmd_rad, cmd.yaw_cmd_rad)
