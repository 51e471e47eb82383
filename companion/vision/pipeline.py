"""The companion's vision layer as one step: frame -> detections -> marker fix -> gimbal command.

Pure (no clock, no sockets): ``VisionPipeline.process`` takes the frame, its exposure time and the
state histories, and returns what it found; the guidance loop feeds the fix to the fusion filter,
sends the gimbal command and a LANDING_TARGET. The marker counts as *verified* once the CNN has
accepted it in ``confirm_frames`` consecutive processed frames (the paper's SEARCHING -> LANDING
trigger).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.common.frames import Vec3, quat_rotate, quat_to_euler
from companion.common.marker import PadSpec, load_marker
from companion.vision.detection import Detection, DetectorConfig
from companion.vision.detection import TrackPrior as DetectorPrior
from companion.vision.geometry import (
    DEFAULT_CAMERA_OFFSET_FRD_M,
    CameraIntrinsics,
    GeometryConfig,
    GeometryError,
    GimbalAttitude,
    GimbalHistory,
    PlatformFixEnu,
    PoseHistory,
    circle_centre_px,
    fix_from_detection,
    height_from_distance_sensor,
    ned_to_camera,
    platform_position_enu,
    undistort_detection,
)
from companion.vision.pads import PadDetector, near_only, pad_detector
from companion.vision.tracker import GimbalCommand, GimbalTracker, GimbalTrackerConfig, predict_track_prior


@dataclass(frozen=True)
class VisionConfig:
    """intrinsics: the camera (must match the real one: its calibration, lens distortion included, or the
    nominal pinhole); confirm_frames: consecutive verified frames
    before the marker counts as verified; max_height_for_radar_m: above this the radar's distance is not
    trusted as height above the roof (m); radar_gate_m: the radar must agree with the estimate's roof
    height within this (m) to be used (it may be seeing the ground beside the platform);
    min_marker_semi_px: below this predicted outer semi-axis (px) the near stage is not run (the rings
    cannot resolve; 7 px is ~47 m with the default camera); marker: the pad on the roof (either design,
    ``companion.common.marker``): it chooses the detector (``pads.pad_detector``) and its reference
    diameter is the geometry's ``marker_outer_diameter_m``."""

    intrinsics: CameraIntrinsics = field(default_factory=CameraIntrinsics.from_hfov)
    marker: PadSpec = field(default_factory=load_marker)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    # axis noise: sd 0.6-0.9 % on the renderer's still views at 3-30 m after the hole-bias correction, but
    # in flight 1 frame in 3-5 is 5-7 % off (blur, a ring lost at 20 m): 3 % keeps the height in charge;
    # centre 1-2 px and gimbal pairing ~0.1 deg rms in flight (claiming less lets the filter's
    # acceleration follow the fixes' noise near the roof)
    geometry: GeometryConfig = field(default_factory=lambda: GeometryConfig(
        axes_are_full_lengths=False, axis_std_px=0.5, axis_rel_std=0.03, pixel_std_px=1.5,
        gimbal_angle_std_rad=0.003))
    tracker: GimbalTrackerConfig = field(default_factory=GimbalTrackerConfig)
    confirm_frames: int = 3
    far_stage_range_m: float = 30.0
    full_frame_every: int = 15
    max_height_for_radar_m: float = 30.0
    radar_gate_m: float = 0.5
    min_marker_semi_px: float = 7.0


@dataclass
class VisionStats:
    frames: int = 0
    detections_far: int = 0
    detections_near: int = 0
    marker_fixes: int = 0
    geometry_rejected: int = 0
    first_marker_detection_range_m: float = math.nan
    marker_last_seen_s: float = math.nan
    marker_lost_s: float = 0.0           # time spent in LANDING without the marker (accumulated by guidance)


@dataclass(frozen=True, slots=True)
class VisionResult:
    detections: tuple[Detection, ...]
    marker: Detection | None
    fix: PlatformFixEnu | None
    range_m: float
    verified: bool


@dataclass(frozen=True, slots=True)
class FrameJob:
    """A frame paired with the state at its exposure and the detector + prior chosen for it."""

    image: np.ndarray | None
    exposure_s: float
    detector: PadDetector
    prior: DetectorPrior | None
    gimbal: GimbalAttitude
    pose: Any
    height_above_roof_m: float | None
    radar_distance_m: float | None

    def detect(self) -> tuple[Detection, ...]:
        """The detection itself: a pure function of the image and the prior (thread-safe)."""
        return tuple(self.detector.detect(self.image, self.prior))


def estimate_prior(uv: tuple[float, float] | None, range_m: float, config: VisionConfig,
                   frame_index: int) -> DetectorPrior | None:
    """The detector's ROI around ``uv``, where the platform estimate falls in the image ``range_m`` away
    (None: behind the camera or outside the image); ``frame_index``: the pipeline's frame count (every
    ``full_frame_every``-th frame also looks at the full frame)."""
    intr = config.intrinsics
    if uv is None or not (0.0 <= uv[0] < intr.width_px and 0.0 <= uv[1] < intr.height_px) or range_m <= 0.5:
        return None
    f = intr.fx_px
    semi = 0.5 * f * config.geometry.marker_outer_diameter_m / range_m
    if semi < config.min_marker_semi_px:
        # too far for the rings to resolve (> ~50 m): no near-stage look, the far stage only
        return DetectorPrior(uv, (semi, semi), 0.0, roi_only=True, near=False)
    # the estimate's error (~0.1 m fused, 0.3 m with a standard vehicle GPS) and the gimbal/pose pairing
    # (~0.2 deg) around the predicted centre, plus the marker itself
    radius = max(24.0, 2.0 * semi + f * 0.6 / range_m)
    # ROI only, except for a full-frame look now and then in case the estimate is off (only once the
    # marker can resolve: farther away a full-frame look cannot find it and costs 50-90 ms)
    full = frame_index % config.full_frame_every == 0 and range_m < config.far_stage_range_m
    return DetectorPrior(uv, (semi, semi), radius, roi_only=not full)


class VisionPipeline:
    def __init__(self, config: VisionConfig | None = None, detector: PadDetector | None = None) -> None:
        cfg = config or VisionConfig()
        # the pad's own size is what the size ranging divides by (one home: the marker file)
        self.config = dataclasses.replace(cfg, geometry=dataclasses.replace(
            cfg.geometry, marker_outer_diameter_m=cfg.marker.outer_diameter_m))
        self.detector = detector or pad_detector(cfg.marker, cfg.detector)
        # the near stage alone (same CNN) once the platform is close enough for the marker to resolve
        self.near_detector = near_only(self.detector)
        self.tracker = GimbalTracker(self.config.intrinsics, self.config.tracker)
        self.poses = PoseHistory()
        self.gimbal = GimbalHistory()
        self.stats = VisionStats()
        self._last: tuple[float, Detection, GimbalAttitude] | None = None
        self._streak = 0
        self.verified = False
        self._radar: list[tuple[float, float]] = []
        # the full-frame look every ``full_frame_every`` frames while the tracker follows the marker (in
        # case it follows something else); off: its ROI only (the CPU budget's degraded mode)
        self.full_frame_looks = True

    # ------------------------------------------------------------------ state inputs
    def add_pose(self, t_s: float, position_ned_m: Vec3,
                 attitude_q: tuple[float, float, float, float]) -> None:
        self.poses.add(t_s, position_ned_m, attitude_q)

    def add_gimbal(self, t_s: float, pitch_rad: float, yaw_rad: float, roll_rad: float = 0.0) -> None:
        """The gimbal's earth-frame attitude at ``t_s``; ``roll_rad``: the image roll about the optical
        axis a 2-axis gimbal leaves when the vehicle tilts (GIMBAL_DEVICE_ATTITUDE_STATUS carries it)."""
        if math.isfinite(pitch_rad) and math.isfinite(yaw_rad):
            roll = roll_rad if math.isfinite(roll_rad) else 0.0
            self.gimbal.add(t_s, GimbalAttitude(pitch_rad, yaw_rad, roll))

    # ------------------------------------------------------------------ per frame
    def _prior(self, exposure_s: float, g_now: GimbalAttitude) -> DetectorPrior | None:
        if self._last is None:
            return None
        t_det, det, g_det = self._last
        tp = predict_track_prior(exposure_s, t_det, det, g_det, g_now, self.config.intrinsics,
                                 config=None)
        if tp is None or not tp.in_view:
            return None
        # the tracker carries the detection's semi-major axis along (Detection axes are semi-axes);
        # halving it here made the ROI's size window reject the marker and fall back to full frames
        semi = tp.major_axis_px
        full = self.full_frame_looks and self.stats.frames % self.config.full_frame_every == 0
        return DetectorPrior(tp.center_px, (semi, semi), tp.search_radius_px, roi_only=not full)

    def _estimate_prior(self, g: GimbalAttitude, pose_pos_ned: Vec3,
                        pose_q: tuple[float, float, float, float],
                        platform_ned: Vec3 | None) -> tuple[DetectorPrior | None, float]:
        """Where the platform estimate (DGPS or fused) falls in the image: the detector's ROI when the
        tracker has nothing (the paper's "prior information"); also the range to it (m)."""
        if platform_ned is None:
            return None, math.nan
        off = quat_rotate(pose_q, DEFAULT_CAMERA_OFFSET_FRD_M)
        d = tuple(platform_ned[i] - pose_pos_ned[i] - off[i] for i in range(3))
        rng = math.sqrt(d[0] ** 2 + d[1] ** 2 + d[2] ** 2)
        uv = self.config.intrinsics.project_cam(ned_to_camera(d, g))
        return estimate_prior(uv, rng, self.config, self.stats.frames), rng

    def detector_for(self, range_m: float) -> PadDetector:
        """Far away the marker cannot resolve: the far stage looks for the vehicle too; close (the
        estimate's range below ``far_stage_range_m``), the near stage alone."""
        close = math.isfinite(range_m) and range_m < self.config.far_stage_range_m
        return self.near_detector if close else self.detector

    def add_radar(self, t_s: float, distance_m: float) -> None:
        """The downward radar's distance (m, along the body z axis) measured at ``t_s``."""
        if math.isfinite(t_s) and math.isfinite(distance_m) and distance_m > 0.0:
            if not self._radar or t_s > self._radar[-1][0]:
                self._radar.append((float(t_s), float(distance_m)))
                if len(self._radar) > 256:
                    del self._radar[:128]

    def _radar_at(self, t_s: float) -> float | None:
        """Radar distance interpolated at ``t_s`` (held up to 0.1 s beyond the samples), else None."""
        r = self._radar
        if not r or t_s < r[0][0] - 0.1 or t_s > r[-1][0] + 0.1:
            return None
        i = bisect.bisect_right([x[0] for x in r[-16:]], t_s) + max(0, len(r) - 16)
        if i <= 0:
            return r[0][1]
        if i >= len(r):
            return r[-1][1]
        (t0, d0), (t1, d1) = r[i - 1], r[i]
        return d0 + (d1 - d0) * (t_s - t0) / (t1 - t0) if t1 > t0 else d1

    def process(self, image: np.ndarray | None, exposure_s: float, *,
                height_above_roof_m: float | None = None,
                roof_down_m: float | None = None, radar_distance_m: float | None = None,
                platform_estimate_ned_m: Vec3 | None = None) -> VisionResult:
        """One frame exposed at ``exposure_s`` (s), processed whenever it arrives (frames come a readout
        and a transfer late): every state it is paired with is taken AT THE EXPOSURE from the histories.

        Range sources: ``roof_down_m``, the roof's NED down coordinate from the platform estimate (the
        vehicle's height above it is taken from the pose at the exposure), or ``height_above_roof_m``
        directly (m, the vehicle reference point's height; None: unknown); the radar (``add_radar``
        history at the exposure, or ``radar_distance_m`` as measured then) replaces it when the two agree
        (the radar is precise but may be looking at the ground beside the platform). The height at
        arrival instead would bias every fix by the height change over the frame latency.

        ``prepare`` + ``FrameJob.detect`` + ``finish`` are the same in three steps, for a caller that
        runs the detection (the pure, costly part) on a worker thread."""
        job = self.prepare(image, exposure_s, height_above_roof_m=height_above_roof_m,
                           roof_down_m=roof_down_m, radar_distance_m=radar_distance_m,
                           platform_estimate_ned_m=platform_estimate_ned_m)
        if isinstance(job, VisionResult):
            return job
        return self.finish(job, job.detect())

    def prepare(self, image: np.ndarray | None, exposure_s: float, *,
                height_above_roof_m: float | None = None,
                roof_down_m: float | None = None, radar_distance_m: float | None = None,
                platform_estimate_ned_m: Vec3 | None = None) -> FrameJob | VisionResult:
        """Pair the frame with the state at its exposure and choose the detector and its prior: a
        ``FrameJob`` (run ``job.detect()``, anywhere, then ``finish``), or the result at once when the
        exposure is outside the histories."""
        self.stats.frames += 1
        try:
            g = self.gimbal.at(exposure_s)
            pose = self.poses.at(exposure_s)
        except GeometryError:
            return VisionResult((), None, None, math.nan, self.verified)
        if roof_down_m is not None and math.isfinite(roof_down_m):
            height_above_roof_m = roof_down_m - pose.position_ned_m[2]
        if radar_distance_m is None:
            d = self._radar_at(exposure_s)
            if d is not None:
                roll, pitch, _ = quat_to_euler(pose.attitude_q)
                radar_distance_m = height_from_distance_sensor(d, roll, pitch)
        prior = self._prior(exposure_s, g)
        est_prior, rng_est = self._estimate_prior(g, pose.position_ned_m, pose.attitude_q,
                                                  platform_estimate_ned_m)
        if prior is None:
            prior = est_prior
        detector = self.detector_for(rng_est)
        return FrameJob(image, exposure_s, detector, prior, g, pose, height_above_roof_m, radar_distance_m)

    def finish(self, job: FrameJob, dets: tuple[Detection, ...]) -> VisionResult:
        """The frame's marker fix and the pipeline's state from ``job``'s detections (in frame order)."""
        exposure_s, g, pose = job.exposure_s, job.gimbal, job.pose
        radar_distance_m = job.radar_distance_m
        near = [d for d in dets if d.stage == "near" and d.verified]
        self.stats.detections_far += sum(1 for d in dets if d.stage == "far")
        self.stats.detections_near += len(near)
        marker = near[0] if near else None
        fix = None
        rng = math.nan
        if marker is not None:
            h = job.height_above_roof_m
            c = self.config
            if (radar_distance_m is not None and math.isfinite(radar_distance_m) and h is not None
                    and radar_distance_m < c.max_height_for_radar_m
                    and abs(radar_distance_m - h) < c.radar_gate_m):
                h = radar_distance_m
            # the geometry in the pinhole's ideal pixels: the detection undistorted (as points on its
            # boundaries; the same object for a camera without distortion)
            pinhole = c.intrinsics.pinhole
            ideal = undistort_detection(marker, c.intrinsics)
            # the marker centre's image from the ring's conic and the (level) roof plane's orientation,
            # exact under perspective: the ellipse centre is 10-30 px off below 2 m
            if ideal.conic is not None:
                ctr = circle_centre_px(ideal.conic, ned_to_camera((0.0, 0.0, 1.0), g), pinhole)
                if ctr is not None:
                    ideal = dataclasses.replace(ideal, center_px=ctr)
                    marker = dataclasses.replace(marker, center_px=c.intrinsics.distort_px(ctr))
            try:
                rel = fix_from_detection(exposure_s, ideal, g, pose.attitude_q, pinhole,
                                         height_above_roof_m=h, config=c.geometry)
                fix = platform_position_enu(rel, pose.position_ned_m)
                rng = rel.range_m
                self.stats.marker_fixes += 1
                if not math.isfinite(self.stats.first_marker_detection_range_m):
                    self.stats.first_marker_detection_range_m = rel.range_m
            except GeometryError:
                self.stats.geometry_rejected += 1
            self._last = (exposure_s, marker, g)
            self.stats.marker_last_seen_s = exposure_s
            self._streak += 1
            if self._streak >= self.config.confirm_frames:
                self.verified = True
        else:
            self._streak = 0
        return VisionResult(dets, marker, fix, rng, self.verified)

    def gimbal_command(self, t_s: float, result: VisionResult | None,
                       target_direction_ned: Vec3 | None) -> GimbalCommand | None:
        """Where the gimbal should point now (earth frame); None until the gimbal has reported."""
        if not len(self.gimbal):
            return None
        try:
            g = self.gimbal.at(t_s)
        except GeometryError:
            g = self.gimbal.at(self.gimbal.last_time_s)
        det = result.marker if result is not None else None
        return self.tracker.update(t_s, det, g.pitch_rad, g.yaw_rad, target_direction_ned)

    def reset_verification(self) -> None:
        self.verified = False
        self._streak = 0
