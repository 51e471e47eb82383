"""Vision geometry (pixel -> relative marker position), histories, tracker, ROI prior, gimbal MAVLink."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from companion.common.frames import euler_to_quat, quat_rotate
from companion.vision.geometry import (
    CameraIntrinsics,
    GeometryConfig,
    GeometryError,
    GimbalAttitude,
    GimbalHistory,
    PoseHistory,
    PoseUnavailableError,
    RangeMethod,
    camera_ray_to_ned,
    fix_from_detection,
    ned_to_camera,
    platform_position_enu_from_history,
    pointing_angles,
    relative_fix,
)
from companion.vision.tracker import GimbalTracker, TrackMode, predict_track_prior

K = CameraIntrinsics.from_hfov(640, 480, math.radians(60.0))
OFFSET = (0.10, 0.0, 0.05)
LEVEL = euler_to_quat(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Det:
    stage: str
    center_px: tuple[float, float]
    axes_px: tuple[float, float]
    angle_deg: float = 0.0
    score: float = 1.0
    verified: bool = True


def _project(rel_marker_ned: np.ndarray, gimbal: GimbalAttitude, q_vehicle: tuple[float, float, float, float]
             ) -> tuple[tuple[float, float], float]:
    """Ground-truth pixel and full major axis of the marker (D = 1.2 m) at ``rel`` from the vehicle."""
    cam = np.asarray(quat_rotate(q_vehicle, OFFSET))
    v = rel_marker_ned - cam
    uv = K.project_cam(ned_to_camera(tuple(v), gimbal))
    assert uv is not None
    return uv, K.fx_px * 1.20 / float(np.linalg.norm(v))


def test_camera_frame_conventions() -> None:
    down = GimbalAttitude(-math.pi / 2, 0.0)
    # pixel centres at integer coordinates: the optical axis goes through (319.5, 239.5)
    axis = camera_ray_to_ned(K.pixel_to_ray_cam(319.5, 239.5), down)
    assert axis == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)
    fwd = GimbalAttitude(0.0, math.pi / 2)    # looking east
    assert camera_ray_to_ned((0, 0, 1), fwd) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)
    assert camera_ray_to_ned((1, 0, 0), fwd) == pytest.approx((-1.0, 0.0, 0.0), abs=1e-12)   # right=S
    assert camera_ray_to_ned((0, 1, 0), fwd) == pytest.approx((0.0, 0.0, 1.0), abs=1e-12)    # down=D
    p, y = pointing_angles((1.0, 1.0, math.sqrt(2.0)))
    assert p == pytest.approx(-math.pi / 4) and y == pytest.approx(math.pi / 4)
    assert K.fx_px == pytest.approx(320 / math.tan(math.radians(30)))


@pytest.mark.parametrize("rel,pitch_deg", [((3.0, 1.0, 8.0), -65.0), ((25.0, -4.0, 6.0), -12.0),
                                           ((0.3, 0.2, 2.0), -85.0)])
def test_relative_fix_recovers_truth_with_tilted_vehicle(rel: tuple[float, float, float],
                                                          pitch_deg: float) -> None:
    q = euler_to_quat(math.radians(4.0), math.radians(-6.0), math.radians(30.0))
    truth = np.asarray(rel)
    gimbal = GimbalAttitude(math.radians(pitch_deg), math.atan2(rel[1], rel[0]) + 0.05)
    uv, major = _project(truth, gimbal, q)
    h = rel[2]
    for kwargs, method in (({"height_above_roof_m": h}, RangeMethod.HEIGHT_AND_SIZE),):
        fix = relative_fix(1.5, uv, major, gimbal, q, K, **kwargs)
        assert fix.method is method and fix.range_consistent
        assert np.allclose(fix.relative_position_ned_m, truth, atol=1e-6)
    only_h = relative_fix(1.5, uv, None, gimbal, q, K, height_above_roof_m=h)
    only_s = relative_fix(1.5, uv, major, gimbal, q, K)
    assert only_h.method is RangeMethod.HEIGHT and only_s.method is RangeMethod.SIZE
    assert np.allclose(only_h.relative_position_ned_m, truth, atol=1e-6)
    assert np.allclose(only_s.relative_position_ned_m, truth, atol=1e-6)
    assert fix.measured_at_s == 1.5


def test_height_preferred_when_steep_size_when_shallow() -> None:
    # steep (nadir-ish) ray: the height std along the ray is small -> the fused std is close to height-only
    steep = GimbalAttitude(math.radians(-80.0), 0.0)
    uv, major = _project(np.array([1.5, 0.0, 10.0]), steep, LEVEL)
    fh = relative_fix(0.0, uv, None, steep, LEVEL, K, height_above_roof_m=10.0, height_std_m=0.05)
    fs = relative_fix(0.0, uv, major, steep, LEVEL, K)
    fb = relative_fix(0.0, uv, major, steep, LEVEL, K, height_above_roof_m=10.0, height_std_m=0.05)
    assert np.linalg.norm(fh.std_m) < np.linalg.norm(fs.std_m)
    assert np.linalg.norm(fb.std_m) <= np.linalg.norm(fh.std_m) + 1e-12
    # shallow ray (10 m ahead per 1 m down): the height error is amplified 10x -> size wins
    shallow = GimbalAttitude(math.atan2(-1.0, 10.0), 0.0)
    uv, major = _project(np.array([10.0, 0.0, 1.05]), shallow, LEVEL)
    fh = relative_fix(0.0, uv, None, shallow, LEVEL, K, height_above_roof_m=1.05, height_std_m=0.10)
    fs = relative_fix(0.0, uv, major, shallow, LEVEL, K)
    assert np.linalg.norm(fs.std_m) < np.linalg.norm(fh.std_m)


def test_inconsistent_size_is_dropped_and_far_stage_size_ignored() -> None:
    g = GimbalAttitude(math.radians(-70.0), 0.0)
    truth = np.array([3.0, 0.0, 8.0])
    uv, major = _project(truth, g, LEVEL)
    fix = relative_fix(0.0, uv, major * 2.0, g, LEVEL, K, height_above_roof_m=8.0)   # e.g. inner ring taken
    assert not fix.range_consistent and fix.method is RangeMethod.HEIGHT
    assert np.allclose(fix.relative_position_ned_m, truth, atol=1e-6)
    far = Det("far", uv, (major * 3, major))
    with pytest.raises(GeometryError, match="no range source"):
        fix_from_detection(0.0, far, g, LEVEL, K)
    near = fix_from_detection(0.0, Det("near", uv, (major, major * 0.4)), g, LEVEL, K)
    assert near.method is RangeMethod.SIZE
    semi = fix_from_detection(0.0, Det("near", uv, (major / 2, major * 0.2)), g, LEVEL, K,
                              config=GeometryConfig(axes_are_full_lengths=False))
    assert np.allclose(semi.relative_position_ned_m, near.relative_position_ned_m)


def test_ray_above_horizon_is_refused() -> None:
    g = GimbalAttitude(math.radians(10.0), 0.0)
    with pytest.raises(GeometryError):
        relative_fix(0.0, (320, 240), 50.0, g, LEVEL, K, height_above_roof_m=5.0)


def test_noise_std_is_consistent_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    g = GimbalAttitude(math.radians(-50.0), 0.3)
    truth = np.array([6.0, 2.0, 7.0])
    uv, _ = _project(truth, g, LEVEL)
    cfg = GeometryConfig(gimbal_angle_std_rad=0.0, pixel_std_px=1.0)
    errs, stds = [], None
    for _ in range(400):
        u = uv[0] + rng.normal(0, 1.0)
        v = uv[1] + rng.normal(0, 1.0)
        h = 7.0 + rng.normal(0, 0.05)
        fix = relative_fix(0.0, (u, v), None, g, LEVEL, K, height_above_roof_m=h, height_std_m=0.05,
                           config=cfg)
        errs.append(np.asarray(fix.relative_position_ned_m) - truth)
        stds = fix.std_m
    emp = np.std(np.asarray(errs), axis=0)
    assert stds is not None
    assert np.all(emp < 1.3 * np.asarray(stds) + 1e-3) and np.all(emp > 0.7 * np.asarray(stds) - 1e-3)


def test_pose_history_interpolates_and_enu_output() -> None:
    hist = PoseHistory(max_samples=8, max_extrapolation_s=0.05)
    with pytest.raises(PoseUnavailableError):
        hist.at(0.0)
    hist.add(1.0, (0.0, 0.0, -10.0), euler_to_quat(0, 0, 0.0))
    hist.add(0.9, (-1.0, 0.0, -10.0), euler_to_quat(0, 0, -0.2))    # out of order insert
    hist.add(1.1, (1.0, 2.0, -10.0), euler_to_quat(0, 0, 0.2))
    p = hist.at(1.05)
    assert p.position_ned_m == pytest.approx((0.5, 1.0, -10.0))
    w, x, y, z = p.attitude_q
    assert 2 * math.atan2(z, w) == pytest.approx(0.1)
    assert hist.at(1.14).position_ned_m == pytest.approx((1.0, 2.0, -10.0))   # held within tolerance
    with pytest.raises(PoseUnavailableError):
        hist.at(1.2)
    g = GimbalAttitude(-math.pi / 2 + 0.01, 0.0)
    fix = relative_fix(1.05, (319.5, 239.5), None, g, LEVEL, K, height_above_roof_m=10.0,
                       camera_offset_frd_m=(0.0, 0.0, 0.0))
    out = platform_position_enu_from_history(fix, hist)
    assert out.position_enu_m == pytest.approx((1.0, 0.5 + 0.1, 0.0), abs=2e-3)   # ENU: x east, y north, z up
    gh = GimbalHistory()
    gh.add(0.0, GimbalAttitude(-1.0, math.pi - 0.1))
    gh.add(1.0, GimbalAttitude(-0.5, -math.pi + 0.1))
    mid = gh.at(0.5)
    assert mid.pitch_rad == pytest.approx(-0.75) and abs(abs(mid.yaw_rad) - math.pi) < 1e-9   # shorter arc


def test_tracker_centres_the_target_and_points_at_estimate_when_lost() -> None:
    trk = GimbalTracker(K)
    pitch, yaw = -0.5, 0.0
    target = np.array([10.0, 4.0, 12.0])      # camera -> platform, NED
    t = 0.0
    for _ in range(40):
        g = GimbalAttitude(pitch, yaw)
        uv = K.project_cam(ned_to_camera(tuple(target), g))
        assert uv is not None
        cmd = trk.update(t, Det("near", uv, (40.0, 30.0)), pitch, yaw, None)
        pitch, yaw = cmd.as_tuple()             # ideal gimbal: reaches the command each step
        t += 1 / 30
    assert cmd.mode is TrackMode.TRACKING
    want = pointing_angles(target)
    assert pitch == pytest.approx(want[0], abs=1e-3) and yaw == pytest.approx(want[1], abs=1e-3)
    # lost: coast briefly, then point at the (different) estimate
    est = np.array([-5.0, -5.0, 10.0])
    modes = []
    for _ in range(60):
        cmd = trk.update(t, None, pitch, yaw, tuple(est))
        pitch, yaw = cmd.as_tuple()
        modes.append(cmd.mode)
        t += 1 / 30
    assert TrackMode.COASTING in modes and modes[-1] is TrackMode.ESTIMATE
    want = pointing_angles(est)
    assert pitch == pytest.approx(want[0], abs=1e-2) and yaw == pytest.approx(want[1], abs=1e-2)
    # slew limit respected
    c = trk.config
    prev = cmd
    cmd = trk.update(t + 0.01, None, pitch, yaw, (10.0, 10.0, 0.1))
    assert abs(cmd.yaw_cmd_rad - prev.yaw_cmd_rad) <= c.max_rate_rad_s * (t + 0.01 - prev.time_s) + 1e-9
    assert abs(cmd.yaw_cmd_rad - prev.yaw_cmd_rad) < 0.5
    hold = GimbalTracker(K).update(0.0, None, -0.3, 0.2, None)
    assert hold.mode is TrackMode.HOLD and hold.as_tuple() == pytest.approx((-0.3, 0.2))


def test_tracker_feed_forward_reduces_lag_on_moving_target() -> None:
    def run(ff: float) -> float:
        from companion.vision.tracker import GimbalTrackerConfig
        trk = GimbalTracker(K, GimbalTrackerConfig(ff_lead_s=ff))
        pitch, yaw, t, errs = -0.6, 0.0, 0.0, []
        for k in range(90):
            target = np.array([10.0, -5.0 + 3.0 * t, 10.0])
            g = GimbalAttitude(pitch, yaw)
            uv = K.project_cam(ned_to_camera(tuple(target), g))
            assert uv is not None
            cmd = trk.update(t, Det("near", uv, (40, 30)), pitch, yaw, tuple(target))
            pitch, yaw = cmd.as_tuple()
            t += 1 / 30
            if k > 30:
                errs.append(abs(yaw - pointing_angles(np.array([10.0, -5.0 + 3.0 * t, 10.0]))[1]))
        return float(np.mean(errs))
    assert run(1 / 30) < 0.5 * run(0.0)


def test_track_prior_follows_gimbal_motion() -> None:
    g0 = GimbalAttitude(-0.8, 0.0)
    target = (8.0, 2.0, 9.0)
    uv0 = K.project_cam(ned_to_camera(target, g0))
    assert uv0 is not None
    det = Det("near", uv0, (60.0, 40.0))
    g1 = GimbalAttitude(-0.9, 0.15)
    prior = predict_track_prior(0.1, 0.0, det, g0, g1, K, range_ratio=1.1)
    assert prior is not None and prior.in_view
    uv1 = K.project_cam(ned_to_camera(target, g1))
    assert uv1 is not None
    assert prior.center_px == pytest.approx(uv1, abs=1e-6)
    assert prior.major_axis_px == pytest.approx(66.0) and prior.search_radius_px >= 0.75 * 66.0
    assert predict_track_prior(5.0, 0.0, det, g0, g1, K) is None     # too old


def test_gimbal_mavlink_helpers_roundtrip() -> None:
    import os
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink

    from companion.link import gimbal as gm

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=154)
    mav.robust_parsing = True
    cmd = gm.gimbal_manager_set_pitchyaw(-0.7, 3.5, math.nan, 0.1)
    got = mav.parse_buffer(cmd.pack(mav))
    assert got is not None and got[0].get_type() == "GIMBAL_MANAGER_SET_PITCHYAW"
    m = got[0]
    assert (m.target_system, m.target_component, m.gimbal_device_id) == (1, 1, 154)
    assert m.flags & gm.FLAG_YAW_IN_EARTH_FRAME and m.pitch == pytest.approx(-0.7)
    assert m.yaw == pytest.approx(3.5 - 2 * math.pi) and math.isnan(m.pitch_rate)
    st = gm.gimbal_device_attitude_status(1234, 0.0, -0.6, 2.0, rates_rad_s=(0.0, 0.1, 0.2))
    dec = gm.parse_gimbal_device_attitude_status(mav.parse_buffer(st.pack(mav))[0])
    assert dec.time_boot_ms == 1234 and dec.pitch_rad == pytest.approx(-0.6, abs=1e-6)
    assert dec.yaw_earth_rad == pytest.approx(2.0, abs=1e-6) and dec.device_id == 154
    assert dec.rates_rad_s == pytest.approx((0.0, 0.1, 0.2))
    veh = gm.gimbal_device_attitude_status(5, 0.0, -0.6, 0.5, yaw_in_earth=False)
    dv = gm.parse_gimbal_device_attitude_status(mav.parse_buffer(veh.pack(mav))[0], vehicle_yaw_rad=1.0)
    assert dv.yaw_vehicle_rad == pytest.approx(0.5, abs=1e-6)
    assert dv.yaw_earth_rad == pytest.approx(1.5, abs=1e-6)
    with pytest.raises(gm.GimbalMessageError):
        gm.parse_gimbal_device_attitude_status(cmd)
    ax, ay, dist = gm.landing_target_angles((3.0, 0.0, 4.0), euler_to_quat(0, 0, 0))
    assert (ax, ay, dist) == pytest.approx((math.atan2(3, 4), 0.0, 5.0))
    lt = gm.landing_target(10_000, (5.0, -2.0, -1.5), angle_x_rad=ax, distance_m=dist)
    d = mav.parse_buffer(lt.pack(mav))[0]
    assert d.frame == mavlink.MAV_FRAME_LOCAL_NED and d.position_valid == 1
    assert d.type == mavlink.LANDING_TARGET_TYPE_VISION_FIDUCIAL
    assert (d.x, d.y, d.z) == pytest.approx((5.0, -2.0, -1.5)) and d.distance == pytest.approx(5.0)
    with pytest.raises(gm.GimbalMessageError):
        gm.landing_target(0, (math.nan, 0.0, 0.0))


def test_intrinsics_match_the_sitl_camera() -> None:
    from sitl.camera.model import CameraIntrinsics as SitlIntrinsics
    sc = SitlIntrinsics()
    assert (K.cx_px, K.cy_px, K.fx_px) == pytest.approx((sc.cx_px, sc.cy_px, sc.fx_px))


@pytest.mark.parametrize("rel", [(1.0, 0.4, 1.0), (3.0, -2.0, 4.0), (12.0, 5.0, 6.0)])
def test_circle_centre_from_conic_is_the_projected_centre(rel: tuple[float, float, float]) -> None:
    """The pole of the roof's vanishing line w.r.t. the ring's image ellipse is the image of the ring's
    centre, exactly (the ellipse centre is off by the perspective shift)."""
    import cv2

    from companion.vision.geometry import circle_centre_px
    v = np.asarray(rel, float)
    g = GimbalAttitude(*pointing_angles(tuple(v)))
    g = GimbalAttitude(g.pitch_rad + 0.08, g.yaw_rad - 0.05, 0.03)     # marker off-centre, image rolled
    ring = np.array([v + 0.6 * np.array([math.cos(t), math.sin(t), 0.0])
                     for t in np.linspace(0, 2 * math.pi, 400, endpoint=False)])
    uv = np.array([K.project_cam(ned_to_camera(tuple(p), g)) for p in ring])
    (cx, cy), (d1, d2), ang = cv2.fitEllipse(uv.astype(np.float32))
    conic = (cx, cy, d1 / 2.0, d2 / 2.0, ang)
    truth = K.project_cam(ned_to_camera(tuple(v), g))
    got = circle_centre_px(conic, ned_to_camera((0.0, 0.0, 1.0), g), K)
    assert got is not None
    assert got == pytest.approx(truth, abs=0.05)
    if rel[2] < 2.0:
        assert math.dist((cx, cy), truth) > 3.0      # the naive ellipse centre is visibly off
