"""The detector's far stage: the marker too small to see, the vehicle carrying it still visible.

The vehicle is a compact, roughly rectangular blob darker than the ground around it, or brighter (a
light-coloured body; the white marker board on any roof: ``far_bright``). Local-contrast maps (box-filter
background minus image and image minus background, at a reduced resolution) are thresholded; connected
components of plausible size are scored by a cost of size, fill ratio (compactness), aspect ratio and
contrast; the best few are "far" detections (box centre, half box size as axes).
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from companion.vision.detection import Detection, DetectorConfig, TrackPrior

_K3 = np.ones((3, 3), np.uint8)


def far_roi(shape: tuple[int, ...], cfg: DetectorConfig, prior: TrackPrior | None
            ) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1) the far stage searches with an ROI-only prior: the vehicle is around the marker's
    predicted place, a few times the background window wide; None: the full frame."""
    if prior is None or not prior.roi_only or not all(math.isfinite(v) for v in prior.center_px):
        return None
    h, w = shape[:2]
    a = max(prior.outer_axes_px) if prior.outer_axes_px is not None else 0.0
    # the vehicle body is ~4 marker diameters long; the background window must fit around it
    half = int(max(cfg.far_window_px, prior.search_radius_px + 8.0 * a + 0.5 * cfg.far_window_px))
    u, v = prior.center_px
    x0, y0 = max(0, int(u) - half), max(0, int(v) - half)
    x1, y1 = min(w, int(u) + half + 1), min(h, int(v) + half + 1)
    if x1 - x0 < 32 or y1 - y0 < 32:
        return None
    return x0, y0, x1, y1


def far_candidates(gray: np.ndarray, cfg: DetectorConfig, roi: tuple[int, int, int, int] | None = None,
                   side_px: tuple[float, float] | None = None) -> list[Detection]:
    """Compact blobs (darker or brighter than the ground around them) of plausible vehicle size, best
    (lowest cost) first, as "far" detections; ``roi`` (x0, y0, x1, y1): search only there (full-frame
    coordinates out); ``side_px``: the plausible box side range (px, full resolution) instead of
    ``far_min_side_px``-``far_max_side_px`` (``far_side``: from the prior's predicted marker size)."""
    if roi is not None:
        x0, y0, x1, y1 = roi
        dets = far_candidates(np.ascontiguousarray(gray[y0:y1, x0:x1]), cfg, None, side_px)
        return [replace(d, center_px=(d.center_px[0] + x0, d.center_px[1] + y0)) for d in dets]
    h, w = gray.shape
    s = float(cfg.far_scale)
    sw, sh = max(8, int(w * s)), max(8, int(h * s))
    small = np.asarray(cv2.resize(gray, (sw, sh), interpolation=cv2.INTER_AREA) if s != 1.0 else gray,
                       np.uint8)
    k = max(3, int(cfg.far_window_px * s) | 1)
    bg = cv2.blur(small, (k, k), borderType=cv2.BORDER_REFLECT)
    out = _far_blobs(cv2.subtract(bg, small), cfg, side_px)     # saturating: darker than the background
    if cfg.far_bright:
        out += _far_blobs(cv2.subtract(small, bg), cfg, side_px)  # ... and brighter (a light body)
    out.sort(key=lambda d: -d.score)
    return out[: cfg.far_max]


def far_side(cfg: DetectorConfig, prior: TrackPrior | None) -> tuple[float, float] | None:
    """The box side range (px) a vehicle carrying a marker of the prior's predicted size can have."""
    if prior is None or prior.outer_axes_px is None or cfg.far_vehicle_semi_axes <= 0.0:
        return None
    a = max(prior.outer_axes_px)
    if not (math.isfinite(a) and a > 0.0):
        return None
    length = cfg.far_vehicle_semi_axes * a
    lo, hi = max(cfg.far_min_side_px, 0.4 * length), min(cfg.far_max_side_px, 2.5 * length)
    return (lo, hi) if lo < hi else None


def _far_blobs(diff: np.ndarray, cfg: DetectorConfig, side_px: tuple[float, float] | None = None
               ) -> list[Detection]:
    """``far_candidates``' blobs of one polarity: ``diff`` is how much darker (or brighter) than the
    background each work-resolution pixel is."""
    s = float(cfg.far_scale)
    sh, sw = diff.shape
    _, raw = cv2.threshold(diff, cfg.far_contrast, 1, cv2.THRESH_BINARY)
    mask = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, _K3)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out: list[Detection] = []
    lo, hi = (side_px if side_px is not None else (cfg.far_min_side_px, cfg.far_max_side_px))
    lo, hi = lo * s, hi * s
    # the box tests on all components at once (the mask has hundreds of specks of texture and noise)
    st = stats[1:].astype(np.int64)
    bx, by, bws, bhs = st[:, 0], st[:, 1], st[:, 2], st[:, 3]
    sides, shorts = np.maximum(bws, bhs), np.minimum(bws, bhs)
    keep = ((sides >= lo) & (sides <= hi) & (shorts >= 0.5 * lo)
            & (bx > 0) & (by > 0) & (bx + bws < sw) & (by + bhs < sh)      # cut by the frame: not whole
            & (sides <= cfg.far_max_aspect * np.maximum(shorts, 1)))
    kept = (np.flatnonzero(keep) + 1).tolist()
    if not kept:
        return out
    # every component's summed contrast in one pass (integer sums: exact, as the per-blob mean was)
    sums = np.bincount(labels.ravel(), weights=diff.ravel(), minlength=n) if len(kept) > 4 else None
    for i, (x, y, bw, bh, area) in zip(kept, stats[kept].tolist()):
        side = max(bw, bh)
        aspect = side / max(1, min(bw, bh))
        if aspect > cfg.far_max_aspect:
            continue
        # fill of the rotated bounding rectangle (a vehicle seen at any heading is a rectangle)
        sub = labels[y:y + bh, x:x + bw] == i
        pts = cv2.findNonZero(sub.view(np.uint8))              # (col, row), row-major like np.nonzero
        (rcx, rcy), (rw, rh), rang = cv2.minAreaRect(pts.astype(np.float32))
        rarea = max(1.0, (rw + 1.0) * (rh + 1.0))
        fill = min(1.0, area / rarea)
        if fill < cfg.far_min_fill:
            continue
        contrast = (float(sums[i]) / area if sums is not None
                    else float(diff[y:y + bh, x:x + bw][sub].mean()))
        # cost terms in [0, 1]: 0 is best
        c_fill = 1.0 - fill
        elong = max(rw, rh) / max(1.0, min(rw, rh))
        c_aspect = min(1.0, max(0.0, (elong - 1.0) / (cfg.far_max_aspect - 1.0)))
        c_contrast = math.exp(-(contrast - cfg.far_contrast) / 30.0)
        c_size = 0.0 if side >= 2 * lo else 0.5
        cost = 0.45 * c_fill + 0.15 * c_aspect + 0.3 * c_contrast + 0.1 * c_size
        score = float(max(0.0, 1.0 - cost))
        if score < cfg.far_min_score:
            continue
        a_, b_ = (max(rw, rh) + 1.0) / 2.0 / s, (min(rw, rh) + 1.0) / 2.0 / s
        ang = rang if rw >= rh else rang + 90.0
        out.append(Detection("far", ((x + rcx + 0.5) / s - 0.5, (y + rcy + 0.5) / s - 0.5), (a_, b_),
                             float(ang % 180.0), score, False))
    return out

