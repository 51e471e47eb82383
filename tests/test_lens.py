"""The camera model with lens distortion (``companion.common.lens``), undistorted detections, the SITL's
distorted camera (projection, renderer remap) and the scenario's ``[camera]`` table."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.common.configio import ConfigError
from companion.common.lens import CameraIntrinsics, LensError, fit_ellipse
from companion.vision.detection import Detection
from companion.vision.geometry import circle_centre_px, undistort_detection

NOMINAL = CameraIntrinsics.from_hfov()
WIDE = CameraIntrinsics(640, 480, 548.2, 547.6, 327.4, 234.9, (-0.25, 0.08, 0.0, 0.0, 0.0))
RATIONAL = CameraIntrinsics(640, 480, 548.2, 547.6, 327.4, 234.9,
                            (-0.3, 0.1, 0.001, -0.0008, -0.01, 0.05, 0.01, 0.0))


def _grid(intr: CameraIntrinsics, n: int = 25) -> np.ndarray:
    uu, vv = np.meshgrid(np.linspace(0, intr.width_px - 1, n), np.linspace(0, intr.height_px - 1, n))
    return np.column_stack((uu.ravel(), vv.ravel()))


@pytest.mark.parametrize("intr", [WIDE, RATIONAL], ids=["plumb_bob", "rational"])
def test_undistort_then_distort_round_trips_over_the_whole_image(intr: CameraIntrinsics) -> None:
    raw = _grid(intr)
    ideal = intr.undistort_px(raw)
    # barrel: the corners move out (the ideal image is larger than the raw one), the centre stays
    assert np.abs(ideal - raw).max() > 40.0
    back = np.array([intr.distort_px((float(u), float(v))) for u, v in ideal])
    assert np.abs(back - raw).max() < 1e-6
    # rays: pixel -> ray -> pixel, and the ray agrees with the undistorted point
    for u, v in raw[::7]:
        ray = intr.pixel_to_ray_cam(float(u), float(v))
        assert math.isclose(math.hypot(*ray), 1.0, rel_tol=1e-12)
        uv = intr.project_cam(ray)
        assert uv is not None and abs(uv[0] - u) < 1e-6 and abs(uv[1] - v) < 1e-6


def test_distort_matches_opencv_project_points() -> None:
    import cv2

    g = np.random.default_rng(2)
    pts = np.column_stack((g.uniform(-0.6, 0.6, 200), g.uniform(-0.45, 0.45, 200), np.ones(200)))
    ref, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), RATIONAL.camera_matrix,
                               np.asarray(RATIONAL.distortion))
    ours = np.array([RATIONAL.project_cam(p) for p in pts])
    assert np.abs(ours - ref.reshape(-1, 2)).max() < 1e-9


def test_no_distortion_is_the_plain_pinhole_and_the_same_objects() -> None:
    assert NOMINAL.pinhole is NOMINAL and not NOMINAL.has_distortion
    assert NOMINAL.distort_px((12.5, 40.25)) == (12.5, 40.25)
    det = Detection("near", (300.0, 200.0), (40.0, 30.0), 10.0, 0.9, True,
                    conic=(300.0, 200.0, 41.0, 31.0, 10.0))
    assert undistort_detection(det, NOMINAL) is det
    # zero coefficients are no distortion either
    z = dataclasses.replace(NOMINAL, distortion=(0.0, 0.0, 0.0, 0.0, 0.0))
    assert z.pixel_to_ray_cam(10.0, 20.0) == NOMINAL.pixel_to_ray_cam(10.0, 20.0)


@pytest.mark.parametrize("coeffs, why", [
    ((-0.6, 0.0, 0.0, 0.0, 0.0), "folds back"),           # strong barrel without k2: r(1 + k1 r^2) turns over
    ((0.1, 0.2, 0.3), "4, 5 or 8"),
    ((-0.25, 0.08, 0.0, 0.0, math.nan), "invalid"),
])
def test_models_that_cannot_be_inverted_over_the_image_are_refused(coeffs: tuple, why: str) -> None:
    with pytest.raises(LensError, match=why):
        CameraIntrinsics(640, 480, 554.0, 554.0, 319.5, 239.5, coeffs)


def test_fit_ellipse_recovers_an_exact_ellipse() -> None:
    th = np.linspace(0.0, 2.0 * math.pi, 36, endpoint=False)
    t = math.radians(125.0)
    pts = np.column_stack((100.0 + 50.0 * np.cos(th) * math.cos(t) - 20.0 * np.sin(th) * math.sin(t),
                           80.0 + 50.0 * np.cos(th) * math.sin(t) + 20.0 * np.sin(th) * math.cos(t)))
    e = fit_ellipse(pts)
    assert e is not None
    assert np.allclose(e, (100.0, 80.0, 50.0, 20.0, 125.0), atol=1e-7)
    assert fit_ellipse(np.column_stack((np.arange(10.0), np.arange(10.0)))) is None     # a line


def _circle_image(intr: CameraIntrinsics, centre_cam: np.ndarray, normal: np.ndarray, radius: float,
                  n: int = 720) -> np.ndarray:
    """Raw pixels of a 3-D circle (camera frame) through ``intr`` (lens included)."""
    a = np.cross(normal, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(normal, a)
    th = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    pts = centre_cam + radius * (np.cos(th)[:, None] * a + np.sin(th)[:, None] * b)
    return np.array([intr.project_cam(p) for p in pts])


def test_an_undistorted_off_centre_marker_gives_the_pinhole_geometry() -> None:
    """A 1.2 m ring seen off-centre through the wide lens: its raw ellipse (fitted to the distorted
    boundary, as the detector does) undistorted is the pinhole's image of the ring, and the marker centre
    computed from it is the true centre's ray; taken as a pinhole ellipse it is pixels off."""
    normal = np.array([0.0, -0.5, -1.0])
    normal /= np.linalg.norm(normal)
    centre = np.array([2.6, 1.9, 6.0])            # ~24 deg right, 17 deg down: the outer part of the image
    raw = _circle_image(WIDE, centre, -normal, 0.6)
    e_raw = fit_ellipse(raw)
    assert e_raw is not None
    det = Detection("near", (e_raw[0], e_raw[1]), (e_raw[2], e_raw[3]), e_raw[4], 0.9, True, conic=e_raw)
    ideal = undistort_detection(det, WIDE)
    e_true = fit_ellipse(_circle_image(WIDE.pinhole, centre, -normal, 0.6))
    assert e_true is not None and ideal.conic is not None
    # within what fitting an ellipse to a not-quite-ellipse (the distorted ring) leaves
    assert abs(ideal.conic[0] - e_true[0]) < 0.3 and abs(ideal.conic[1] - e_true[1]) < 0.3
    assert abs(ideal.conic[2] - e_true[2]) < 0.3 and abs(ideal.conic[3] - e_true[3]) < 0.3
    true_uv = WIDE.pinhole.project_cam(centre)
    assert true_uv is not None
    ctr = circle_centre_px(ideal.conic, normal, WIDE.pinhole)
    assert ctr is not None and math.dist(ctr, true_uv) < 0.3
    # the same raw ellipse treated as a pinhole image: several pixels off
    naive = circle_centre_px(e_raw, normal, WIDE.pinhole)
    assert naive is not None and math.dist(naive, true_uv) > 5.0
    # back to raw pixels: where the lens images the marker centre
    raw_centre = WIDE.project_cam(centre)
    assert raw_centre is not None and math.dist(WIDE.distort_px(ctr), raw_centre) < 0.3


# -- the SITL's camera ----------------------------------------------------------------------------


def test_sitl_projection_and_rays_with_distortion_round_trip() -> None:
    from sitl.camera.model import CameraIntrinsics as SitlCamera
    from sitl.camera.model import CameraPose, look_at_rotation, pixel_ray, project

    cam = SitlCamera.calibrated(640, 480, WIDE.fx_px, WIDE.fy_px, WIDE.cx_px, WIDE.cy_px, WIDE.distortion)
    assert cam.lens == WIDE and cam.hfov_deg == pytest.approx(WIDE.hfov_deg)
    pose = CameraPose.from_matrix((0.0, 0.0, -10.0), look_at_rotation((0.0, 0.0, -10.0), (20.0, 5.0, 0.0)))
    raw = _grid(WIDE, 9)
    rays = pixel_ray(cam, pose, raw[:, 0], raw[:, 1])
    uv = project(cam, pose, np.asarray(pose.position_ned_m) + 30.0 * rays)
    assert np.abs(uv - raw).max() < 1e-6
    # the ideal camera projects the same points elsewhere (off axis)
    ideal = project(SitlCamera(), pose, np.asarray(pose.position_ned_m) + 30.0 * rays)
    assert np.abs(ideal - raw).max() > 20.0


def test_sitl_camera_refuses_an_inconsistent_or_bad_lens() -> None:
    from sitl.camera.model import CameraIntrinsics as SitlCamera
    from sitl.camera.model import CameraModelError

    with pytest.raises(CameraModelError, match="contradicts"):
        SitlCamera(hfov_deg=60.0, focal_px=(500.0, 500.0))
    with pytest.raises(CameraModelError, match="not invertible"):
        SitlCamera(distortion=(-0.6, 0.0, 0.0, 0.0, 0.0))


def test_rendered_distorted_frame_shows_the_marker_where_the_lens_puts_it() -> None:
    """The renderer draws the ideal image on its canvas and remaps it through the lens: the marker the
    detector finds in the raw frame is where the lens model projects the true centre, and undistorted it
    is where the pinhole would have drawn it."""
    from companion.common.marker import load_marker
    from companion.vision.detector import MarkerDetector
    from sitl.camera.model import CameraIntrinsics as SitlCamera
    from sitl.camera.model import CameraPose, look_at_rotation, project
    from sitl.camera.render.scene import scene_for_platform
    from sitl.camera.renderer import render
    from sitl.types import PlatformState

    cam = SitlCamera.calibrated(640, 480, WIDE.fx_px, WIDE.fy_px, WIDE.cx_px, WIDE.cy_px, WIDE.distortion)
    plat = PlatformState(0.0, (7.0, 50.0, -2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.6)
    eye = (3.0, 46.0, -9.0)
    pose = CameraPose.from_matrix(eye, look_at_rotation(eye, (5.2, 52.0, -2.0)))   # marker off-centre
    scene = scene_for_platform(plat, load_marker(), motion_blur=False, noise_sigma=0.0)
    frame = render(0.0, pose, cam, scene, 1)
    assert frame.image_bgr.shape == (480, 640, 3) and frame.intrinsics == cam
    truth_raw = project(cam, pose, np.asarray([plat.position_ned_m]))[0]
    truth_ideal = project(SitlCamera(), pose, np.asarray([plat.position_ned_m]))[0]
    assert frame.marker_centre_px is not None and math.dist(frame.marker_centre_px, truth_raw) < 1e-6
    assert math.dist(truth_raw, truth_ideal) > 10.0 and math.dist(truth_raw, (WIDE.cx_px, WIDE.cy_px)) > 150
    dets = [d for d in MarkerDetector().detect(frame.image_bgr) if d.stage == "near" and d.verified]
    assert dets, "the marker is found in the raw (distorted) frame"
    d = dets[0]
    assert math.dist(d.center_px, truth_raw) < 3.0           # the ring's centre (perspective: ~1 px)
    ideal = undistort_detection(d, WIDE)
    pinhole_truth = WIDE.pinhole.project_cam(
        np.asarray(pose.R).T @ (np.asarray(plat.position_ned_m) - np.asarray(pose.position_ned_m)))
    assert pinhole_truth is not None and math.dist(ideal.center_px, pinhole_truth) < 3.0


def test_an_ideal_camera_renders_as_before() -> None:
    """No distortion: the render path is the pinhole's (the remap is not involved)."""
    from sitl.camera.model import CameraIntrinsics as SitlCamera
    from sitl.camera.render.lens import lens_remap

    lens_remap.cache_clear()
    from sitl.camera.model import CameraPose, look_at_rotation
    from sitl.camera.render.scene import scene_for_platform
    from sitl.camera.renderer import render
    from sitl.types import PlatformState

    plat = PlatformState(0.0, (7.0, 50.0, -2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.6)
    pose = CameraPose.from_matrix((2.0, 44.0, -8.0), look_at_rotation((2.0, 44.0, -8.0), (7.0, 50.0, -2.0)))
    render(0.0, pose, SitlCamera(), scene_for_platform(plat), 1)
    assert lens_remap.cache_info().currsize == 0


def test_lens_remap_canvas_covers_the_lens_view() -> None:
    from sitl.camera.model import CameraIntrinsics as SitlCamera
    from sitl.camera.render.lens import lens_remap

    cam = SitlCamera.calibrated(640, 480, WIDE.fx_px, WIDE.fy_px, WIDE.cx_px, WIDE.cy_px, WIDE.distortion)
    r = lens_remap(cam)
    assert r.canvas.width_px > 700 and r.canvas.height_px > 520 and not r.canvas.has_distortion
    assert (r.canvas.fx_px, r.canvas.fy_px) == (cam.fx_px, cam.fy_px)
    assert lens_remap(cam) is r                      # built once


# -- the scenario's [camera] ----------------------------------------------------------------------


def test_scenario_camera_table() -> None:
    from sitl.camera.model import CameraIntrinsics as SitlCamera
    from sitl.scenario import load_scenario, scenario_from_dict

    sc = load_scenario("sim_a_wide_lens")
    assert sc.camera.distortion == (-0.25, 0.08, 0.0, 0.0, 0.0)
    assert sc.camera.lens() == WIDE
    assert sc.camera.nominal == NOMINAL                      # what a companion without calibration assumes
    assert SitlCamera.from_spec(sc.camera).lens == WIDE
    # no [camera]: the default camera, exactly as before
    plain = load_scenario("sim_a_straight")
    assert SitlCamera.from_spec(plain.camera) == SitlCamera() and plain.camera.nominal == NOMINAL
    for table, key in (({"distortion": [0.1, 0.2, 0.3]}, "camera.distortion"),
                       ({"distortion": [-0.9, 0.0, 0.0, 0.0]}, "camera.distortion"),
                       ({"focal_px": [500.0]}, "camera.focal_px"),
                       ({"principal_point_px": [1.0, 2.0, 3.0]}, "camera.principal_point_px"),
                       ({"hfov_deg": 200.0}, "camera.hfov_deg")):
        with pytest.raises(ConfigError) as ei:
            scenario_from_dict({"name": "x", "camera": table}, "bad.toml")
        assert ei.value.key == key and "bad.toml" in str(ei.value)
