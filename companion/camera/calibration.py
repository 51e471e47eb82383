"""Camera calibration files -> the camera model (``companion.common.lens.CameraIntrinsics``), and back.

Two formats, both YAML, both read with ``cv2.FileStorage`` (the reference reader of the first):

* **OpenCV** (what ``cv2.FileStorage`` and OpenCV's calibration sample write): ``image_width``,
  ``image_height`` (integers, px), ``camera_matrix`` and ``distortion_coefficients`` as
  ``!!opencv-matrix`` (``rows``, ``cols``, ``dt``, ``data``), usually after a ``%YAML:1.0`` header;
* **ROS** ``camera_info`` (``camera_calibration_parsers``): the same four keys, the matrices as plain maps
  ``{rows, cols, data}``, and ``distortion_model``: ``plumb_bob`` (5 coefficients) or
  ``rational_polynomial`` (8). ``rectification_matrix`` and ``projection_matrix`` (stereo rectification) are
  not used: detections are undistorted to ``camera_matrix``.

Other keys (``camera_name``, ``avg_reprojection_error``, ...) are ignored. Refused, with a
``CalibrationError`` naming the file, the key and what was expected: a missing, unreadable, oversized or
non-UTF-8 file, YAML that ``cv2.FileStorage`` cannot parse, duplicate keys, a missing key, a matrix of the
wrong shape or with non-finite values, a ``camera_matrix`` with skew or not of the form ``[[fx, 0, cx],
[0, fy, cy], [0, 0, 1]]`` (fx, fy > 0, principal point inside the image), a distortion model other than
OpenCV's (k1 k2 p1 p2 [k3 [k4 k5 k6]]: fisheye, thin-prism and tilted models are not supported) and a
distortion that cannot be inverted over the image.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from companion.common.configio import ConfigError
from companion.common.lens import CameraIntrinsics, LensError

MAX_FILE_BYTES = 1 << 20
MAX_IMAGE_PX = 65535
DISTORTION_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,)}
FORMATS = ("opencv", "ros")


class CalibrationError(ConfigError):
    """The calibration file is missing or malformed: ``file``, ``key`` (in the file) and ``expected``."""


def load_calibration(path: str | Path) -> CameraIntrinsics:
    """The camera model from an OpenCV or ROS calibration YAML file; ``CalibrationError`` on any problem."""
    p = Path(path).expanduser()
    f = str(p)
    try:
        with p.open("rb") as fh:
            data = fh.read(MAX_FILE_BYTES + 1)
    except FileNotFoundError:
        raise CalibrationError(f, "(file)", "an existing calibration file", "no such file") from None
    except IsADirectoryError:
        raise CalibrationError(f, "(file)", "a calibration file", "a directory") from None
    except OSError as e:
        raise CalibrationError(f, "(file)", "a readable calibration file", e.strerror) from None
    if len(data) > MAX_FILE_BYTES:
        raise CalibrationError(f, "(file)", f"a calibration file of at most {MAX_FILE_BYTES} bytes",
                               f"more than {MAX_FILE_BYTES} bytes")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise CalibrationError(f, "(syntax)", "a UTF-8 YAML file", f"undecodable byte at {e.start}") from None
    return parse_calibration(text, f)


def _cv_message(e: BaseException) -> str:
    # the Python binding wraps some parse errors in a SystemError whose cause is the cv2.error
    c = e.__cause__ if isinstance(e, SystemError) and e.__cause__ is not None else e
    lines = [ln for ln in str(c).strip().splitlines() if ln.strip()]
    last = lines[-1] if lines else type(c).__name__
    return last.split("error: ", 1)[-1]


def _open(text: str, file: str) -> Any:
    if not text.strip():
        raise CalibrationError(file, "(syntax)", "a YAML map of calibration keys", "an empty file")
    if "\x00" in text:
        raise CalibrationError(file, "(syntax)", "a YAML text file", "a NUL byte")
    flags = cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY | cv2.FILE_STORAGE_FORMAT_YAML
    try:
        fs = cv2.FileStorage(text, flags)
        root = fs.root()
        ok = fs.isOpened() and root.isMap()
        keys = list(root.keys()) if ok else []
    except (cv2.error, SystemError) as e:
        raise CalibrationError(file, "(syntax)", "YAML that cv2.FileStorage reads", _cv_message(e)) from None
    if not ok:
        raise CalibrationError(file, "(syntax)", "a YAML map of calibration keys", "no map at the top level")
    dups = sorted({k for k in keys if keys.count(k) > 1})
    if dups:
        raise CalibrationError(file, dups[0], "each key once", "a duplicate key")
    return fs


def _node(fs: Any, key: str, file: str, expected: str) -> Any:
    n = fs.getNode(key)
    if n.empty() or n.isNone():
        raise CalibrationError(file, key, expected + " (required)")
    return n


def _int(fs: Any, key: str, file: str) -> int:
    expected = f"an integer in [1, {MAX_IMAGE_PX}] px"
    n = _node(fs, key, file, expected)
    v = n.real() if n.isInt() else math.nan
    if not (n.isInt() and 1 <= v <= MAX_IMAGE_PX):
        raise CalibrationError(file, key, expected, n.string() if n.isString() else (v if n.isInt() else
                                                                                     _kind(n)))
    return int(v)


def _kind(n: Any) -> str:
    return ("a number" if n.isReal() else "a string" if n.isString() else "a sequence" if n.isSeq()
            else "a map" if n.isMap() else "something else")


def _matrix(fs: Any, key: str, file: str, expected: str) -> np.ndarray:
    """An ``!!opencv-matrix`` or a ROS ``{rows, cols, data}`` map as a float (rows, cols) array."""
    n = _node(fs, key, file, expected)
    if not n.isMap():
        raise CalibrationError(file, key, expected, _kind(n))
    keys = set(n.keys())
    if "dt" in keys:                     # OpenCV's own matrix: its reader checks rows x cols x dt
        try:
            m = n.mat()
        except (cv2.error, SystemError) as e:
            raise CalibrationError(file, key, expected, _cv_message(e)) from None
        if m is None:
            raise CalibrationError(file, key, expected, "an empty matrix")
        a = np.asarray(m, float)
        return a.reshape(a.shape[0], -1)
    if not {"rows", "cols", "data"} <= keys:
        raise CalibrationError(file, key, expected + " with rows, cols and data", f"keys {sorted(keys)}")
    rows, cols, data = n.getNode("rows"), n.getNode("cols"), n.getNode("data")
    if not (rows.isInt() and cols.isInt() and rows.real() >= 1 and cols.real() >= 1):
        raise CalibrationError(file, f"{key}.rows", "positive integers rows and cols",
                               f"{_kind(rows)} x {_kind(cols)}")
    r, c = int(rows.real()), int(cols.real())
    if not data.isSeq():
        raise CalibrationError(file, f"{key}.data", f"a sequence of {r * c} numbers", _kind(data))
    vals = [data.at(i) for i in range(data.size())]
    if len(vals) != r * c:
        raise CalibrationError(file, f"{key}.data", f"{r * c} numbers (rows x cols = {r} x {c})",
                               f"{len(vals)} values")
    if not all(v.isReal() or v.isInt() for v in vals):
        raise CalibrationError(file, f"{key}.data", "numbers", "a value that is not a number")
    return np.array([v.real() for v in vals], float).reshape(r, c)


def parse_calibration(text: str, file: str = "<memory>") -> CameraIntrinsics:
    """The camera model from the text of a calibration file (``file``: for the messages)."""
    fs = _open(text, file)
    width, height = _int(fs, "image_width", file), _int(fs, "image_height", file)
    k_expected = "a 3x3 matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]"
    k = _matrix(fs, "camera_matrix", file, k_expected)
    if k.shape != (3, 3):
        raise CalibrationError(file, "camera_matrix", k_expected, f"a {k.shape[0]}x{k.shape[1]} matrix")
    if not np.all(np.isfinite(k)):
        raise CalibrationError(file, "camera_matrix", k_expected + " of finite numbers", "a non-finite value")
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    if k[0, 1] != 0.0:
        raise CalibrationError(file, "camera_matrix", k_expected + " (no skew)", f"skew {k[0, 1]:g}")
    if not (k[1, 0] == k[2, 0] == k[2, 1] == 0.0 and k[2, 2] == 1.0):
        raise CalibrationError(file, "camera_matrix", k_expected, f"last row {k[2].tolist()}, "
                               f"K[1][0] = {k[1, 0]:g}")
    if not (fx > 0.0 and fy > 0.0):
        raise CalibrationError(file, "camera_matrix", "fx and fy > 0 px", f"fx {fx:g}, fy {fy:g}")
    if not (0.0 <= cx <= width - 1 and 0.0 <= cy <= height - 1):
        raise CalibrationError(file, "camera_matrix", f"a principal point inside the {width}x{height} image",
                               f"cx {cx:g}, cy {cy:g}")
    d_expected = "1xN or Nx1 with N = 4, 5 or 8 (k1 k2 p1 p2 [k3 [k4 k5 k6]])"
    d = _matrix(fs, "distortion_coefficients", file, d_expected)
    if min(d.shape) != 1:
        raise CalibrationError(file, "distortion_coefficients", d_expected,
                               f"a {d.shape[0]}x{d.shape[1]} matrix")
    coeffs = [float(x) for x in d.ravel()]
    if not all(math.isfinite(x) for x in coeffs):
        raise CalibrationError(file, "distortion_coefficients", "finite numbers", "a non-finite value")
    if len(coeffs) in (12, 14) and not any(coeffs[8:]):
        coeffs = coeffs[:8]                # OpenCV's thin-prism / tilted slots, unused
    if len(coeffs) not in (4, 5, 8):
        raise CalibrationError(file, "distortion_coefficients", d_expected + "; thin-prism and tilted "
                               "models are not supported", f"{len(coeffs)} coefficients")
    model = fs.getNode("distortion_model")
    if not (model.empty() or model.isNone()):
        name = model.string() if model.isString() else ""
        if name not in DISTORTION_MODELS:
            raise CalibrationError(file, "distortion_model", " | ".join(DISTORTION_MODELS)
                                   + " (OpenCV's model; fisheye/equidistant is not supported)",
                                   name or _kind(model))
        if len(coeffs) not in DISTORTION_MODELS[name]:
            n_ok = " or ".join(str(n) for n in DISTORTION_MODELS[name])
            raise CalibrationError(file, "distortion_coefficients", f"{n_ok} coefficients for {name}",
                                   f"{len(coeffs)} coefficients")
    try:
        return CameraIntrinsics(width, height, fx, fy, cx, cy, tuple(coeffs))
    except LensError as e:
        raise CalibrationError(file, "distortion_coefficients", "a lens model invertible over the image",
                               str(e)) from None


def _floats(vals: Any) -> str:
    return ", ".join(repr(float(v)) for v in vals)


def calibration_text(intr: CameraIntrinsics, fmt: str = "opencv", camera_name: str = "camera") -> str:
    """The file ``write_calibration`` writes: OpenCV FileStorage YAML (``%YAML:1.0``, ``!!opencv-matrix``)
    or a ROS ``camera_info`` YAML."""
    k = intr.camera_matrix.ravel()
    d = list(intr.distortion) or [0.0] * 5
    if fmt == "opencv":
        def mat(name: str, r: int, c: int, vals: Any) -> str:
            return (f"{name}: !!opencv-matrix\n   rows: {r}\n   cols: {c}\n   dt: d\n"
                    f"   data: [ {_floats(vals)} ]\n")
        return ("%YAML:1.0\n---\n" f"image_width: {intr.width_px}\nimage_height: {intr.height_px}\n"
                + mat("camera_matrix", 3, 3, k) + mat("distortion_coefficients", 1, len(d), d))
    if fmt == "ros":
        if len(d) == 4:
            d = [*d, 0.0]
        model = "rational_polynomial" if len(d) == 8 else "plumb_bob"
        p = [k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0]

        def mat_ros(name: str, r: int, c: int, vals: Any) -> str:
            return f"{name}:\n  rows: {r}\n  cols: {c}\n  data: [{_floats(vals)}]\n"
        return (f"image_width: {intr.width_px}\nimage_height: {intr.height_px}\ncamera_name: {camera_name}\n"
                + mat_ros("camera_matrix", 3, 3, k) + f"distortion_model: {model}\n"
                + mat_ros("distortion_coefficients", 1, len(d), d)
                + mat_ros("rectification_matrix", 3, 3, np.eye(3).ravel())
                + mat_ros("projection_matrix", 3, 4, p))
    raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")


def write_calibration(path: str | Path, intr: CameraIntrinsics, fmt: str = "opencv",
                      camera_name: str = "camera") -> Path:
    """Write ``intr`` as a calibration file (``calibration_text``); returns the path."""
    p = Path(path)
    p.write_text(calibration_text(intr, fmt, camera_name))
    return p


def describe(intr: CameraIntrinsics) -> str:
    """One line: K and the distortion (``companion config check``, ``companion camera check``)."""
    names = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
    dist = ", ".join(f"{n} {v:g}" for n, v in zip(names, intr.distortion)) if intr.has_distortion \
        else "no distortion"
    return (f"{intr.width_px}x{intr.height_px}, fx {intr.fx_px:.2f} fy {intr.fy_px:.2f} cx {intr.cx_px:.2f} "
            f"cy {intr.cy_px:.2f} px (hfov {intr.hfov_deg:.1f} deg), {dist}")
