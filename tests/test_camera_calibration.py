"""Calibration files (OpenCV FileStorage and ROS camera_info YAML), ``[camera] calibration_file``,
``companion camera check``, ``sitl camera-calibration`` and ``companion camera calibrate``."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.appconfig import load_app_config
from companion.camera.calibration import (
    CalibrationError,
    calibration_text,
    load_calibration,
    parse_calibration,
    write_calibration,
)
from companion.common.clock import WallClock
from companion.common.configio import ConfigError
from companion.common.lens import CameraIntrinsics

ROOT = Path(__file__).resolve().parents[1]
WIDE = CameraIntrinsics(640, 480, 548.2, 547.6, 327.4, 234.9, (-0.25, 0.08, 0.0, 0.0, 0.0))

# what OpenCV 4's FileStorage / its calibration sample write (header, !!opencv-matrix, extra keys)
OPENCV_YAML = """%YAML:1.0
---
calibration_time: "Sat 12 Dec 2026 10:00:00 CET"
nr_of_frames: 18
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 5.4820000000000000e+02, 0., 3.2740000000000000e+02, 0.,
       5.4760000000000002e+02, 2.3490000000000001e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -2.5000000000000000e-01, 8.0000000000000002e-02, 0., 0., 0. ]
avg_reprojection_error: 1.8e-01
"""

# camera_calibration_parsers' camera_info YAML (ROS 1 and 2)
ROS_YAML = """image_width: 640
image_height: 480
camera_name: gimbal_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [548.2, 0, 327.4, 0, 547.6, 234.9, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.25, 0.08, 0, 0, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [548.2, 0, 327.4, 0, 0, 547.6, 234.9, 0, 0, 0, 1, 0]
"""


@pytest.mark.parametrize("text", [OPENCV_YAML, ROS_YAML], ids=["opencv", "ros"])
def test_both_formats_give_the_camera_model(tmp_path: Path, text: str) -> None:
    p = tmp_path / "cam.yaml"
    p.write_text(text)
    assert load_calibration(p) == WIDE


def test_rational_and_four_coefficient_models() -> None:
    ros8 = ROS_YAML.replace("plumb_bob", "rational_polynomial").replace(
        "cols: 5\n  data: [-0.25, 0.08, 0, 0, 0]", "cols: 8\n  data: [-0.25, 0.08, 0, 0, 0.01, 0.02, 0, 0]")
    assert parse_calibration(ros8).distortion == (-0.25, 0.08, 0.0, 0.0, 0.01, 0.02, 0.0, 0.0)
    four = OPENCV_YAML.replace("rows: 5\n   cols: 1", "rows: 1\n   cols: 4").replace(
        "8.0000000000000002e-02, 0., 0., 0. ]", "8.0000000000000002e-02, 0., 0. ]")
    assert parse_calibration(four).distortion == (-0.25, 0.08, 0.0, 0.0)
    # OpenCV's 14-slot vector with its thin-prism / tilt slots unused
    fourteen = ROS_YAML.replace("distortion_model: plumb_bob\n", "").replace(
        "cols: 5\n  data: [-0.25, 0.08, 0, 0, 0]",
        "cols: 14\n  data: [-0.25, 0.08, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]")
    assert parse_calibration(fourteen).distortion == (-0.25, 0.08, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("fmt", ["opencv", "ros"])
@pytest.mark.parametrize("intr", [WIDE, CameraIntrinsics.from_hfov(1280, 720),
                                  CameraIntrinsics(640, 480, 548.2, 547.6, 327.4, 234.9,
                                                   (-0.3, 0.1, 0.001, -0.0008, -0.01, 0.05, 0.01, 0.0))],
                         ids=["wide", "pinhole", "rational"])
def test_written_files_read_back_exactly(tmp_path: Path, fmt: str, intr: CameraIntrinsics) -> None:
    p = write_calibration(tmp_path / "c.yaml", intr, fmt)
    back = load_calibration(p)
    assert (back.width_px, back.height_px, back.fx_px, back.fy_px, back.cx_px, back.cy_px) == \
        (intr.width_px, intr.height_px, intr.fx_px, intr.fy_px, intr.cx_px, intr.cy_px)
    assert np.array_equal(np.asarray(back.distortion)[:len(intr.distortion)], np.asarray(intr.distortion))
    if fmt == "opencv":
        assert p.read_text().startswith("%YAML:1.0\n")


def _bad(base: str, old: str, new: str) -> str:
    assert old in base, old
    return base.replace(old, new)


BAD = [
    # (text, key, expected)
    (_bad(OPENCV_YAML, "rows: 3\n   cols: 3", "rows: 2\n   cols: 3").replace(
        "0., 0., 1. ]", "0. ]").replace("2.3490000000000001e+02, 0.,", "2.3490000000000001e+02,"),
     "camera_matrix", "3x3"),
    (_bad(ROS_YAML, "rows: 3\n  cols: 3\n  data: [548.2", "rows: 3\n  cols: 2\n  data: [548.2"),
     "camera_matrix.data", "6 numbers"),
    (_bad(ROS_YAML, "data: [548.2, 0, 327.4", "data: [.nan, 0, 327.4"), "camera_matrix", "finite"),
    (_bad(ROS_YAML, "data: [-0.25, 0.08, 0, 0, 0]", "data: [-0.25, .inf, 0, 0, 0]"),
     "distortion_coefficients", "finite"),
    (_bad(ROS_YAML, "data: [548.2, 0, 327.4", "data: [548.2, 3, 327.4"), "camera_matrix", "no skew"),
    (_bad(ROS_YAML, "data: [548.2, 0, 327.4", "data: [-548.2, 0, 327.4"), "camera_matrix", "fx and fy > 0"),
    (_bad(ROS_YAML, "data: [548.2, 0, 327.4", "data: [548.2, 0, 827.4"), "camera_matrix", "inside"),
    (_bad(ROS_YAML, "0, 0, 1]\ndistortion_model", "0, 0, 2]\ndistortion_model"), "camera_matrix",
     "[0, 0, 1]"),
    (_bad(ROS_YAML, "image_width: 640", "image_width: 640.5"), "image_width", "an integer"),
    (_bad(ROS_YAML, "image_height: 480\n", ""), "image_height", "required"),
    (_bad(ROS_YAML, "distortion_model: plumb_bob", "distortion_model: equidistant"), "distortion_model",
     "plumb_bob | rational_polynomial"),
    (_bad(ROS_YAML, "distortion_model: plumb_bob", "distortion_model: rational_polynomial"),
     "distortion_coefficients", "8 coefficients for rational_polynomial"),
    (_bad(ROS_YAML, "cols: 5\n  data: [-0.25, 0.08, 0, 0, 0]", "cols: 3\n  data: [-0.25, 0.08, 0]"),
     "distortion_coefficients", "N = 4, 5 or 8"),
    (_bad(ROS_YAML, "cols: 5\n  data: [-0.25, 0.08, 0, 0, 0]", "cols: 5\n  data: [-0.9, 0, 0, 0, 0]"),
     "distortion_coefficients", "invertible"),
    (_bad(ROS_YAML, "rows: 1\n  cols: 5", "rows: 1\n  cols: x"), "distortion_coefficients.rows",
     "positive integers"),
    (_bad(ROS_YAML, "camera_matrix:\n  rows", "camera_matrix: 5\nx:\n  rows"), "camera_matrix", "3x3"),
    (ROS_YAML + "image_width: 320\n", "image_width", "each key once"),
    (_bad(OPENCV_YAML, "dt: d\n   data: [ 5.48", "dt: q\n   data: [ 5.48"), "camera_matrix", "3x3"),
    (_bad(ROS_YAML, "data: [548.2, 0, 327.4", "data: [548.2, 0, 327.4,"), "(syntax)", "cv2.FileStorage"),
    ("just some text\n", "(syntax)", "cv2.FileStorage"),
    ("- 1\n- 2\n", "(syntax)", "a YAML map"),
    ("", "(syntax)", "a YAML map"),
]


@pytest.mark.parametrize("text, key, expected", BAD)
def test_malformed_files_are_refused_naming_file_and_key(tmp_path: Path, text: str, key: str,
                                                         expected: str) -> None:
    p = tmp_path / "broken.yaml"
    p.write_text(text)
    with pytest.raises(CalibrationError) as ei:
        load_calibration(p)
    e = ei.value
    assert e.file == str(p) and e.key == key and expected in e.expected, (e.key, str(e))
    assert str(p) in str(e) and key in str(e)


def test_missing_binary_oversized_and_directory_files(tmp_path: Path) -> None:
    cases = {tmp_path / "none.yaml": "no such file", tmp_path: "a directory"}
    (tmp_path / "bin.yaml").write_bytes(b"\x00\x01\xff\xfe" * 64)
    cases[tmp_path / "bin.yaml"] = "undecodable"
    (tmp_path / "nul.yaml").write_bytes(b"image_width: 640\x00\n")
    cases[tmp_path / "nul.yaml"] = "NUL"
    (tmp_path / "big.yaml").write_text("a: 1\n" * 300_000)
    cases[tmp_path / "big.yaml"] = "more than"
    for path, got in cases.items():
        with pytest.raises(CalibrationError) as ei:
            load_calibration(path)
        assert ei.value.file == str(path) and got in str(ei.value.got), str(ei.value)


def test_garbage_never_escapes_as_anything_but_a_calibration_error() -> None:
    g = np.random.default_rng(7)
    alphabet = list("{}[]:,-!%#&*|>'\"\n\t  abcdefxyz0123456789.e+") + ["!!opencv-matrix", "rows", "data"]
    base = ROS_YAML
    for _ in range(300):
        if g.random() < 0.5:      # random YAML-ish tokens
            text = "".join(g.choice(alphabet) for _ in range(int(g.integers(1, 200))))
        else:                     # the good file with a slice cut out or bytes swapped in
            i, j = sorted(g.integers(0, len(base), 2))
            text = base[:i] + "".join(g.choice(alphabet) for _ in range(int(g.integers(0, 5)))) + base[j:]
        try:
            parse_calibration(text, "fuzz.yaml")
        except CalibrationError as e:
            assert e.file == "fuzz.yaml"


# -- [camera] calibration_file --------------------------------------------------------------------


def _config(tmp_path: Path, camera: str) -> Path:
    p = tmp_path / "c.toml"
    p.write_text("[camera]\n" + camera)
    return p


def test_config_key_relative_to_the_config_file_replaces_hfov(tmp_path: Path) -> None:
    (tmp_path / "cal").mkdir()
    write_calibration(tmp_path / "cal" / "wide.yaml", WIDE)
    cfg = load_app_config(_config(tmp_path,
                                  'source = "0"\nhfov_deg = 90.0\ncalibration_file = "cal/wide.yaml"\n'))
    assert cfg.camera.calibration_file == tmp_path / "cal" / "wide.yaml"
    assert cfg.camera.intrinsics == WIDE and cfg.camera.calibration == WIDE
    said = cfg.camera.describe_intrinsics()
    assert said.startswith(f"calibration {tmp_path / 'cal' / 'wide.yaml'}") and "k1 -0.25" in said
    # without it: the pinhole of hfov_deg, as before
    plain = load_app_config(_config(tmp_path, 'source = "0"\nhfov_deg = 90.0\n'))
    assert plain.camera.calibration is None
    assert plain.camera.intrinsics == CameraIntrinsics.from_hfov(640, 480, math.radians(90.0))


@pytest.mark.parametrize("setup, got", [
    (None, "no such file"),
    ("broken", "camera_matrix"),
    ("size", "image_width 1280"),
])
def test_config_refuses_a_missing_broken_or_mismatched_calibration(tmp_path: Path, setup: str | None,
                                                                   got: str) -> None:
    cal = tmp_path / "cam.yaml"
    if setup == "broken":
        cal.write_text(ROS_YAML.replace("rows: 3\n  cols: 3\n  data: [548.2",
                                        "rows: 2\n  cols: 3\n  data: [548.2")
                       .replace(", 0, 0, 1]\ndistortion_model", "]\ndistortion_model"))
    elif setup == "size":
        write_calibration(cal, CameraIntrinsics.from_hfov(1280, 720))
    cfg = _config(tmp_path, 'source = "0"\ncalibration_file = "cam.yaml"\n')
    with pytest.raises(ConfigError) as ei:
        load_app_config(cfg)
    e = ei.value
    assert e.file == str(cfg) and e.key == "camera.calibration_file"
    assert str(cal) in str(e) and got in str(e), str(e)


# documented in docs/vision.md: run as the strings they are, through bash (tests/test_docs_commands.py)
WRITE = "sitl camera-calibration sim_a_wide_lens --out wide.yaml"
CHECK = "companion camera check wide.yaml"
CONFIG_CHECK = "companion config check camera.toml"
CALIBRATE = "companion camera calibrate views/*.png --board 9x6 --square-m 0.025 --out cam.yaml"


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT),
            "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}


def _sh(cmd: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, capture_output=True, text=True, timeout=300,
                          env=_env())


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", args[0], *args[1:]], cwd=cwd, capture_output=True, text=True,
                          timeout=120, env=_env())


def test_config_check_reports_the_camera_model(tmp_path: Path) -> None:
    write_calibration(tmp_path / "wide.yaml", WIDE)
    (tmp_path / "camera.toml").write_text('[camera]\nsource = "0"\ncalibration_file = "wide.yaml"\n')
    out = _sh(CONFIG_CHECK, tmp_path)
    assert out.returncode == 0, out.stderr
    assert f"camera model: calibration {tmp_path / 'wide.yaml'}" in out.stdout and "k1 -0.25" in out.stdout
    (tmp_path / "wide.yaml").write_text(ROS_YAML.replace("image_width: 640", "image_width: 0"))
    out = _sh(CONFIG_CHECK, tmp_path)
    assert out.returncode == 2 and "camera.calibration_file" in out.stderr and "wide.yaml" in out.stderr
    assert "image_width" in out.stderr


def test_sitl_writes_the_scenario_camera_and_companion_checks_it(tmp_path: Path) -> None:
    """The documented pair: `sitl camera-calibration sim_a_wide_lens --out wide.yaml` and
    `companion camera check wide.yaml`."""
    out = _sh(WRITE, tmp_path)
    assert out.returncode == 0, out.stderr
    assert load_calibration(tmp_path / "wide.yaml") == WIDE
    out = _run("sitl", "camera-calibration", "sim_a_wide_lens", "--out", "wide_ros.yaml", "--format", "ros",
               cwd=tmp_path)
    assert out.returncode == 0 and "distortion_model: plumb_bob" in (tmp_path / "wide_ros.yaml").read_text()
    assert load_calibration(tmp_path / "wide_ros.yaml") == WIDE
    out = _sh(CHECK, tmp_path)
    assert out.returncode == 0 and "wide.yaml: ok" in out.stdout and "fx 548.20" in out.stdout, out.stderr
    (tmp_path / "wide.yaml").write_text(calibration_text(WIDE).replace("rows: 3", "rows: 4", 1))
    out = _sh(CHECK, tmp_path)
    assert out.returncode == 2 and "wide.yaml: key 'camera_matrix'" in out.stderr, out.stderr


def test_sitl_fly_refuses_a_calibration_of_another_image_size(tmp_path: Path) -> None:
    write_calibration(tmp_path / "hd.yaml", CameraIntrinsics.from_hfov(1280, 720))
    out = _run("sitl", "fly", "sim_a_wide_lens", "--camera-calibration", "hd.yaml", cwd=tmp_path)
    assert out.returncode == 2 and "hd.yaml" in out.stderr and "640x480" in out.stderr, out.stderr


# -- companion camera calibrate -------------------------------------------------------------------


def _chessboard_views(cam, n: int, seed: int = 3) -> list[np.ndarray]:  # noqa: ANN001
    """Views of a 10 x 7 squares board (9 x 6 inner corners, 4 cm squares) rendered through the SITL's
    lens remap: the ideal view drawn on the remap canvas by homography, then distorted like a frame. The
    board is tilted up to ~30 deg and placed all over the image, corners included (every inner corner
    inside the raw frame), as a calibration session should."""
    import cv2

    from sitl.camera.render.lens import lens_remap

    remap = lens_remap(cam)
    canvas, lens = remap.canvas, cam.lens
    sq_px = 40
    board = np.full((9 * sq_px, 12 * sq_px), 255, np.uint8)                   # a one-square white margin
    for r in range(7):
        for c in range(10):
            if (r + c) % 2 == 0:
                y0, x0 = sq_px * (1 + r), sq_px * (1 + c)
                board[y0:y0 + sq_px, x0:x0 + sq_px] = 0
    s = 0.04 / sq_px                                                          # m per board pixel
    ox, oy = board.shape[1] / 2.0, board.shape[0] / 2.0
    inner = np.array([[sq_px * (1 + i) - ox, sq_px * (1 + j) - oy]
                      for j in range(1, 7) for i in range(1, 10)]) * s
    g = np.random.default_rng(seed)
    views = []
    while len(views) < n:
        rvec = np.array([g.uniform(-0.5, 0.5), g.uniform(-0.5, 0.5), g.uniform(-0.4, 0.4)])
        r, _ = cv2.Rodrigues(rvec)
        dist = g.uniform(0.5, 0.9)
        t = np.array([g.uniform(-0.45, 0.45), g.uniform(-0.33, 0.33), 1.0]) * dist
        pts = [lens.project_cam(r[:, 0] * x + r[:, 1] * y + t) for x, y in inner]
        if any(p is None or not (8 <= p[0] <= cam.width_px - 9 and 8 <= p[1] <= cam.height_px - 9)
               for p in pts):
            continue
        h = canvas.K @ np.column_stack((r[:, 0] * s, r[:, 1] * s, t - r[:, 0] * s * ox - r[:, 1] * s * oy))
        ideal = cv2.warpPerspective(board, h, (canvas.width_px, canvas.height_px), flags=cv2.INTER_AREA,
                                    borderValue=128)
        raw = remap.apply(cv2.cvtColor(ideal, cv2.COLOR_GRAY2BGR), (cam.width_px, cam.height_px))
        views.append(np.clip(raw.astype(float) + g.normal(0.0, 2.0, raw.shape), 0, 255).astype(np.uint8))
    return views


def test_calibrate_recovers_a_known_lens_from_synthetic_chessboard_views(tmp_path: Path) -> None:
    import cv2

    from sitl.camera.model import CameraIntrinsics as SitlCamera

    cam = SitlCamera.calibrated(640, 480, WIDE.fx_px, WIDE.fy_px, WIDE.cx_px, WIDE.cy_px, WIDE.distortion)
    views = (tmp_path / "views")
    views.mkdir()
    for i, img in enumerate(_chessboard_views(cam, 20)):
        cv2.imwrite(str(views / f"view{i:02d}.png"), img)
    cv2.imwrite(str(views / "notaboard.png"), np.full((480, 640, 3), 90, np.uint8))
    out = _sh(CALIBRATE, tmp_path)
    assert out.returncode == 0, out.stderr
    assert "notaboard.png: not used (no 9x6 chessboard found)" in out.stderr
    got = load_calibration(tmp_path / "cam.yaml")
    # measured: k1 -0.2502, fx 547.8 (0.08 %), rms reprojection 0.11 px, model within 0.38 px of the truth
    assert abs(got.distortion[0] - WIDE.distortion[0]) < 0.01, got     # k1
    assert abs(got.fx_px - WIDE.fx_px) < 0.01 * WIDE.fx_px and abs(got.fy_px - WIDE.fy_px) < 0.01 * WIDE.fy_px
    assert abs(got.cx_px - WIDE.cx_px) < 3.0 and abs(got.cy_px - WIDE.cy_px) < 3.0
    # what matters: the calibrated model undistorts the image as the true lens does (< 1 px everywhere)
    uu, vv = np.meshgrid(np.linspace(0, 639, 17), np.linspace(0, 479, 13))
    raw = np.column_stack((uu.ravel(), vv.ravel()))
    assert np.abs(got.undistort_px(raw) - WIDE.undistort_px(raw)).max() < 1.0


def test_calibrate_with_too_few_views_fails_cleanly(tmp_path: Path) -> None:
    import cv2

    cv2.imwrite(str(tmp_path / "grey.png"), np.full((480, 640, 3), 90, np.uint8))
    (tmp_path / "junk.png").write_bytes(b"not an image")
    out = _run("companion", "camera", "calibrate", "grey.png", "junk.png", "--out", "c.yaml", cwd=tmp_path)
    assert out.returncode == 1 and "0 usable chessboard views" in out.stderr and "junk.png" in out.stderr
    assert not (tmp_path / "c.yaml").exists()
    out = _run("companion", "camera", "calibrate", "grey.png", "--board", "7x7", "--out", "c.yaml",
               cwd=tmp_path)
    assert out.returncode == 2 and "not square" in out.stderr


def test_the_service_flies_its_vision_on_the_calibrated_model(tmp_path: Path) -> None:
    """``companion run``'s guidance factory gives the vision pipeline the calibration (not hfov's pinhole)."""
    import cv2

    from companion.link.mavlink_link import MavlinkLink
    from companion.service.runner import guidance_factory
    from sitl.mavlink.transport import MemoryTransport

    video = tmp_path / "cam.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 480))
    for _ in range(5):
        w.write(np.full((480, 640, 3), 100, np.uint8))
    w.release()
    write_calibration(tmp_path / "wide.yaml", WIDE)
    cfg = load_app_config(_config(tmp_path, f'source = "{video}"\ncalibration_file = "wide.yaml"\n'))
    logs: list[str] = []
    make = guidance_factory(cfg, logs.append, WallClock())
    assert any("calibration" in line and "k1 -0.25" in line for line in logs), logs
    a, _ = MemoryTransport.pair()
    g = make(MavlinkLink(a), 0.0)
    try:
        assert g.source.vision.config.intrinsics == WIDE        # type: ignore[attr-defined]
    finally:
        g.close()
        g.source.capture.close()                                 # type: ignore[attr-defined]
