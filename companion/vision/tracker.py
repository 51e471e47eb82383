"""Gimbal tracking of the landing marker and the detector's region-of-interest prior (pure cores).

``GimbalTracker.update`` turns the latest detection (or its absence) into earth-frame pitch/yaw
commands for a 2-axis earth-stabilised gimbal (GIMBAL_MANAGER_SET_PITCHYAW, YAW_IN_EARTH_FRAME):

* **TRACKING** (target seen): the detection's pixel is turned into the exact earth-frame direction
  (through the gimbal attitude at the exposure) and the pointing error to it is corrected by a PD
  (``kp`` fraction per update, ``kd`` on its rate), plus feed-forward of the line-of-sight (LOS) rate
  over ``ff_lead_s`` (LOS rate from the platform estimate when given, else from successive detections).
* **COASTING** (lost for less than ``coast_s``): keep turning at the last LOS rate.
* **ESTIMATE** (lost longer, or never seen): point straight at the platform estimate (DGPS) so the
  marker comes into view.
* **HOLD**: nothing known; hold the current attitude.

Limits: pitch clamp, slew-rate limit on the command, yaw wrapped to [-pi, pi); near the nadir the
yaw is ill-defined and held. Angles in rad, rates in rad/s, time in s; frames as ``geometry``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from companion.common.frames import Vec3, wrap_pi
from companion.vision.geometry import (
    CameraIntrinsics,
    DetectionLike,
    GeometryError,
    GimbalAttitude,
    camera_ray_to_ned,
    ned_to_camera,
    pointing_angles,
)


class TrackerError(ValueError):
    """Invalid tracker configuration."""


class TrackMode(Enum):
    TRACKING = "tracking"
    COASTING = "coasting"
    ESTIMATE = "estimate"
    HOLD = "hold"


@dataclass(frozen=True, slots=True)
class GimbalTrackerConfig:
    """kp: fraction of the pointing error corrected per update (0, 1]; kd: derivative gain (s);
    ff_lead_s: LOS-rate feed-forward lead (s, ~ exposure-to-command latency + gimbal lag);
    estimate_kp: fraction of the error corrected per update when pointing at the estimate;
    coast_s: after a loss keep following the LOS rate for this long (s);
    pitch_min_rad / pitch_max_rad: pitch clamp (rad, negative = down);
    max_rate_rad_s: slew limit of the command (rad/s); nadir_cos: below this cos(pitch) yaw is held;
    los_rate_tau_s: low-pass time constant of the LOS-rate estimate (s)."""

    kp: float = 0.7
    kd: float = 0.005
    ff_lead_s: float = 0.1
    estimate_kp: float = 0.5
    coast_s: float = 0.5
    pitch_min_rad: float = -math.pi / 2
    pitch_max_rad: float = math.radians(20.0)
    max_rate_rad_s: float = math.radians(180.0)
    nadir_cos: float = 0.03
    los_rate_tau_s: float = 0.15

    def __post_init__(self) -> None:
        if not (0.0 < self.kp <= 1.0 and 0.0 < self.estimate_kp <= 1.0):
            raise TrackerError("kp and estimate_kp must be in (0, 1]")
        if min(self.kd, self.ff_lead_s, self.coast_s, self.los_rate_tau_s) < 0.0 or self.max_rate_rad_s <= 0:
            raise TrackerError("gains, times and the rate limit must be >= 0 (rate limit > 0)")
        if not self.pitch_min_rad < self.pitch_max_rad:
            raise TrackerError("pitch_min_rad must be < pitch_max_rad")


@dataclass(frozen=True, slots=True)
class GimbalCommand:
    """Earth-frame pointing command (rad) and feed-forward rates (rad/s); NaN rate = none."""

    time_s: float
    pitch_cmd_rad: float
    yaw_cmd_rad: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    mode: TrackMode

    def as_tuple(self) -> tuple[float, float]:
        return self.pitch_cmd_rad, self.yaw_cmd_rad


class GimbalTracker:
    """Stateful but pure: every input, including time, is an argument."""

    def __init__(self, intrinsics: CameraIntrinsics, config: GimbalTrackerConfig | None = None) -> None:
        self.intrinsics = intrinsics
        self.config = config if config is not None else GimbalTrackerConfig()
        self._t_prev: float | None = None
        self._cmd_prev: tuple[float, float] | None = None
        self._err_prev: tuple[float, float] | None = None
        self._last_seen_s = -math.inf
        self._los_prev: tuple[float, float, float] | None = None   # (t, pitch, yaw) of the LOS sample
        self._los_rate = (0.0, 0.0)
        self.mode = TrackMode.HOLD

    def _update_los_rate(self, t_s: float, pitch: float, yaw: float) -> None:
        if self._los_prev is not None:
            dt = t_s - self._los_prev[0]
            if dt > 1e-6:
                raw = ((pitch - self._los_prev[1]) / dt, wrap_pi(yaw - self._los_prev[2]) / dt)
                a = dt / (dt + self.config.los_rate_tau_s) if self.config.los_rate_tau_s > 0 else 1.0
                lim = self.config.max_rate_rad_s
                raw = (max(-lim, min(lim, raw[0])), max(-lim, min(lim, raw[1])))
                self._los_rate = (self._los_rate[0] + a * (raw[0] - self._los_rate[0]),
                                  self._los_rate[1] + a * (raw[1] - self._los_rate[1]))
            elif dt >= 0.0:
                return
        self._los_prev = (t_s, pitch, yaw)

    def update(self, t_s: float, detection: DetectionLike | None, current_pitch_rad: float,
               current_yaw_rad: float, target_direction_ned: Sequence[float] | None = None, *,
               gimbal_at_exposure: GimbalAttitude | None = None) -> GimbalCommand:
        """One step. ``target_direction_ned``: camera -> predicted platform vector (NED, any length) from
        the platform estimate, or None. ``gimbal_at_exposure``: the gimbal attitude when the detection's
        frame was exposed (default: the current one)."""
        c = self.config
        cur = GimbalAttitude(current_pitch_rad, current_yaw_rad)
        dt = 0.0 if self._t_prev is None else max(0.0, t_s - self._t_prev)
        est: tuple[float, float] | None = None
        if target_direction_ned is not None and all(math.isfinite(float(x)) for x in target_direction_ned):
            try:
                est = pointing_angles(target_direction_ned)
            except GeometryError:
                est = None
        desired: tuple[float, float] | None = None
        gain = c.kp
        if detection is not None:
            g = gimbal_at_exposure if gimbal_at_exposure is not None else cur
            ray = camera_ray_to_ned(self.intrinsics.pixel_to_ray_cam(*detection.center_px), g)
            desired = pointing_angles(ray)
            self._last_seen_s = t_s
            mode = TrackMode.TRACKING
            if est is None:
                self._update_los_rate(t_s, *desired)
        elif t_s - self._last_seen_s <= c.coast_s:
            mode = TrackMode.COASTING
        elif est is not None:
            desired, gain, mode = est, c.estimate_kp, TrackMode.ESTIMATE
        else:
            mode = TrackMode.HOLD
        if est is not None:
            self._update_los_rate(t_s, *est)
        rate_p, rate_y = self._los_rate if mode in (TrackMode.TRACKING, TrackMode.COASTING,
                                                    TrackMode.ESTIMATE) else (0.0, 0.0)
        if mode is TrackMode.TRACKING or mode is TrackMode.ESTIMATE:
            assert desired is not None
            e_p = desired[0] - current_pitch_rad
            e_y = wrap_pi(desired[1] - current_yaw_rad)
            if math.cos(desired[0]) < c.nadir_cos:
                e_y = 0.0
            d_p = d_y = 0.0
            if self._err_prev is not None and dt > 1e-6 and mode is TrackMode.TRACKING:
                d_p = (e_p - self._err_prev[0]) / dt
                d_y = wrap_pi(e_y - self._err_prev[1]) / dt
            self._err_prev = (e_p, e_y) if mode is TrackMode.TRACKING else None
            pitch = current_pitch_rad + gain * e_p + c.kd * d_p + rate_p * c.ff_lead_s
            yaw = current_yaw_rad + gain * e_y + c.kd * d_y + rate_y * c.ff_lead_s
        elif mode is TrackMode.COASTING:
            self._err_prev = None
            base = self._cmd_prev if self._cmd_prev is not None else (current_pitch_rad, current_yaw_rad)
            pitch, yaw = base[0] + rate_p * dt, base[1] + rate_y * dt
        else:
            self._err_prev = None
            pitch, yaw = current_pitch_rad, current_yaw_rad
            rate_p = rate_y = 0.0
        # limits: slew relative to the previous command, then the pitch clamp
        if self._cmd_prev is not None and dt > 0.0:
            step = c.max_rate_rad_s * dt
            pitch = self._cmd_prev[0] + max(-step, min(step, pitch - self._cmd_prev[0]))
            yaw = self._cmd_prev[1] + max(-step, min(step, wrap_pi(yaw - self._cmd_prev[1])))
        pitch = max(c.pitch_min_rad, min(c.pitch_max_rad, pitch))
        yaw = wrap_pi(yaw)
        self._t_prev, self._cmd_prev, self.mode = t_s, (pitch, yaw), mode
        return GimbalCommand(t_s, pitch, yaw, rate_p, rate_y, mode)


# ------------------------------------------------------------------------------------------- ROI prior
@dataclass(frozen=True, slots=True)
class TrackPriorConfig:
    """margin: ROI half-size as a multiple of the expected semi-major axis; growth_px_s: ROI growth per
    second since the last detection (px/s); min_radius_px: smallest ROI half-size (px);
    max_age_s: older detections give no prior."""

    margin: float = 1.5
    growth_px_s: float = 150.0
    min_radius_px: float = 24.0
    max_age_s: float = 1.5


@dataclass(frozen=True, slots=True)
class TrackPrior:
    """Where the detector should look: predicted centre (u, v) px, expected major axis (px, in the
    detection's own convention: the detector's ``axes_px`` are SEMI-axes, so this is the semi-major),
    search half-size (px), age of the detection it comes from (s), and whether the centre is in view."""

    center_px: tuple[float, float]
    major_axis_px: float
    search_radius_px: float
    age_s: float
    in_view: bool


def predict_track_prior(t_s: float, detection_time_s: float, detection: DetectionLike,
                        gimbal_at_detection: GimbalAttitude, gimbal_now: GimbalAttitude,
                        intrinsics: CameraIntrinsics, *, range_ratio: float = 1.0,
                        target_direction_then_ned: Vec3 | None = None,
                        target_direction_now_ned: Vec3 | None = None,
                        config: TrackPriorConfig | None = None) -> TrackPrior | None:
    """Re-project the last detection into the current camera: its earth-frame ray is fixed, the gimbal
    moved. If the platform-estimate directions at the detection and now are given, the target's own
    apparent motion is added. ``range_ratio`` = range_then / range_now scales the size. None when the
    detection is too old or the predicted point is behind the camera."""
    c = config if config is not None else TrackPriorConfig()
    age = t_s - detection_time_s
    if not (0.0 <= age <= c.max_age_s) or not (range_ratio > 0 and math.isfinite(range_ratio)):
        return None
    ray = camera_ray_to_ned(intrinsics.pixel_to_ray_cam(*detection.center_px), gimbal_at_detection)
    uv = intrinsics.project_cam(ned_to_camera(ray, gimbal_now))
    if uv is None:
        return None
    u, v = uv
    if target_direction_then_ned is not None and target_direction_now_ned is not None:
        a = intrinsics.project_cam(ned_to_camera(target_direction_then_ned, gimbal_now))
        b = intrinsics.project_cam(ned_to_camera(target_direction_now_ned, gimbal_now))
        if a is not None and b is not None:
            u, v = u + (b[0] - a[0]), v + (b[1] - a[1])
    major = max(float(detection.axes_px[0]), float(detection.axes_px[1])) * range_ratio
    radius = max(c.min_radius_px, c.margin * 0.5 * major + c.growth_px_s * age)
    in_view = 0.0 <= u < intrinsics.width_px and 0.0 <= v < intrinsics.height_px
    return TrackPrior((u, v), major, radius, age, in_view)
