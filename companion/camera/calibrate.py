"""``companion camera calibrate``: a camera calibration from chessboard views (``cv2.calibrateCamera``).

The board is given by its INNER corners (OpenCV's pattern size: a 10 x 7 squares board is ``9x6``) and its
square size (m; the intrinsics do not depend on it, the extrinsics would). Each view: the corners found by
``cv2.findChessboardCorners`` and refined to 0.01 px (``cv2.cornerSubPix``); views where the board is not
found, unreadable files and views of another image size are listed as rejected, not fatal. At least
``MIN_VIEWS`` views are needed (10-20 views, tilted up to ~45 deg and covering the corners of the image, give
a calibration that holds at the image edges). ``plumb_bob`` fits k1 k2 p1 p2 k3; ``rational_polynomial``
adds k4 k5 k6.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from companion.common.lens import CameraIntrinsics, LensError

MIN_VIEWS = 3
SUBPIX_WINDOW_PX = 5


class CalibrateError(ValueError):
    """Not enough usable views, or the fitted model is unusable."""


@dataclass(frozen=True, slots=True)
class CalibrationResult:
    """The calibration, its rms reprojection error (px) and which views it used or rejected (and why)."""

    intrinsics: CameraIntrinsics
    rms_reprojection_px: float
    views_used: tuple[str, ...]
    views_rejected: tuple[tuple[str, str], ...]


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6) inner corners; ValueError otherwise."""
    parts = text.lower().split("x")
    if len(parts) != 2 or not all(p.strip().isdigit() for p in parts):
        raise ValueError(f"board: expected COLSxROWS of inner corners (e.g. 9x6), got {text!r}")
    c, r = int(parts[0]), int(parts[1])
    if c < 2 or r < 2 or c == r:
        # a square pattern is ambiguous under rotation: OpenCV may order its corners either way
        raise ValueError(f"board: expected at least 2x2 inner corners, not square, got {text!r}")
    return c, r


def board_points(board: tuple[int, int], square_m: float) -> np.ndarray:
    """(N, 3) float32 corner positions on the board plane (m), in OpenCV's corner order."""
    c, r = board
    g = np.zeros((c * r, 3), np.float32)
    g[:, :2] = np.mgrid[0:c, 0:r].T.reshape(-1, 2) * square_m
    return g


def find_corners(image: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """(N, 1, 2) float32 sub-pixel corners of the board in ``image`` (BGR or grey); None if not found."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, board, flags=flags)
    if not ok or corners is None:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 0.01)
    win = (SUBPIX_WINDOW_PX, SUBPIX_WINDOW_PX)
    return np.asarray(cv2.cornerSubPix(gray, corners, win, (-1, -1), crit), np.float32)


def calibrate(views: Sequence[tuple[str, np.ndarray | None]], board: tuple[int, int], square_m: float,
              model: str = "plumb_bob") -> CalibrationResult:
    """Calibrate from (name, image or None when unreadable) views; ``CalibrateError`` when it cannot."""
    if not (math.isfinite(square_m) and square_m > 0.0):
        raise CalibrateError(f"square size must be > 0 m, got {square_m!r}")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise CalibrateError(f"model must be plumb_bob or rational_polynomial, got {model!r}")
    obj = board_points(board, square_m)
    used: list[str] = []
    rejected: list[tuple[str, str]] = []
    img_pts: list[np.ndarray] = []
    size: tuple[int, int] | None = None
    for name, img in views:
        if img is None or img.size == 0:
            rejected.append((name, "not a readable image"))
            continue
        h, w = img.shape[:2]
        if size is None:
            size = (w, h)
        elif (w, h) != size:
            rejected.append((name, f"image size {w}x{h}, not {size[0]}x{size[1]}"))
            continue
        corners = find_corners(img, board)
        if corners is None:
            rejected.append((name, f"no {board[0]}x{board[1]} chessboard found"))
            continue
        used.append(name)
        img_pts.append(corners)
    if len(used) < MIN_VIEWS or size is None:
        raise CalibrateError(f"{len(used)} usable chessboard views, at least {MIN_VIEWS} needed"
                             + "".join(f"; {n}: {why}" for n, why in rejected))
    flags = cv2.CALIB_RATIONAL_MODEL if model == "rational_polynomial" else 0
    rms, k, d, _, _ = cv2.calibrateCamera([obj] * len(img_pts), img_pts, size, None, None, flags=flags)
    coeffs = tuple(float(x) for x in np.asarray(d, float).ravel()[: 8 if flags else 5])
    try:
        intr = CameraIntrinsics(size[0], size[1], float(k[0, 0]), float(k[1, 1]), float(k[0, 2]),
                                float(k[1, 2]), coeffs)
    except LensError as e:
        raise CalibrateError(f"the fitted model is unusable: {e}") from None
    return CalibrationResult(intr, float(rms), tuple(used), tuple(rejected))
