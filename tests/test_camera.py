"""Camera model, renderer, synthetic views and the MJPEG stream."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from companion.common.frames import euler_to_quat
from companion.common.marker import load_marker
from sitl.camera.model import (
    CameraIntrinsics,
    CameraModelError,
    CameraPose,
    camera_pose,
    look_at_rotation,
    pixel_ray,
    pointing_vector_ned,
    project,
    project_with_depth,
)
from sitl.camera.render.ground import SKY_BGR
from sitl.camera.render.projection import clip_polygon_camera, frustum_planes
from sitl.camera.render.scene import SceneState, scatter_decoys
from sitl.camera.renderer import render
from sitl.types import PlatformState
from tools.training_views import random_decoy_view, random_view

INTR = CameraIntrinsics()


def _platform(n: float = 7.0, e: float = 50.0, roof_h: float = 2.0, heading: float = 0.6) -> PlatformState:
    return PlatformState(0.0, (n, e, -roof_h), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), heading)


def _nadir_pose(above: tuple[float, float, float]) -> CameraPose:
    return CameraPose.from_matrix(above, look_at_rotation(above, (above[0], above[1], above[2] + 10.0)))


# -- model ----------------------------------------------------------------------------------------


def test_intrinsics_k_and_fov() -> None:
    k = INTR.K
    assert k[0, 0] == pytest.approx(320.0 / math.tan(math.radians(30.0)))
    assert k[0, 0] == k[1, 1]
    assert (k[0, 2], k[1, 2]) == (319.5, 239.5)
    assert INTR.vfov_deg == pytest.approx(2 * math.degrees(math.atan(240 / k[1, 1])))
    with pytest.raises(CameraModelError):
        CameraIntrinsics(hfov_deg=0.0)
    with pytest.raises(CameraModelError):
        CameraIntrinsics(exposure_s=0.1)


def test_projection_round_trip() -> None:
    g = np.random.default_rng(3)
    for _ in range(20):
        q = euler_to_quat(*g.uniform(-1.0, 1.0, 3))
        pose = CameraPose.from_quaternion(tuple(g.uniform(-50, 50, 3)), q)
        u = g.uniform(0, INTR.width_px - 1, 50)
        v = g.uniform(0, INTR.height_px - 1, 50)
        rays = pixel_ray(INTR, pose, u, v)
        assert np.allclose(np.linalg.norm(rays, axis=1), 1.0)
        d = g.uniform(0.5, 200.0, 50)[:, None]
        pts = np.asarray(pose.position_ned_m) + rays * d
        uv = project(INTR, pose, pts)
        assert np.allclose(uv[:, 0], u, atol=1e-6) and np.allclose(uv[:, 1], v, atol=1e-6)
    # the centre pixel looks along the optical axis; points behind the camera do not project
    assert np.allclose(pixel_ray(INTR, pose, INTR.cx_px, INTR.cy_px), pose.optical_axis_ned)
    uv, z = project_with_depth(INTR, pose, np.asarray(pose.position_ned_m) - 5.0 * pose.optical_axis_ned)
    assert z[0] < 0 and np.all(np.isnan(uv))


def test_camera_pose_points_where_commanded_and_leftover_roll() -> None:
    pos = (1.0, 2.0, -20.0)
    # level vehicle: optical axis along the command, no image roll, image x horizontal
    for pitch, yaw in ((-math.pi / 2 + 1e-3, 0.3), (-0.5, 2.0), (0.2, -2.5)):
        pose = camera_pose(pos, euler_to_quat(0.0, 0.0, 1.0), pitch, yaw)
        assert np.allclose(pose.optical_axis_ned, pointing_vector_ned(pitch, yaw), atol=1e-9)
        assert abs(pose.R[2, 0]) < 1e-9  # camera x (image right) has no vertical component
    # rolled + pitched vehicle: pointing still exact, the image roll is the 2-axis leftover
    q = euler_to_quat(0.3, -0.2, 0.5)
    pose = camera_pose(pos, q, -0.6, 1.2)
    assert np.allclose(pose.optical_axis_ned, pointing_vector_ned(-0.6, 1.2), atol=1e-9)
    assert abs(pose.R[2, 0]) > 1e-3
    # the camera sits at the mount offset (0.10 m forward, 0.05 m below in FRD)
    pose0 = camera_pose(pos, (1.0, 0.0, 0.0, 0.0), -1.0, 0.0)
    assert np.allclose(pose0.position_ned_m, (1.10, 2.0, -19.95))


# -- renderer ---------------------------------------------------------------------------------------


def _clean_scene(**kw: object) -> SceneState:
    spec = dataclasses.replace(load_marker(), notch=False)
    base = {"platform": _platform(), "marker": spec, "noise_sigma": 0.0, "motion_blur": False}
    base.update(kw)
    return SceneState(**base)  # type: ignore[arg-type]


def _dark_centroid(img: np.ndarray, centre: tuple[float, float], radius_px: float) -> tuple[float, float]:
    gray = img.astype(float).mean(axis=2)
    vv, uu = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    win = (uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 < radius_px**2
    w = (255.0 - gray) * win
    return float((w * uu).sum() / w.sum()), float((w * vv).sum() / w.sum())


def test_marker_appears_at_projected_roof_centre_nadir_10m() -> None:
    ps = _platform(heading=0.6)
    scene = _clean_scene(platform=ps)
    cam = (ps.position_ned_m[0] + 1.3, ps.position_ned_m[1] - 2.1, ps.position_ned_m[2] - 10.0)
    pose = _nadir_pose(cam)
    f = render(1.0, pose, INTR, scene, rng_seed=0)
    expect = project(INTR, pose, np.asarray([ps.position_ned_m]))[0]
    assert f.marker_centre_px == pytest.approx(tuple(expect))
    r_board_px = INTR.fx_px * scene.marker.board_size_m / 2.0 / 10.0
    got = _dark_centroid(f.image_bgr, tuple(expect), 0.92 * r_board_px)
    assert math.hypot(got[0] - expect[0], got[1] - expect[1]) < 1.0, (got, expect)


def test_marker_orientation_notch_points_forward() -> None:
    spec = load_marker()  # with the notch at marker +x
    for heading in (0.0, 1.0, -2.2):
        ps = _platform(heading=heading)
        scene = _clean_scene(platform=ps, marker=spec)
        pose = _nadir_pose((ps.position_ned_m[0], ps.position_ned_m[1], ps.position_ned_m[2] - 8.0))
        img = render(0.0, pose, INTR, scene, 0).image_bgr.astype(float).mean(axis=2)
        c = project(INTR, pose, np.asarray([ps.position_ned_m]))[0]
        fwd_pt = np.asarray(ps.position_ned_m) + np.array([math.cos(heading), math.sin(heading), 0.0])
        f_dir = project(INTR, pose, fwd_pt[None])[0] - c
        f_dir /= np.linalg.norm(f_dir)
        ppm = INTR.fx_px / 8.0
        vv, uu = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
        rr = np.hypot(uu - c[0], vv - c[1])
        ann = (rr > 0.51 * ppm) & (rr < 0.57 * ppm) & (img > 128)  # white pixels of the outer ring
        d = np.array([(uu[ann] - c[0]).mean(), (vv[ann] - c[1]).mean()])
        assert d @ f_dir / np.linalg.norm(d) > 0.95


def test_clipping_behind_camera_does_not_mirror() -> None:
    ps = _platform(n=0.0, e=0.0, heading=0.0)
    # vehicle entirely behind a camera that looks north from 10 m south of... north of it
    cam = (8.0, 0.0, -1.0)
    pose = CameraPose.from_matrix(cam, look_at_rotation(cam, (30.0, 0.0, -1.0)))
    with_vehicle = render(0.0, pose, INTR, _clean_scene(platform=ps), 0).image_bgr
    without = render(0.0, pose, INTR, _clean_scene(platform=None), 0).image_bgr
    assert np.array_equal(with_vehicle, without)
    # camera beside the body, inside its length, looking forward: the box straddles the camera plane
    cam = (0.0, 1.6, -1.0)
    pose = CameraPose.from_matrix(cam, look_at_rotation(cam, (20.0, 1.6, -1.0)))
    img = render(0.0, pose, INTR, _clean_scene(platform=ps), 0).image_bgr
    assert img.shape == (480, 640, 3)
    # the body's left... right side is to the image's left: dark body pixels there, none on the right
    left, right = img[200:280, :200].mean(), img[200:280, 440:].mean()
    assert left < right
    # polygon crossing the camera plane: the clipped polygon keeps z >= near, no vertex behind
    square = np.array([[-1.0, -1.0, -2.0], [1.0, -1.0, -2.0], [1.0, 1.0, 4.0], [-1.0, 1.0, 4.0]])
    clipped = clip_polygon_camera(square, frustum_planes(INTR))
    assert clipped.shape[0] >= 3 and clipped[:, 2].min() >= 0.03 - 1e-9


def test_horizon_sky_above_ground_below() -> None:
    cam = (0.0, 0.0, -10.0)
    pose = CameraPose.from_matrix(cam, look_at_rotation(cam, (100.0, 0.0, -10.0)))
    img = render(0.0, pose, INTR, SceneState(noise_sigma=0.0, motion_blur=False), 0).image_bgr
    assert np.abs(img[:200].astype(int) - np.array(SKY_BGR)).max() <= 1
    assert np.abs(img[300:].astype(int) - np.array(SKY_BGR)).max() > 30


def test_render_deterministic_by_seed_and_timing() -> None:
    ps = _platform()
    scene = SceneState(platform=ps, marker=load_marker(), decoys=scatter_decoys(2, (7.0, 50.0, 0.0), 12.0, 8))
    cam = (-8.0, 35.0, -18.0)
    pose = CameraPose.from_matrix(cam, look_at_rotation(cam, ps.position_ned_m), (0.2, 0.6, 0.0))
    a = render(0.0, pose, INTR, scene, 5).image_bgr
    b = render(0.0, pose, INTR, scene, 5).image_bgr
    c = render(0.0, pose, INTR, scene, 6).image_bgr
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    ts = []
    for i in range(30):
        t0 = time.perf_counter()
        render(i / 30.0, pose, INTR, scene, i)
        ts.append((time.perf_counter() - t0) * 1e3)
    print(f"\nrender 640x480: median {np.median(ts):.2f} ms, max {max(ts):.2f} ms")


def test_random_view_truth_and_determinism() -> None:
    spec = dataclasses.replace(load_marker(), notch=False)
    img, truth = random_view(
        11,
        range_m=12.0,
        off_nadir_deg=30.0,
        marker=spec,
        blur=False,
        lighting=False,
        clutter=False,
        occlusion_prob=0.0,
        noise=False,
    )
    img2, truth2 = random_view(
        11,
        range_m=12.0,
        off_nadir_deg=30.0,
        marker=spec,
        blur=False,
        lighting=False,
        clutter=False,
        occlusion_prob=0.0,
        noise=False,
    )
    assert np.array_equal(img, img2) and truth == truth2
    assert truth.marker_present and truth.marker_visible and truth.visible_fraction == pytest.approx(1.0)
    assert truth.range_m == pytest.approx(12.0) and truth.off_nadir_deg == pytest.approx(30.0, abs=1e-6)
    e = truth.outer_ellipse
    assert e is not None and e.semi_major_px >= e.semi_minor_px > 0
    expect_a = INTR.fx_px * spec.outer_diameter_m / 2.0 / 12.0
    assert 0.8 * expect_a < e.semi_major_px < 1.25 * expect_a
    # rendered dark rings centred on the projected outer ellipse (perspective shift is sub-pixel here)
    got = _dark_centroid(img, e.centre_px, 0.98 * e.semi_minor_px)
    assert math.hypot(got[0] - e.centre_px[0], got[1] - e.centre_px[1]) < 2.0
    # a batch of fully random views: truths are self-consistent
    n_vis = 0
    for s in range(12):
        im, t = random_view(s)
        assert im.shape == (480, 640, 3) and im.dtype == np.uint8
        assert 5.0 <= t.range_m <= 35.0 and 0.0 <= t.visible_fraction <= 1.0
        n_vis += t.marker_visible
    assert n_vis >= 6


def test_random_decoy_view_has_no_marker() -> None:
    for s in range(4):
        img, t = random_decoy_view(s)
        assert not t.marker_present and not t.marker_visible and t.outer_ellipse is None
        assert len(t.decoys) >= 1
    a, _ = random_decoy_view(3)
    b, _ = random_decoy_view(3)
    assert np.array_equal(a, b)


# -- stream -----------------------------------------------------------------------------------------


def test_frame_strip_survives_jpeg() -> None:
    import cv2

    from sitl.camera.stream import decode_frame_strip, encode_frame_strip

    img, _ = random_view(2)
    for fid, ts in ((0, 0.0), (123_456, 3723.456789), ((1 << 24) + 5, 1e6)):
        coded = encode_frame_strip(img, fid, ts)
        assert np.array_equal(coded[8:], img[8:])
        for q in (95, 50):
            ok, buf = cv2.imencode(".jpg", coded, [cv2.IMWRITE_JPEG_QUALITY, q])
            info = decode_frame_strip(cv2.imdecode(buf, cv2.IMREAD_COLOR))
            assert info is not None and info.frame_id == fid % (1 << 24)
            assert info.exposure_mid_s == pytest.approx(ts, abs=1e-6)
    assert decode_frame_strip(img) is None


def test_mjpeg_stream_videocapture_and_fallback_reader() -> None:
    import threading

    import cv2

    from sitl.camera.stream import MjpegReader, MjpegServer, decode_frame_strip, video_stream_information

    img, _ = random_view(4)
    stop = threading.Event()
    with MjpegServer() as srv:
        assert srv.url.startswith("http://127.0.0.1:") and srv.url.endswith("/stream.mjpg")

        def publisher() -> None:
            i = 0
            while not stop.is_set():
                srv.publish_image(img, i, 10.0 + i / 30.0)
                i += 1
                stop.wait(1.0 / 30.0)

        th = threading.Thread(target=publisher, daemon=True)
        th.start()
        try:
            cap = cv2.VideoCapture(srv.url, cv2.CAP_FFMPEG)
            assert cap.isOpened(), "FFmpeg could not open the MJPEG stream; use MjpegReader"
            ids: list[int] = []
            for _ in range(20):  # the first read() after open can fail: retry, like a client would
                if len(ids) == 4:
                    break
                ok, frame = cap.read()
                if not ok:
                    continue
                assert frame.shape == (480, 640, 3)
                info = decode_frame_strip(frame)
                assert info is not None
                assert info.exposure_mid_s == pytest.approx(10.0 + info.frame_id / 30.0, abs=2e-6)
                ids.append(info.frame_id)
            cap.release()
            assert len(ids) == 4
            assert ids == sorted(ids) and len(set(ids)) == len(ids)
            with MjpegReader(srv.url) as rd:
                part = rd.read()
                assert part.exposure_mid_s == pytest.approx(10.0 + part.frame_id / 30.0, abs=2e-6)
                info = decode_frame_strip(part.image_bgr)
                assert info is not None and info.frame_id == part.frame_id
        finally:
            stop.set()
            th.join(timeout=2.0)
    fields = video_stream_information(srv.url, INTR)
    assert fields["resolution_h"] == 640 and fields["resolution_v"] == 480 and fields["hfov"] == 60
    from sitl.camera.stream import video_stream_information_message

    assert video_stream_information_message(fields).get_type() == "VIDEO_STREAM_INFORMATION"


def test_ground_level_roof_renders_a_flat_platform() -> None:
    """Simulation B's roof is at ground level: a flat platform bed with the marker, no box."""
    ps = _platform(roof_h=0.0)
    scene = _clean_scene(platform=ps)
    cam = (ps.position_ned_m[0], ps.position_ned_m[1], -8.0)
    pose = _nadir_pose(cam)
    f = render(1.0, pose, INTR, scene, rng_seed=0)
    expect = project(INTR, pose, np.asarray([ps.position_ned_m]))[0]
    r_board_px = INTR.fx_px * scene.marker.board_size_m / 2.0 / 8.0
    got = _dark_centroid(f.image_bgr, tuple(expect), 0.92 * r_board_px)
    assert math.hypot(got[0] - expect[0], got[1] - expect[1]) < 1.0, (got, expect)


def test_motion_blur_by_layer_the_chased_roof_stays_sharp() -> None:
    """Flying with the vehicle at 5 m/s, 6 m above its roof: the ground streaks (~5 px over the 8 ms
    exposure), the roof and its marker hardly move in the image and stay sharp; the ground is blurred
    alike whether the vehicle is chased or parked (it depends on the camera's motion only)."""
    import cv2

    def sharpness(img: np.ndarray, box: tuple[int, int, int, int]) -> float:
        x0, y0, x1, y1 = box
        g = cv2.cvtColor(img[y0:y1, x0:x1], cv2.COLOR_BGR2GRAY)
        return float(cv2.Laplacian(g, cv2.CV_64F).var())

    v = (5.0, 0.0, 0.0)
    frames = {}
    for name, pv, scale in (("chased", v, 2), ("parked", (0.0, 0.0, 0.0), 2), ("chased_full", v, 1)):
        ps = PlatformState(0.0, (7.0, 50.0, -2.0), pv, (0.0, 0.0, 0.0), 0.0)
        cam = (7.0, 50.0, -8.0)
        pose = CameraPose.from_matrix(cam, look_at_rotation(cam, (7.0, 50.0, 0.0)), velocity_ned_m_s=v)
        scene = _clean_scene(platform=ps, motion_blur=True, ground_scale=scale)
        frames[name] = render(0.0, pose, INTR, scene, rng_seed=0).image_bgr
    marker = (250, 170, 390, 310)          # inside the 1.2 m rings' image (111 px across)
    ground = (0, 100, 150, 380)            # beside the vehicle (its box spans u 200-440)
    for chased in ("chased", "chased_full"):
        assert sharpness(frames[chased], marker) > 3.0 * sharpness(frames["parked"], marker)
    ratio = sharpness(frames["chased"], ground) / sharpness(frames["parked"], ground)
    assert 0.8 < ratio < 1.25


def test_coarse_ground_is_the_same_scene_smoother() -> None:
    ps = _platform()
    pose = _nadir_pose((ps.position_ned_m[0] + 3.0, ps.position_ned_m[1] - 2.0, -14.0))
    fine = render(0.0, pose, INTR, _clean_scene(platform=ps), rng_seed=0).image_bgr.astype(float)
    coarse = render(0.0, pose, INTR, _clean_scene(platform=ps, ground_scale=2), rng_seed=0).image_bgr
    coarse = coarse.astype(float)
    assert abs(fine.mean() - coarse.mean()) < 2.0           # same ground, same light
    assert np.abs(np.diff(coarse, axis=1)).mean() < np.abs(np.diff(fine, axis=1)).mean()   # less detail


class _FakeSim:
    """What ``CameraRig.poll`` reads from a ``Simulation``: a hovering vehicle over the platform."""

    def __init__(self) -> None:
        from sitl.gimbal import GimbalCommand, GimbalDevice
        self.t_s = 0.0
        self.platform_state = _platform()
        self.gimbal = GimbalDevice()
        self.gimbal.command(GimbalCommand(pitch_rad=-math.pi / 2, yaw_rad=0.0))
        p = self.platform_state.position_ned_m
        self.state = dataclasses.make_dataclass("S", ["position_ned_m", "attitude_q", "velocity_ned_m_s"])(
            (p[0], p[1], -12.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self.gimbal_state = None

    def step(self) -> None:
        self.t_s = round(self.t_s + 0.005, 6)
        self.gimbal_state = self.gimbal.step(self.t_s, 0.005, self.state.attitude_q, (0.0, 0.0, 0.0))


def test_rig_delivers_on_a_30fps_grid_after_its_latency_threaded_or_not() -> None:
    """Frames are exposed every 1/fps of sim time and delivered ``delivery_latency_s`` later; the worker
    thread or process changes nothing but the wall-clock (same frames, same times)."""
    from sitl.camera.rig import CameraRig
    out: dict[str, list] = {}
    for mode in ("inline", "thread", "process"):
        got: list = []
        sim = _FakeSim()

        def sink(f, got=got, sim=sim) -> None:  # noqa: ANN001
            got.append((sim.t_s, f.exposure_mid_s, f.image_bgr.copy()))
        rig = CameraRig(sink, seed=3, threaded=mode != "inline",
                        worker="process" if mode == "process" else "thread")
        for _ in range(400):                     # 2 s
            sim.step()
            rig.poll(sim)
        rig.close()
        out[mode] = got
    a, b, c = out["inline"], out["thread"], out["process"]
    assert len(a) == len(b) == len(c) >= 58
    assert all(x[0] == y[0] and x[1] == y[1] and np.array_equal(x[2], y[2]) for x, y in zip(a, c))
    exp = np.array([x[1] for x in a])
    assert np.diff(exp).mean() == pytest.approx(1.0 / 30.0, abs=1e-3)   # 30 fps, no drift
    assert all(d - e >= 1.0 / 30.0 - 1e-9 for d, e, _ in a)              # delivered a frame late
    assert all(x[0] == y[0] and x[1] == y[1] and np.array_equal(x[2], y[2]) for x, y in zip(a, b))


def test_ground_texture_file_cache_returns_the_same_bytes(tmp_path) -> None:  # noqa: ANN001
    """The ground texture's file store (each render process would otherwise build it): a stored
    pyramid is byte for byte the one built from scratch; a corrupt or tampered file is rebuilt."""
    import os

    from sitl.camera.render.texture_store import DiskTextureStore
    from sitl.camera.render.textures import GroundTextures, build_ground_pyramid, ground_texture_key

    store = DiskTextureStore(str(tmp_path))

    def build(seed: int) -> tuple[np.ndarray, ...]:
        return GroundTextures(store).pyramid(seed)        # a fresh process: nothing memoised

    fresh = build_ground_pyramid(0)
    first = build(0)                                     # builds and writes the file
    files = sorted(os.listdir(tmp_path))
    assert len(files) == 2 and files[0].endswith(".npz") and files[1].endswith(".sha256")
    again = build(0)                                     # from the file
    for got in (first, again):
        assert len(got) == len(fresh)
        assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(got, fresh))
    npz = tmp_path / files[0]
    data = dict(np.load(npz))
    data["l1"] = data["l1"].copy()
    data["l1"][0, 0, 0] ^= 1                              # tampered: the checksum no longer matches
    with open(npz, "wb") as fh:
        np.savez(fh, **data)
    key = ground_texture_key(0)
    assert key is not None and store.get(key) is None
    assert all(np.array_equal(a, b) for a, b in zip(build(0), fresh))       # rebuilt and rewritten
    assert store.get(key) is not None
    npz.write_bytes(b"garbage")
    assert all(np.array_equal(a, b) for a, b in zip(build(0), fresh))


def test_texture_store_is_chosen_from_the_environment_once(tmp_path) -> None:  # noqa: ANN001
    """``SITL_TEXTURE_CACHE`` names the store's directory or turns it off; otherwise the XDG cache."""
    from sitl.camera.render.texture_store import (
        DiskTextureStore,
        NullTextureStore,
        store_for_environment,
        texture_cache_dir,
    )

    for off in ("off", "0", "", " No ", "false"):
        assert texture_cache_dir({"SITL_TEXTURE_CACHE": off}) is None
        assert isinstance(store_for_environment({"SITL_TEXTURE_CACHE": off}), NullTextureStore)
    assert texture_cache_dir({"SITL_TEXTURE_CACHE": str(tmp_path)}) == str(tmp_path)
    assert texture_cache_dir({"XDG_CACHE_HOME": "/x"}) == "/x/moving-platform-landing"
    disk = store_for_environment({"XDG_CACHE_HOME": str(tmp_path)})
    assert isinstance(disk, DiskTextureStore) and disk.directory == str(tmp_path / "moving-platform-landing")


def test_ground_textures_use_the_injected_store(monkeypatch) -> None:  # noqa: ANN001
    """A ``GroundTextures`` reads and writes only its store; a valid stored pyramid is used as is and
    one of the wrong shape is rebuilt. The key changes with the seed and with the generating code."""
    from sitl.camera.render import textures as tx
    from sitl.camera.render.texture_store import MemoryTextureStore
    from sitl.camera.render.textures import GroundTextures, build_ground_pyramid, ground_texture_key

    store = MemoryTextureStore()
    key = ground_texture_key(1)
    assert key is not None and key != ground_texture_key(2)
    source = tx.inspect.getsource
    monkeypatch.setattr(tx.inspect, "getsource", lambda f: source(f) + "# edited\n")
    assert ground_texture_key(1) not in (None, key)
    monkeypatch.undo()
    assert ground_texture_key(1) == key
    built = GroundTextures(store).pyramid(1)
    assert store.get(key) is built
    assert GroundTextures(store).pyramid(1) is built      # from the store, not rebuilt
    store.put(key, (np.zeros((8, 8, 3), np.uint8),))      # not a ground pyramid: rebuilt
    again = GroundTextures(store).pyramid(1)
    assert again is not built and all(np.array_equal(a, b) for a, b in zip(again, build_ground_pyramid(1)))
    tiled = GroundTextures(store).tiled(1)
    assert all(t.shape[0] >= 1024 and t.shape[0] % lv.shape[0] == 0 for t, lv in zip(tiled, again))


def test_render_process_rig_survives_close_mid_flight_and_stops_its_child() -> None:
    """The process rig's child stops when the rig closes, frames still in flight or not."""
    from sitl.camera.rig import CameraRig
    got: list = []
    sim = _FakeSim()
    rig = CameraRig(got.append, seed=1, worker="process")
    proc = rig._proc._proc if rig._proc is not None else None
    assert proc is not None and proc.is_alive()          # started (and warming up) at construction
    for _ in range(30):
        sim.step()
        rig.poll(sim)
    assert rig._pending                                  # a frame is still being rendered
    rig.close()
    proc.join(timeout=5.0)
    assert not proc.is_alive()
    assert got and all(f.image_bgr.shape == (480, 640, 3) for f in got)
    rig.close()                                          # idempotent


def test_sitl_camera_stream_serves_the_rig_and_advertises_it_over_mavlink() -> None:
    """``sitl run --camera-port``'s camera: the rig renders the sim's true poses into the MJPEG server
    and a camera component (compid 100) sends HEARTBEAT + VIDEO_STREAM_INFORMATION with the URL."""
    from pymavlink.dialects.v20 import common

    from sitl.camera.stream import CAMERA_COMPID, MjpegReader, SitlCameraStream
    from sitl.mavlink.transport import MemoryTransport
    from sitl.node import SitlNode
    from sitl.scenario import load_scenario
    from sitl.simulation import Simulation

    sim = Simulation(load_scenario("sim_a_straight"), seed=1)
    a, b = MemoryTransport.pair()
    node = SitlNode(sim, api=a)
    cam = SitlCameraStream(node, port=0, seed=1)
    try:
        assert node.camera is cam.rig and cam.sitl_url.startswith("sitl://127.0.0.1:")
        for _ in range(300):          # 0.3 s of sim time: ~9 frames rendered, delivered a frame late
            node.step()
        with MjpegReader(cam.url, timeout_s=5.0) as rd:
            for _ in range(3):
                node.step()
            for _ in range(200):
                node.step()
                if cam.rig.frame_id > 12:
                    break
            part = rd.read()
        assert part.image_bgr.shape == (480, 640, 3)
        assert 0.0 < part.exposure_mid_s <= sim.t_s
        parser = common.MAVLink(None)
        parser.robust_parsing = True
        msgs = [m for d in b.recv() for m in (parser.parse_buffer(d) or [])]
        vsi = [m for m in msgs if m.get_type() == "VIDEO_STREAM_INFORMATION"]
        assert vsi and vsi[0].get_srcComponent() == CAMERA_COMPID
        assert vsi[0].uri == cam.url and vsi[0].resolution_h == 640 and vsi[0].hfov == 60
        assert any(m.get_type() == "HEARTBEAT" and m.get_srcComponent() == CAMERA_COMPID
                   and m.type == common.MAV_TYPE_CAMERA for m in msgs)
    finally:
        cam.close()
        node.close()


def test_marker_pass_is_the_full_roi_blend() -> None:
    """The marker pass warps the grey board as one channel, copies it where the outline covers a pixel
    fully and blends only the outline's partly covered pixels: pixel for pixel what warping the BGR board
    and blending the whole ROI by the outline's coverage gives (a board filling the frame at 2 m, a
    board cut by the frame's edge, an oblique far board)."""
    import cv2

    from sitl.camera.render import marker as mk
    from sitl.camera.render import projection as pj
    from sitl.camera.render import textures as tx

    def reference(img: np.ndarray, pr: pj.Projector, ps: PlatformState, spec) -> None:  # noqa: ANN001
        fwd, right = pj.platform_axes(ps.heading_rad)
        left = -right
        centre = np.asarray(ps.position_ned_m, float)
        hb = spec.board_size_m / 2.0
        quad = np.array([centre + sx * hb * fwd + sy * hb * left
                         for sx, sy in ((1, 1), (1, -1), (-1, -1), (-1, 1))])
        poly = pr.clipped_px(quad)
        if poly.shape[0] < 3:
            return
        w, h = pr.intr.width_px, pr.intr.height_px
        x0, y0 = max(0, int(math.floor(poly[:, 0].min())) - 1), max(0, int(math.floor(poly[:, 1].min())) - 1)
        x1, y1 = min(w, int(math.ceil(poly[:, 0].max())) + 2), min(h, int(math.ceil(poly[:, 1].max())) + 2)
        if x1 <= x0 or y1 <= y0:
            return
        depth = max(pj.NEAR_M, float(clip_polygon_camera(pr.to_cam(quad), pr.planes)[:, 2].min()))
        ppm = next((p for p in mk.MARKER_PPM_LEVELS if p >= pr.intr.fx_px / depth), mk.MARKER_PPM_LEVELS[-1])
        tex = tx.marker_texture(spec, ppm)
        n = tex.shape[0]
        c0 = (n - 1) / 2.0
        s = spec.board_size_m / n
        a_tex = np.stack([fwd * s, -left * s, centre - c0 * s * fwd + c0 * s * left], axis=1)
        hom = pr.plane_homography(a_tex)
        shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        warped = cv2.warpPerspective(tex, shift @ hom, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_REPLICATE)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pj.fill_polygon(mask, poly - np.array([x0, y0]), 255)
        roi = img[y0:y1, x0:x1]
        w1 = mask.astype(np.float32) * (1.0 / 255.0)
        roi[:] = cv2.blendLinear(warped, roi, w1, 1.0 - w1)

    spec = load_marker()
    ps = _platform(heading=0.6)
    c = np.asarray(ps.position_ned_m)
    cams = [(c[0] + 0.2, c[1] - 0.1, c[2] - 2.0), (c[0] + 0.9, c[1] + 0.7, c[2] - 1.5),
            (c[0] - 24.0, c[1] + 3.0, c[2] - 7.0)]
    for cam in cams:
        pose = CameraPose.from_matrix(cam, look_at_rotation(cam, tuple(c + (0.5, 0.4, 0.0))))
        pr = pj.Projector(pose, INTR)
        base = np.random.default_rng(3).integers(0, 255, (INTR.height_px, INTR.width_px, 3)).astype(np.uint8)
        got, want = base.copy(), base.copy()
        mk.render_marker(got, pr, ps, spec)
        reference(want, pr, ps, spec)
        assert not np.array_equal(got, base), cam           # the board is in view
        assert np.array_equal(got, want), (cam, int(np.abs(got.astype(int) - want).max()))
