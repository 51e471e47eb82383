"""CNN verification of near-stage marker candidates (the paper's §4.2 "CNN ... to verify and obtain the
correct one").

A candidate's outer-ring ellipse is rectified to a circle by an affine warp (so the patch looks the same
from any view angle and range), resized to a small grey patch, normalised per patch (zero mean, unit
standard deviation: exposure and contrast do not matter) and classified by a tiny CNN (3 conv layers)
run with ``cv2.dnn`` -- flying needs nothing beyond OpenCV. The network is trained by
``tools/train_verifier.py`` (PyTorch, a separate ``train`` extra) and shipped as
``companion/vision/assets/verifier.onnx`` with ``verifier.json`` (input size, normalisation, threshold,
training seed, dataset sizes, validation accuracy).

``rectify`` and ``normalise`` are shared with the training script: the network sees exactly the crops
it was trained on.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import cv2
import numpy as np

ASSETS = Path(__file__).resolve().parent / "assets"
DEFAULT_MODEL = ASSETS / "verifier.onnx"
DEFAULT_META = ASSETS / "verifier.json"

# crop geometry (training and inference must agree; recorded in the metadata)
PATCH = 32              # patch side, px
OUTER_RADIUS = 12.0     # the outer ring's radius in the patch, px (the board's edge at ~14 px)


class VerifierUnavailable(RuntimeError):
    """The ONNX model or its metadata is missing or unreadable."""


def rectify(gray: np.ndarray, center: tuple[float, float], axes: tuple[float, float], angle_deg: float,
            patch: int = PATCH, radius: float = OUTER_RADIUS) -> np.ndarray:
    """The candidate ellipse warped to a circle of ``radius`` px centred in a ``patch`` x ``patch`` uint8
    crop (the major axis along +u). Large ellipses are area-averaged first (no aliasing)."""
    a, b = max(float(axes[0]), 0.5), max(float(axes[1]), 0.5)
    cx, cy = float(center[0]), float(center[1])
    src_img = gray
    if radius / a < 0.5:
        # pre-shrink a local window with area averaging so the affine warp only downsamples <= 2x
        f = max(1, int(math.floor(a / (2.0 * radius))))
        half = int(math.ceil(a * (patch / (2.0 * radius)) + 2 * f + 2))
        x0, y0 = max(0, int(cx) - half), max(0, int(cy) - half)
        x1, y1 = min(gray.shape[1], int(cx) + half + 1), min(gray.shape[0], int(cy) + half + 1)
        win = gray[y0:y1, x0:x1]
        if f > 1 and win.shape[0] >= f and win.shape[1] >= f:
            # whole f x f boxes only (the window's last few rows/columns beyond them are margin): an
            # exact integer factor is OpenCV's fast area average (a non-integer one cost ~0.5 ms)
            win = win[: win.shape[0] // f * f, : win.shape[1] // f * f]
            src_img = cv2.resize(win, (win.shape[1] // f, win.shape[0] // f), interpolation=cv2.INTER_AREA)
            fx = win.shape[1] / src_img.shape[1]
            fy = win.shape[0] / src_img.shape[0]
            cx, cy = (cx - x0) / fx - 0.5 + 0.5 / fx, (cy - y0) / fy - 0.5 + 0.5 / fy
            a, b = a / fx, b / fy
        else:
            src_img = win
            cx, cy = cx - x0, cy - y0
    t = math.radians(angle_deg)
    u = np.array([math.cos(t), math.sin(t)])
    v = np.array([-math.sin(t), math.cos(t)])
    c = np.array([cx, cy])
    src = np.array([c, c + a * u, c + b * v], np.float32)
    m = (patch - 1) / 2.0
    dst = np.array([[m, m], [m + radius, m], [m, m + radius]], np.float32)
    warp = cv2.getAffineTransform(src, dst)
    return cv2.warpAffine(src_img, warp, (patch, patch), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)


def normalise(patches: np.ndarray) -> np.ndarray:
    """(N, P, P) uint8 -> (N, 1, P, P) float32, each patch zero mean and unit standard deviation."""
    x = patches.astype(np.float32)
    mu = x.mean(axis=(1, 2), keepdims=True)
    sd = x.std(axis=(1, 2), keepdims=True)
    x = (x - mu) / np.maximum(sd, 4.0)       # floor: a flat patch stays flat instead of amplified noise
    return x[:, None, :, :]


@dataclass(frozen=True)
class VerifierMeta:
    input_size: int
    outer_radius_px: float
    threshold: float
    raw: dict[str, Any]


class Verifier:
    """The ONNX CNN through ``cv2.dnn``: ``probs(patches)`` -> marker probability per patch."""

    def __init__(self, model: str | Path = DEFAULT_MODEL, meta: str | Path | None = None) -> None:
        model = Path(model)
        meta_p = Path(meta) if meta is not None else model.with_suffix(".json")
        try:
            raw = json.loads(meta_p.read_text())
            self.meta = VerifierMeta(int(raw["input_size"]), float(raw["outer_radius_px"]),
                                     float(raw["threshold"]), raw)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise VerifierUnavailable(f"verifier metadata {meta_p}: {e}") from e
        try:
            self.net = cv2.dnn.readNetFromONNX(str(model))
        except cv2.error as e:
            raise VerifierUnavailable(f"verifier model {model}: {e}") from e
        if self.net.empty():
            raise VerifierUnavailable(f"verifier model {model}: empty network")
        self.net.setPreferableBackend(cv2.dnn.DNN_BACKEND_OPENCV)
        self.net.setPreferableTarget(cv2.dnn.DNN_TARGET_CPU)

    @property
    def threshold(self) -> float:
        return self.meta.threshold

    def crop(self, gray: np.ndarray, center: tuple[float, float], axes: tuple[float, float],
             angle_deg: float) -> np.ndarray:
        return rectify(gray, center, axes, angle_deg, self.meta.input_size, self.meta.outer_radius_px)

    def probs(self, patches: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
        arr = np.asarray(patches, np.uint8)
        if arr.ndim == 2:
            arr = arr[None]
        if len(arr) == 0:
            return np.zeros(0, np.float32)
        self.net.setInput(normalise(arr))
        out = np.asarray(self.net.forward(), np.float32).reshape(len(arr), -1)
        return out[:, -1] if out.shape[1] > 1 else out[:, 0]


@lru_cache(maxsize=4)
def _cached(model: str) -> Verifier:
    return Verifier(model)


def default_verifier(model: str | Path | None = None) -> Verifier:
    """The shipped verifier, loaded once per process. Raises ``VerifierUnavailable``."""
    return _cached(str(Path(model) if model is not None else DEFAULT_MODEL))
