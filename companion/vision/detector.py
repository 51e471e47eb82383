"""Two-stage landing-platform detection with CNN verification (the paper's §4.2).

``detect(image, prior)`` on a BGR or grey ``np.ndarray`` returns a list of ``Detection``:

* **near** stage (the marker resolved): fast ellipse detection (``companion.vision.ellipse``: adaptive
  threshold -> contours -> ``cv2.fitEllipse`` -> concentric groups -> ring-ratio matching against
  ``MarkerSpec.ring_ratios`` and ring polarities), searched first in the region of interest the tracker's
  ``TrackPrior`` predicts (fast path) and in the full frame when that finds nothing. Candidates are then
  verified by the CNN (``companion.vision.verifier``): ``verified = prob >= threshold``; rejected
  candidates are dropped unless ``DetectorConfig.keep_rejected``. With ``verify=False`` every geometric
  candidate is returned with ``verified=False`` (to measure what the verifier buys).
* **board** stage (far off with a size prior, when the ring search verified nothing; ``_board_candidates``):
  beyond ~25 m in an oblique view the rings are thinner than a pixel across the minor axis and merge, but
  the white board around them is still a clean parallelogram against the roof; its second moments are
  the rings' ellipse up to a known scale (a square's moments are isotropic), a grey profile along the
  major axis must show the rings, and the CNN verifies it like any other candidate.
* **far** stage (the marker too small, the vehicle still visible): the vehicle is a compact, roughly
  rectangular blob darker than the ground around it, or brighter (a light-coloured body; the white
  marker board on any roof: ``far_bright``). Local-contrast maps (box-filter background minus image and
  image minus background, at half resolution) are thresholded, connected components of plausible size
  are scored by a cost of size, fill ratio (compactness), aspect ratio and contrast; the best few are
  "far" detections (box centre, half box size as axes). It runs when the near stage found no
  (verified) marker.

The full-frame near search looks only where the frame has strong edges (``activity_mask``: the printed
rings' black/white edges; the ground texture's thousands of low-contrast specks are never traced or
fitted), verifies the full-resolution candidates before it tries the half-resolution pass for big
markers, and fits every contour's ellipse residual in one vectorised pass (``ellipse``): ~8 ms a
640x480 frame on one core instead of ~50.

Detections come best first: near before far, then by score. ``axes_px`` are SEMI-axes (for "near", the
outer ring's ellipse even when only inner rings were found; for "far", half the box size).

Input policy: ``detect`` never raises on bad image content. Empty, 1-D, tiny (< 16 px), non-numeric or
otherwise unusable arrays give ``[]``; float images are taken as [0, 1] when their maximum is <= 1 and as
[0, 255] otherwise, NaN/inf become 0; uint16 is shifted to 8 bits; 4-channel BGRA drops alpha.
A missing/corrupt verifier model raises ``VerifierUnavailable`` only when ``verify=True``.

``detect_files(paths, json)`` is the ``companion detect IMAGE... [--json]`` implementation.
"""

from __future__ import annotations

import json as _json
import math
import sys
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import Any, Literal, TextIO

import cv2
import numpy as np

from companion.common.marker import MarkerSpec, load_marker
from companion.vision.ellipse import Ellipse, RingCandidate, find_ring_candidates, ring_polarities
from companion.vision.verifier import Verifier, default_verifier

Stage = Literal["far", "near"]


@dataclass(frozen=True, slots=True)
class TrackPrior:
    """The tracker's prediction for this frame: where the marker should be and how big.

    ``outer_axes_px``: predicted semi-axes of the outer ring (None: size unknown, search all sizes);
    ``search_radius_px``: how far from ``center_px`` the marker may be (about 3 sigma)."""
    center_px: tuple[float, float]
    outer_axes_px: tuple[float, float] | None = None
    search_radius_px: float = 40.0
    roi_only: bool = False              # nothing in the ROI -> no full-frame fallback (frame budget)
    near: bool = True                   # False: the marker is too small to resolve, far stage only


@dataclass(frozen=True, slots=True)
class Detection:
    stage: Stage
    center_px: tuple[float, float]
    axes_px: tuple[float, float]        # semi-axes (a >= b), px
    angle_deg: float                    # direction of the major axis, degrees, image frame
    score: float                        # [0, 1]: CNN probability if verified, else the geometric score
    verified: bool
    prob: float | None = None           # CNN marker probability (None: not run)
    rings: int = 0                      # near: marker ring boundaries found
    # near: the largest ring boundary as fitted, (cx, cy, semi-major, semi-minor, angle_deg) px: with the
    # roof plane's orientation it gives the exact image of the marker centre (``geometry``)
    conic: tuple[float, float, float, float, float] | None = None

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["center_px"] = [round(float(x), 2) for x in self.center_px]
        d["axes_px"] = [round(float(x), 2) for x in self.axes_px]
        d["angle_deg"] = round(float(self.angle_deg), 2)
        d["score"] = round(float(self.score), 4)
        d["prob"] = None if self.prob is None else round(float(self.prob), 4)
        d.pop("conic", None)            # internal (geometry); the CLI prints what the issue lists
        return d


@dataclass(frozen=True)
class DetectorConfig:
    verify: bool = True
    threshold: float | None = None          # CNN threshold; None: the model metadata's
    keep_rejected: bool = False             # return CNN-rejected near candidates (verified=False)
    # near stage
    block: int = 15                         # adaptive-threshold window, px (full frame)
    c: float = 11.0                         # grey levels below the local mean counted as dark (at most)
    c_contrast_frac: float = 0.06           # ... and at most this fraction of the frame's 5-95 % range
    c_min: float = 3.0
    min_outer_axis_px: float = 4.0          # the smallest outer-ring semi-axis searched
    min_rings: int = 2                      # ring boundaries a candidate must explain
    max_verify: int = 8                     # CNN-check at most this many candidates per frame
    pyramid_above_px: float = 60.0          # also search at half resolution (big markers)
    pyramid_lazy: bool = True               # ... with verify: only when the full resolution verified nothing
    roi_min_half_px: int = 24
    work_outer_px: float = 32.0             # with a size prior, search where the outer semi-axis is ~this
    # (px; 40 before: the Sim A / B flights' recorded frames cost 15 / 20 % less at 32, the same frames
    # verified within one, and the vision landings of seeds 1-3 touched down as close, 0.003-0.035 m)
    # second look when nothing verified (``MarkerDetector._second_look``): (threshold window px, dark
    # margin x the frame's) tried in a window around each of at most retry_max_seeds concentric structures
    # with an outer semi-axis up to retry_max_axis_px; () turns it off
    retry_settings: tuple[tuple[int, float], ...] = ((15, 1.0), (11, 1.0), (9, 1.0), (15, 1.5))
    retry_max_seeds: int = 6
    retry_max_axis_px: float = 32.0
    retry_gate: bool = True                 # ... and only where the full-frame search's gate is open
    retry_near_frac: float = 0.5            # fit only contours within this x the seed's axis (+4 px); 0: all
    # ... and with a size prior (the tracker's or the estimate's ROI in flight) only while the marker is
    # predicted at most this big; 0: never. Off by default: in flight it added two fixes at 20-26 m in
    # Sim A seed 2, which then touched down pitched 8.8 deg (2.1 without): the landing is that sensitive
    # to its acquisition timing, and the ROI search already acquires at 25-26 m (seeds 1-3)
    retry_max_pred_px: float = 0.0
    # activity gate of the full-frame search (``activity_mask``): contours are traced and fitted only
    # near strong edges (the printed rings' black/white edges are among the strongest in the frame; the
    # ground texture's thousands of low-contrast specks are not); False: the whole frame
    gate: bool = True
    gate_k: float = 2.5                     # strong: half-res gradient >= gate_k x its 90th percentile
    gate_min_grad: float = 8.0              # ... and >= this many grey levels
    gate_min_count: int = 9                 # strong pixels in a 5x5 half-res window to seed activity
    gate_dilate_px: int = 7                 # active: within this window (half-res px) of a seed
    # far stage
    far: bool = True
    far_scale: float = 0.5                  # work resolution of the far stage
    far_window_px: int = 121                # background window at full resolution, px
    far_contrast: float = 18.0              # grey levels darker than the background
    far_min_side_px: float = 10.0           # plausible vehicle size at full resolution, px (~230 m)
    far_max_side_px: float = 240.0
    far_max_aspect: float = 4.0
    far_min_fill: float = 0.45
    far_max: int = 3
    far_min_score: float = 0.25
    far_bright: bool = True                 # also blobs brighter than the background (light vehicles)
    # the vehicle's length in marker outer semi-axes (a 4.5 m body, a 0.6 m ring radius): with a size
    # prior the far stage keeps only boxes 0.4-2.5x that long (texture specks cost a fit each); 0: off
    far_vehicle_semi_axes: float = 7.5
    # board stage (``_board_candidates``): with a size prior, when the ROI's ring search verified nothing
    # (far off, the rings thinner than a pixel on the minor axis), the marker's white board as the
    # candidate: its second moments give the ring's ellipse; False: off
    board: bool = True
    board_size_tol: float = 0.3             # the ring's semi-major axis within this fraction of the prior's
    board_max_cands: int = 4                # CNN-check at most this many board candidates
    board_levels: tuple[float, ...] = (0.3, 0.5, 0.7)   # fixed levels (fractions from the ROI's median up)
    # ring boundaries the grey profile across a board candidate must show, the outer ring's edge among
    # them (on the renderer's marker views at 12-45 m: 95 % show the outer three or more; decoys rarely
    # two, the outer edge and one more)
    board_min_rings: int = 3
    marker: MarkerSpec = field(default_factory=load_marker)


# ----------------------------------------------------------------------------------------- input

def to_gray(image: Any) -> np.ndarray | None:
    """A C-contiguous uint8 grey image, or None when ``image`` is not usable (see module policy)."""
    if not isinstance(image, np.ndarray) or image.size == 0:
        return None
    img = image
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[:, :, 0]
        elif img.shape[2] in (3, 4):
            pass
        else:
            return None
    elif img.ndim != 2:
        return None
    if img.shape[0] < 16 or img.shape[1] < 16:
        return None
    kind = img.dtype.kind
    if kind == "b":
        img = img.astype(np.uint8) * 255
    elif kind == "f":
        f = np.nan_to_num(img.astype(np.float32, copy=False), nan=0.0, posinf=0.0, neginf=0.0)
        mx = float(f.max()) if f.size else 0.0
        if mx <= 1.0:
            f = f * 255.0
        img = np.clip(f, 0.0, 255.0).astype(np.uint8)
    elif img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    elif kind in "iu" and img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    elif img.dtype != np.uint8:
        return None
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img),
                           cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return np.ascontiguousarray(img)


# ------------------------------------------------------------------------------------- near stage

def contrast_margin(gray: np.ndarray, cfg: DetectorConfig) -> float:
    """The adaptive threshold's dark margin for this frame: lower in dim or low-contrast frames (from a
    cheap 5-95 % range on a sparse sample)."""
    sample = gray[::8, ::8]
    if not sample.size:
        return float(cfg.c)
    flat = sample.ravel()
    n = flat.size
    ks = sorted({min(int(q * (n - 1)) + d, n - 1) for q in (0.05, 0.95) for d in (0, 1)})
    srt = np.partition(flat, ks)          # the four order statistics needed, exactly (no full sort)

    def pct(q: float) -> float:           # np.percentile's linear interpolation, on the sorted sample
        x = q * (n - 1)
        i = min(int(x), n - 1)
        j = min(i + 1, n - 1)
        return float(float(srt[i]) + (x - i) * (float(srt[j]) - float(srt[i])))

    lo_p, hi_p = pct(0.05), pct(0.95)
    return float(np.clip(cfg.c_contrast_frac * (hi_p - lo_p), cfg.c_min, cfg.c))


def activity_mask(gray: np.ndarray, cfg: DetectorConfig) -> tuple[np.ndarray, np.ndarray]:
    """(full-resolution mask, half-resolution mask), uint8 0/255: where the full-frame search looks.

    Strong edges are the half-resolution morphological gradient (3x3) above ``gate_k`` times its 90th
    percentile (adapts to the frame's texture and exposure: the marker's edges were >= 2.8x it on every
    test view, dim and blurred ones included); a pixel seeds activity when its 5x5 window holds at least
    ``gate_min_count`` of them (isolated texture spikes do not) and the mask is the seeds dilated by
    ``gate_dilate_px`` (so every ring boundary and its dark side are inside). About 1/6 of a typical
    frame is active; the contour tracing and fitting cost scales with it."""
    h, w = gray.shape
    half = cv2.pyrDown(gray)
    grad = cv2.morphologyEx(half, cv2.MORPH_GRADIENT, _K3)
    sample = grad[::4, ::4].ravel()
    k = int(0.9 * (sample.size - 1))
    p90 = float(np.partition(sample, k)[k]) if sample.size else 0.0
    thr = max(float(cfg.gate_min_grad), cfg.gate_k * p90)
    _, strong = cv2.threshold(grad, thr - 0.5, 1, cv2.THRESH_BINARY)
    cnt = cv2.boxFilter(strong, cv2.CV_8U, (5, 5), normalize=False, borderType=cv2.BORDER_CONSTANT)
    _, seed = cv2.threshold(cnt, cfg.gate_min_count - 0.5, 255, cv2.THRESH_BINARY)
    d = max(1, int(cfg.gate_dilate_px))
    m_half = cv2.dilate(seed, cv2.getStructuringElement(cv2.MORPH_RECT, (d, d)))
    m_full = cv2.resize(m_half, (w, h), interpolation=cv2.INTER_NEAREST)
    return m_full, np.ascontiguousarray(m_half[: h // 2, : w // 2])


_K3 = np.ones((3, 3), np.uint8)


def _near_candidates(gray: np.ndarray, cfg: DetectorConfig, prior: TrackPrior | None,
                     pol: tuple[bool, ...], groups: list[tuple[float, float, float]] | None = None,
                     c_eff: float | None = None, pyramid: bool = True,
                     masks: list[np.ndarray] | None = None) -> tuple[list[RingCandidate], str]:
    """Candidates from the prior's ROI when it has any, else from the full frame; (cands, where) with
    where "roi", "scaled" (a known big marker, the frame at reduced resolution) or "full".
    ``groups`` receives the concentric groups that matched no ring set (``find_ring_candidates``);
    ``pyramid=False``: the full-frame search skips its half-resolution pass (``_pyramid_candidates``,
    run by the caller only when the full resolution verified nothing); ``masks`` receives the activity
    masks (``activity_mask``) the full-frame search used."""
    ratios = cfg.marker.ring_ratios
    h, w = gray.shape
    if c_eff is None:
        c_eff = contrast_margin(gray, cfg)
    cfg = replace(cfg, c=c_eff)
    a_pred: float | None = None
    if prior is not None and all(math.isfinite(v) for v in prior.center_px):
        if prior.outer_axes_px is not None and all(math.isfinite(v) and v > 0 for v in prior.outer_axes_px):
            a_pred = float(max(prior.outer_axes_px))
        r = float(prior.search_radius_px) if math.isfinite(prior.search_radius_px) else 40.0
        half = int(max(cfg.roi_min_half_px, r + 1.4 * (a_pred if a_pred else 40.0) + 4))
        u, v = prior.center_px
        x0, y0 = max(0, int(u) - half), max(0, int(v) - half)
        x1, y1 = min(w, int(u) + half + 1), min(h, int(v) + half + 1)
        if x1 - x0 >= 16 and y1 - y0 >= 16:
            roi = gray[y0:y1, x0:x1]
            if a_pred:
                # a big marker needs no full resolution: work where its outer ring is ~work_outer_px
                # (cost ~ 1 / scale^2; at 2 m the ring is ~300 px and the ROI the whole frame)
                roi, sx, sy = _work_scaled(roi, a_pred, cfg)
                a_w = a_pred / sx
                block = int(np.clip(0.5 * a_w, 11, 61)) | 1
                lo, hi = max(cfg.min_outer_axis_px * 0.3, 0.1 * a_w), 2.0 * a_w
                # every ring of the marker surrounds its centre: contours away from the search disc are
                # texture, not worth a fit
                near_w = ((u - x0 + 0.5) / sx - 0.5, (v - y0 + 0.5) / sy - 0.5, (r + 2.0) / sx)
                cands = find_ring_candidates(roi, ratios, pol, block=block, c=cfg.c, min_axis=lo, max_axis=hi,
                                             min_matched=cfg.min_rings, near=near_w)
                cands = [_rescaled(cd, sx, sy, x0, y0) for cd in cands]
            else:
                cands = find_ring_candidates(roi, ratios, pol, block=cfg.block, c=cfg.c,
                                             min_axis=cfg.min_outer_axis_px * 0.3, max_axis=1e9,
                                             min_matched=cfg.min_rings, offset=(float(x0), float(y0)),
                                             groups_out=groups)
            cands = [cd for cd in cands if cd.outer.a >= cfg.min_outer_axis_px
                     and (a_pred is None or 0.5 * a_pred <= cd.outer.a <= 2.0 * a_pred)]
            if cands or prior.roi_only:
                return cands, "roi"
        if a_pred is not None and a_pred > 2.0 * cfg.work_outer_px:
            # the marker is known to be big: the full-frame look at reduced resolution only
            sc = a_pred / cfg.work_outer_px
            small, sx, sy = area_shrink(gray, (max(16, int(round(w / sc))), max(16, int(round(h / sc)))))
            a_w = a_pred / sx
            cands = find_ring_candidates(small, ratios, pol, block=int(np.clip(0.5 * a_w, 11, 61)) | 1,
                                         c=cfg.c, min_axis=max(cfg.min_outer_axis_px * 0.3, 0.1 * a_w),
                                         max_axis=2.0 * a_w, min_matched=cfg.min_rings)
            cands = [_rescaled(cd, sx, sy, 0, 0) for cd in cands]
            return _nms([cd for cd in cands if 0.5 * a_pred <= cd.outer.a <= 2.0 * a_pred]), "scaled"
    m_full, m_half = activity_mask(gray, cfg) if cfg.gate else (None, None)
    if masks is not None and m_full is not None and m_half is not None:
        masks += [m_full, m_half]
    cands = find_ring_candidates(gray, ratios, pol, block=cfg.block, c=cfg.c,
                                 min_axis=cfg.min_outer_axis_px * 0.3, min_matched=cfg.min_rings,
                                 groups_out=groups, mask=m_full)
    cands = [cd for cd in cands if cd.outer.a >= cfg.min_outer_axis_px]
    if pyramid:
        cands += _pyramid_candidates(gray, cfg, pol, m_half)
    return _nms(cands), "full"


def _work_scaled(roi: np.ndarray, a_px: float, cfg: DetectorConfig) -> tuple[np.ndarray, float, float]:
    """``roi`` shrunk so that an outer semi-axis of ``a_px`` becomes ~``cfg.work_outer_px`` (never
    enlarged): (image, sx, sy), the full-resolution pixels per work pixel along x and y."""
    sc = max(1.0, a_px / cfg.work_outer_px)
    if sc <= 1.0:
        return roi, 1.0, 1.0
    rh, rw = roi.shape[:2]
    return area_shrink(roi, (max(16, int(round(rw / sc))), max(16, int(round(rh / sc)))))


def area_shrink(img: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, float, float]:
    """``img`` area-averaged down to ``size`` (w, h), and the scale (sx, sy) from the result's pixels to
    ``img``'s (pixel-centre convention: x_img = (x + 0.5) sx - 0.5, from ``img``'s origin). By a whole
    factor first (OpenCV's fast box average; a non-integer INTER_AREA of a frame-sized ROI cost ~1 ms,
    the fast one ~0.2), then the remaining factor (< 2) on the small image; the few rows and columns
    beyond the last whole box are left out (the scale says so)."""
    w_out, h_out = size
    h, w = img.shape[:2]
    k = int(min(w / w_out, h / h_out))
    if k >= 2:
        wk, hk = w // k, h // k
        img = cv2.resize(img[: hk * k, : wk * k], (wk, hk), interpolation=cv2.INTER_AREA)
        w, h = wk * k, hk * k
    out = img if img.shape[1] == w_out and img.shape[0] == h_out else \
        cv2.resize(img, (w_out, h_out), interpolation=cv2.INTER_AREA)
    return out, w / w_out, h / h_out


def _pyramid_candidates(gray: np.ndarray, cfg: DetectorConfig, pol: tuple[bool, ...],
                        m_half: np.ndarray | None) -> list[RingCandidate]:
    """The full-frame search's half-resolution pass (``cfg.c`` is the frame's margin): big markers' thick
    rings defeat a small threshold window at full resolution."""
    h, w = gray.shape
    if cfg.pyramid_above_px <= 0 or min(h, w) < 64:
        return []
    small = cv2.resize(gray, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    big = find_ring_candidates(small, cfg.marker.ring_ratios, pol, block=cfg.block, c=cfg.c,
                               min_axis=cfg.pyramid_above_px * 0.5 * 0.3, min_matched=cfg.min_rings,
                               mask=m_half)
    return [_rescaled(cd, 2.0, 2.0, 0, 0) for cd in big if cd.outer.a * 2.0 >= cfg.pyramid_above_px]


# The white board (a square of side ``board_size_m`` around the rings) seen from far off: a
# parallelogram (the view of a 1.4 m board is affine to a fraction of a percent beyond ~10 m), whose second
# moments are the affine image of a square's, which are isotropic: they are the rings' ellipse up to a
# known scale (outer semi-axes = sqrt(3) r_outer / (board side / 2) x the board's standard deviations
# along its principal axes). Its edge against the roof is a strong step on every side even where the
# rings are thinner than a pixel (the minor axis of an oblique view at 25-40 m), so the ellipse comes
# out to ~0.3 px in the centre and a few % in size, which the CNN then verifies as it does any ring fit.
# The bright region comes out this much beyond the board's edge on every side (px; the renderer's
# anti-aliased board outline and the blur; measured on its views at 12-40 m, 0-78 deg off nadir, with the
# threshold at the midpoint between the board's white and the roof around it):
BOARD_EDGE_BIAS_PX = 1.05


def _board_candidates(gray: np.ndarray, cfg: DetectorConfig, prior: TrackPrior | None, c_eff: float,
                      pol: tuple[bool, ...]) -> list[RingCandidate]:
    """Marker candidates from the white board in the prior's ROI (``_near_candidates``' window), for a
    prior with a size (the tracker's or the estimate's): bright connected regions of the board's size
    near the predicted centre; each region's convex hull re-thresholded at the midpoint between its
    white and the surroundings, the hull's moments -> the outer ring's ellipse (``BOARD_EDGE_BIAS_PX``
    corrected); kept when its semi-major axis is within ``board_size_tol`` of the prior's and the grey
    profile across it (``_ring_profile``) shows the outer ring's edge and at least ``board_min_rings``
    (and ``min_rings``) ring boundaries of the right polarity in all. Best (most boundaries, nearest the
    prior) first, at most ``board_max_cands``."""
    spec = cfg.marker
    if (prior is None or prior.outer_axes_px is None or len(spec.ring_diameters_m) < 2
            or not all(math.isfinite(v) for v in prior.center_px)
            or not all(math.isfinite(v) and v > 0 for v in prior.outer_axes_px)):
        return []
    r_out, hb = spec.ring_diameters_m[0] / 2.0, spec.board_size_m / 2.0
    if not hb > r_out > 0.0:
        return []
    a_full = float(max(prior.outer_axes_px))
    r_full = float(prior.search_radius_px) if math.isfinite(prior.search_radius_px) else 40.0
    h, w = gray.shape
    # the window holds the whole board (its corners are sqrt(2) hb / r_out semi-axes out) anywhere in the
    # search disc; a region cut by the window's edge is no board
    half = int(max(cfg.roi_min_half_px, r_full + math.sqrt(2.0) * (hb / r_out) * a_full + 4))
    u, v = prior.center_px
    x0, y0 = max(0, int(u) - half), max(0, int(v) - half)
    x1, y1 = min(w, int(u) + half + 1), min(h, int(v) + half + 1)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return []
    roi = gray[y0:y1, x0:x1]
    # at the ring search's work scale: a big marker needs no full resolution (cost ~ 1 / scale^2)
    roi, sx, sy = _work_scaled(roi, a_full, cfg)
    s_w = 0.5 * (sx + sy)
    a_pred, r = a_full / s_w, r_full / s_w
    rh, rw = roi.shape
    k_axes = math.sqrt(3.0) * r_out / hb
    # the board's bounding box: at least its inscribed circle's, at most its diagonal (+ blur)
    lo_side = 1.65 * (hb / r_out) * (1.0 - cfg.board_size_tol) * a_pred
    hi_side = 2.0 * math.sqrt(2.0) * (hb / r_out) * (1.0 + cfg.board_size_tol) * a_pred + 4.0
    uc, vc = (u - x0 + 0.5) / sx - 0.5, (v - y0 + 0.5) / sy - 0.5
    reach = r + 2.0 * a_pred
    # a board seen at b/a >= 0.25 covers >= 1.36 a^2 px, >= half of it bright (the rings, the blur)
    min_area = 0.68 * (1.0 - cfg.board_size_tol) ** 2 * a_pred * a_pred
    # bright regions: against the local mean over a window a few boards wide; when that gives no
    # candidate, above a few fixed levels between the ROI's median and the brightest around the
    # predicted centre (a light roof or bright ground next to the board joins it in the first; one of
    # the levels cuts them apart)
    q = int(reach)
    out: list[tuple[int, float, RingCandidate]] = []
    seen: list[tuple[int, int, int, int]] = []
    for level in (None, *cfg.board_levels):
        if out:
            break
        if level is None:
            bright = cv2.adaptiveThreshold(roi, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY,
                                           int(np.clip(4.0 * a_pred, 11, 255)) | 1, -c_eff)
        else:
            if level == cfg.board_levels[0]:
                core = roi[max(0, int(vc) - q):int(vc) + q + 1, max(0, int(uc) - q):int(uc) + q + 1]
                lo_l = _order_stat(roi[::2, ::2].ravel(), 0.5)
                hi_l = _order_stat(core.ravel(), 0.99) if core.size else lo_l
            if hi_l - lo_l < 2.0 * c_eff:
                break
            bright = cv2.threshold(roi, lo_l + level * (hi_l - lo_l), 255, cv2.THRESH_BINARY)[1]
        n, lab, st, _ = cv2.connectedComponentsWithStats(bright, connectivity=8)
        comps = []
        for i, (bx, by, bw, bh, area) in enumerate(st[1:].tolist(), start=1):
            side = max(bw, bh)
            if (not lo_side <= side <= hi_side or area < min_area
                    or bx == 0 or by == 0 or bx + bw == rw or by + bh == rh):
                continue
            d = math.hypot(bx + 0.5 * bw - uc, by + 0.5 * bh - vc)
            if d <= reach and not any(max(abs(bx - o[0]), abs(by - o[1]), abs(bw - o[2]), abs(bh - o[3])) <= 1
                                      for o in seen):
                comps.append((d, i, bx, by, bw, bh))
                seen.append((bx, by, bw, bh))      # the same region from another mask: fitted once
        comps.sort()
        for d, i, bx, by, bw, bh in comps[: 2 * cfg.board_max_cands]:
            e = _board_ellipse(roi, lab, i, (bx, by, bw, bh), c_eff, k_axes)
            if e is None:
                continue
            # full-resolution px, the board's edge bias removed
            cx, cy, ang = (e[0] + 0.5) * sx - 0.5 + x0, (e[1] + 0.5) * sy - 0.5 + y0, e[4]
            a = e[2] * s_w - BOARD_EDGE_BIAS_PX * r_out / hb
            b = e[3] * s_w - BOARD_EDGE_BIAS_PX * r_out / hb
            if not (abs(a / a_full - 1.0) <= cfg.board_size_tol and b >= 0.25 * a
                    and math.hypot(cx - u, cy - v) <= r_full + 2.0):
                continue
            if any(abs(cx - o.outer.cx) <= 1.0 and abs(cy - o.outer.cy) <= 1.0
                   and abs(a / o.outer.a - 1.0) <= 0.1 for _, _, o in out):
                continue                    # the same board from another mask
            ell = Ellipse(cx, cy, a, b, ang, 0.0, int(st[i, 4]))
            # the grey profile in the work image (the same ellipse there)
            ell_w = Ellipse((cx - x0 + 0.5) / sx - 0.5, (cy - y0 + 0.5) / sy - 0.5, a / s_w, b / s_w, ang,
                            0.0, 0)
            prof = _ring_profile(roi, ell_w, cfg.marker.ring_ratios, pol, hb / r_out, c_eff)
            nb = sum(prof)
            if not prof or not prof[0] or nb < max(cfg.min_rings, cfg.board_min_rings):
                continue
            out.append((nb, d, RingCandidate(ell, (), nb, 0.0, nb / len(spec.ring_diameters_m), ell)))
    out.sort(key=lambda t: (-t[0], t[1]))
    return [cd for _, _, cd in out[: cfg.board_max_cands]]


def _board_ellipse(roi: np.ndarray, lab: np.ndarray, i: int, box: tuple[int, int, int, int], c_eff: float,
                   k_axes: float) -> tuple[float, float, float, float, float] | None:
    """The outer ring's ellipse (cx, cy, a, b, angle_deg; ``roi`` px, the board's edge bias not yet
    removed) from bright component ``i`` of ``lab`` taken as the board, or None: the component's convex
    hull, re-thresholded at the midpoint between its white (90th percentile inside) and the
    surroundings (median of a 2 px band outside), filled again as a hull; its raster moments (+ 1/12
    px^2, the pixel's own extent) x ``k_axes``."""
    bx, by, bw, bh = box
    hh, ww = roi.shape
    wx0, wy0 = max(0, bx - 3), max(0, by - 3)
    wx1, wy1 = min(ww, bx + bw + 3), min(hh, by + bh + 3)
    win = roi[wy0:wy1, wx0:wx1]
    sub = (lab[by:by + bh, bx:bx + bw] == i).view(np.uint8)
    pts = cv2.findNonZero(sub)
    if pts is None or len(pts) < 6:
        return None
    hull = cv2.convexHull(pts + np.array([[bx - wx0, by - wy0]], np.int32))
    mask = np.zeros(win.shape, np.uint8)
    cv2.fillConvexPoly(mask, hull, 1)
    grown = cv2.dilate(mask, _K5)
    inside, outside = win[mask > 0], win[(grown > 0) & (mask == 0)]
    if inside.size < 6 or outside.size < 6:
        return None
    white = _order_stat(inside, 0.9)
    bg = _order_stat(outside, 0.5)
    if white - bg < 2.0 * c_eff:
        return None
    sel = ((win > 0.5 * (white + bg)) & (cv2.dilate(mask, _K3) > 0)).view(np.uint8)
    pts = cv2.findNonZero(sel)
    if pts is None or len(pts) < 6:
        return None
    mask[:] = 0
    cv2.fillConvexPoly(mask, cv2.convexHull(pts), 1)
    m = cv2.moments(mask, binaryImage=True)
    if m["m00"] < 6:
        return None
    cxx = m["mu20"] / m["m00"] + 1.0 / 12.0
    cyy = m["mu02"] / m["m00"] + 1.0 / 12.0
    cxy = m["mu11"] / m["m00"]
    tr, det = cxx + cyy, cxx * cyy - cxy * cxy
    disc = math.sqrt(max(0.0, 0.25 * tr * tr - det))
    l1, l2 = 0.5 * tr + disc, 0.5 * tr - disc
    if l2 <= 0.0:
        return None
    a = k_axes * math.sqrt(l1)
    b = k_axes * math.sqrt(l2)
    ang = 0.5 * math.degrees(math.atan2(2.0 * cxy, cxx - cyy)) % 180.0
    return m["m10"] / m["m00"] + wx0, m["m01"] / m["m00"] + wy0, a, b, ang


_K5 = np.ones((5, 5), np.uint8)


def _order_stat(x: np.ndarray, q: float) -> float:
    """The ``q`` quantile of ``x`` (non-empty) as its nearest order statistic (np.percentile's cost was
    most of the board fit's)."""
    k = min(x.size - 1, max(0, int(round(q * (x.size - 1)))))
    return float(np.partition(x, k)[k])


def _ring_profile(gray: np.ndarray, e: Ellipse, ratios: tuple[float, ...] | list[float],
                  pol: tuple[bool, ...], board_ratio: float, c_eff: float,
                  sector_deg: float = 35.0) -> tuple[bool, ...]:
    """How many of the marker's ring boundaries the grey levels across ellipse ``e`` (the outer ring)
    show with the right polarity: the pixels within ``sector_deg`` of its major axis (where the rings are
    widest in the image) binned by normalised radius into the bands between the boundaries (each band
    shrunk by half a pixel at both ends, for the blur), from the board's margin in; a boundary counts
    when the band inside it is darker (dark-inside boundaries) or lighter than the one outside by at
    least max(``c_eff``, 20 % of the bands' range)."""
    h, w = gray.shape
    big = board_ratio * 1.05
    t = math.radians(e.angle_deg)
    ct, st = math.cos(t), math.sin(t)
    ex, ey = big * math.hypot(e.a * ct, e.b * st) + 2.0, big * math.hypot(e.a * st, e.b * ct) + 2.0
    x0, x1 = max(0, int(e.cx - ex)), min(w, int(e.cx + ex) + 2)
    y0, y1 = max(0, int(e.cy - ey)), min(h, int(e.cy + ey) + 2)
    if x1 - x0 < 3 or y1 - y0 < 3:
        return ()
    dx = np.arange(x0, x1, dtype=np.float32)[None, :] - np.float32(e.cx)
    dy = np.arange(y0, y1, dtype=np.float32)[:, None] - np.float32(e.cy)
    pu = (dx * ct + dy * st) / e.a
    pv = (dy * ct - dx * st) / e.b
    rho = np.sqrt(pu * pu + pv * pv)
    sel = (np.abs(pu) >= math.cos(math.radians(sector_deg)) * rho) & (rho <= big)
    vals = gray[y0:y1, x0:x1][sel].astype(np.float32)
    rr = rho[sel]
    edges = [board_ratio, *[float(x) for x in ratios], 0.0]
    sh = 0.5 / e.a
    means: list[float] = []
    for k in range(len(edges) - 1):
        hi = edges[k] - sh
        lo = edges[k + 1] + (sh if k + 2 < len(edges) else 0.0)
        m = (rr < hi) & (rr >= lo)
        means.append(float(vals[m].mean()) if int(m.sum()) >= 2 else math.nan)
    fin = [x for x in means if math.isfinite(x)]
    if len(fin) < 2:
        return ()
    need = max(float(c_eff), 0.2 * (max(fin) - min(fin)))
    out: list[bool] = []
    for k in range(min(len(pol), len(means) - 1)):
        out_m, in_m = means[k], means[k + 1]
        out.append(math.isfinite(out_m) and math.isfinite(in_m)
                   and ((out_m - in_m) if pol[k] else (in_m - out_m)) >= need)
    return tuple(out)


def _rescaled(cd: RingCandidate, sx: float, sy: float, x0: float, y0: float) -> RingCandidate:
    """A candidate found in an image resized by 1/(sx, sy) (pixel-centre convention) from offset
    (x0, y0), in full-resolution coordinates. The members keep their work-image geometry."""
    s = 0.5 * (sx + sy)

    def sc(o: Ellipse) -> Ellipse:
        return Ellipse((o.cx + 0.5) * sx - 0.5 + x0, (o.cy + 0.5) * sy - 0.5 + y0, o.a * s, o.b * s,
                       o.angle_deg, o.residual, o.n_points, o.dark_inside)
    return RingCandidate(sc(cd.outer), cd.members, cd.rings_matched, cd.ratio_error, cd.score,
                         sc(cd.anchor) if cd.anchor is not None else None)


def _nms(cands: list[RingCandidate]) -> list[RingCandidate]:
    """Best-first; drop candidates centred inside a better candidate's outer ring at a similar size."""
    cands = sorted(cands, key=lambda c_: (-c_.rings_matched, -c_.score))
    keep: list[RingCandidate] = []
    for cd in cands:
        o = cd.outer
        dup = False
        for k in keep:
            ko = k.outer
            if (o.cx - ko.cx) ** 2 + (o.cy - ko.cy) ** 2 < (0.5 * max(ko.b, o.b)) ** 2 \
                    and 0.6 < o.a / ko.a < 1.66:
                dup = True
                break
        if not dup:
            keep.append(cd)
    return keep


# -------------------------------------------------------------------------------------- far stage

def _far_roi(shape: tuple[int, ...], cfg: DetectorConfig, prior: TrackPrior | None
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
    ``far_min_side_px``-``far_max_side_px`` (``_far_side``: from the prior's predicted marker size)."""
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


def _far_side(cfg: DetectorConfig, prior: TrackPrior | None) -> tuple[float, float] | None:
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


# --------------------------------------------------------------------------------------- detector

class MarkerDetector:
    """Holds the configuration and the CNN; ``detect`` is a pure function of (image, prior)."""

    def __init__(self, config: DetectorConfig | None = None, verifier: Verifier | None = None) -> None:
        self.config = config or DetectorConfig()
        self._verifier = verifier
        self._pol = ring_polarities(len(self.config.marker.ring_diameters_m), self.config.marker.outer_color)

    @property
    def verifier(self) -> Verifier:
        if self._verifier is None:
            self._verifier = default_verifier()
        return self._verifier

    def detect(self, image: Any, prior: TrackPrior | None = None, *, verify: bool | None = None
               ) -> list[Detection]:
        cfg = self.config
        do_verify = cfg.verify if verify is None else verify
        gray = to_gray(image)
        if gray is None:
            return []
        look_near = prior is None or prior.near
        retry = do_verify and look_near and bool(cfg.retry_settings)
        groups: list[tuple[float, float, float]] | None = [] if retry else None
        c_eff = contrast_margin(gray, cfg) if look_near else float(cfg.c)
        masks: list[np.ndarray] = []
        lazy = do_verify and cfg.pyramid_lazy
        cands, where = (_near_candidates(gray, cfg, prior, self._pol, groups, c_eff, pyramid=not lazy,
                                         masks=masks) if look_near else ([], ""))
        near: list[Detection] = []
        if cands:
            if do_verify:
                near = self._verified(gray, cands[: cfg.max_verify])
            else:
                near = [_near_det(cd, cd.score, False, None) for cd in cands]
        found = any(d.verified for d in near) if do_verify else bool(near)
        if cfg.board and look_near and not found:
            # a small marker (the rings merged on the minor axis) with a size prior: its white board
            board = _board_candidates(gray, cfg, prior, c_eff, self._pol)
            if board:
                near += (self._verified(gray, board) if do_verify
                         else [_near_det(cd, cd.score, False, None) for cd in board])
                found = any(d.verified for d in near) if do_verify else bool(near)
        if lazy and where == "full" and not found:
            # the half-resolution pass (big markers) only when the full resolution verified nothing
            big = _pyramid_candidates(gray, replace(cfg, c=c_eff), self._pol, masks[1] if masks else None)
            big = _nms(cands + big)
            big = [cd for cd in big if not any(cd is k for k in cands)]
            if big:
                near += self._verified(gray, big[: cfg.max_verify])
                found = any(d.verified for d in near)
            cands = cands + big
        if retry and not found:
            seeds = [(c.outer.cx, c.outer.cy, c.outer.a) for c in cands] + (groups or [])
            near += self._second_look(gray, prior, seeds, c_eff, masks[0] if masks else None)
            found = any(d.verified for d in near)
        near.sort(key=lambda d: (not d.verified, -d.score))
        far: list[Detection] = []
        if cfg.far and not found:
            far = far_candidates(gray, cfg, _far_roi(gray.shape, cfg, prior), _far_side(cfg, prior))
        return near + far


    def _verified(self, gray: np.ndarray, cands: list[RingCandidate]) -> list[Detection]:
        """CNN check of ``cands`` (one batch): the accepted ones (and the rejected, with keep_rejected)."""
        cfg = self.config
        ver = self.verifier
        thr = ver.threshold if cfg.threshold is None else cfg.threshold
        patches = [ver.crop(gray, (c.outer.cx, c.outer.cy), (c.outer.a, c.outer.b), c.outer.angle_deg)
                   for c in cands]
        out = []
        for cd, p in zip(cands, ver.probs(np.stack(patches))):
            ok = bool(p >= thr)
            if ok or cfg.keep_rejected:
                out.append(_near_det(cd, float(p) if ok else cd.score, ok, float(p)))
        return out

    def _second_look(self, gray: np.ndarray, prior: TrackPrior | None,
                     seeds: list[tuple[float, float, float]], c_eff: float,
                     mask: np.ndarray | None = None) -> list[Detection]:
        """Nothing verified: look again around the concentric structures the first pass found (its
        unverified candidates and its unmatched concentric groups), in a small window each, with other
        threshold settings (``retry_settings``). A marker at 15-30 m (outer semi-axis 10-20 px, rings
        2-4 px wide) can lose a ring boundary to motion blur, dim light or a threshold window that
        bridges two rings, or have its outer ring joined to an occluder or the roof edge in the full
        frame; a window around it cuts those joins. Stops at the first verified marker."""
        cfg = self.config
        h, w = gray.shape
        a_pred = max(prior.outer_axes_px) if prior is not None and prior.outer_axes_px is not None else None
        if a_pred is not None and a_pred > cfg.retry_max_pred_px:
            return []
        picked: list[tuple[float, float, float]] = []
        for x, y, a in sorted(seeds, key=lambda sd: -sd[2]):
            if not (math.isfinite(x) and math.isfinite(y)
                    and cfg.min_outer_axis_px <= a <= cfg.retry_max_axis_px):
                continue
            if a_pred is not None and not 0.5 * a_pred <= a <= 2.5 * a_pred:
                continue
            if any(math.hypot(x - px, y - py) < 0.5 * max(a, pa) for px, py, pa in picked):
                continue
            picked.append((x, y, a))
            if len(picked) >= cfg.retry_max_seeds:
                break
        out: list[Detection] = []
        ratios = cfg.marker.ring_ratios
        for x, y, a in picked:
            half = int(2.0 * a + 8.0)
            x0, y0 = max(0, int(x) - half), max(0, int(y) - half)
            x1, y1 = min(w, int(x) + half + 1), min(h, int(y) + half + 1)
            if x1 - x0 < 16 or y1 - y0 < 16:
                continue
            roi = gray[y0:y1, x0:x1]
            near_w = (x - x0, y - y0, cfg.retry_near_frac * a + 4.0) if cfg.retry_near_frac > 0 else None
            m_roi = np.ascontiguousarray(mask[y0:y1, x0:x1]) if mask is not None and cfg.retry_gate else None
            found: list[RingCandidate] = []
            for block, c_mult in cfg.retry_settings:
                c = max(cfg.c_min, c_eff * c_mult)
                # every ring boundary (or a quarter-or-more arc of it) has its bounding box around the
                # centre: contours away from it are texture, not worth a fit
                cs = find_ring_candidates(roi, ratios, self._pol, block=block, c=c,
                                          min_axis=cfg.min_outer_axis_px * 0.3, max_axis=2.0 * a + 4.0,
                                          min_matched=cfg.min_rings, offset=(float(x0), float(y0)),
                                          near=near_w, mask=m_roi)
                found += [cd for cd in cs if cd.outer.a >= cfg.min_outer_axis_px
                          and math.hypot(cd.outer.cx - x, cd.outer.cy - y) <= 0.5 * a + 3.0
                          and (a_pred is None or 0.5 * a_pred <= cd.outer.a <= 2.0 * a_pred)]
            if not found:
                continue
            dets = self._verified(gray, _nms(found)[:3])
            out += dets
            if any(d.verified for d in dets):
                break
        return out


def _near_det(cd: RingCandidate, score: float, verified: bool, prob: float | None) -> Detection:
    o, k = cd.outer, cd.anchor
    conic = (k.cx, k.cy, k.a, k.b, k.angle_deg) if k is not None else None
    return Detection("near", (o.cx, o.cy), (o.a, o.b), o.angle_deg, score, verified, prob, cd.rings_matched,
                     conic)


@lru_cache(maxsize=1)
def _default_detector() -> MarkerDetector:
    return MarkerDetector()


def detect(image: Any, prior: TrackPrior | None = None, *, verify: bool = True,
           config: DetectorConfig | None = None) -> list[Detection]:
    """Detect the landing platform in one image (see the module docstring)."""
    det = _default_detector() if config is None else MarkerDetector(config)
    return det.detect(image, prior, verify=verify)


# --------------------------------------------------------------------------------------------- CLI

def format_detection(d: Detection) -> str:
    prob = "-" if d.prob is None else f"{d.prob:.3f}"
    return (f"{d.stage:4s} centre=({d.center_px[0]:.1f}, {d.center_px[1]:.1f}) px "
            f"axes=({d.axes_px[0]:.1f}, {d.axes_px[1]:.1f}) px angle={d.angle_deg:.1f} deg "
            f"score={d.score:.3f} verified={'yes' if d.verified else 'no'} prob={prob}")


def detect_files(paths: Iterable[str], json: bool = False, *, verify: bool = True,
                 out: TextIO | None = None, err: TextIO | None = None) -> int:
    """``companion detect IMAGE... [--json]``: detect in each file, print the detections.

    Text: one ``<path>: N detection(s)`` line per file, then one line per detection. JSON: one object
    ``{"path", "detections": [...]}`` or ``{"path", "error"}`` per file, as a list. A missing or
    unreadable file is reported (stderr in text mode) and skipped; the exit code is 1 if any file
    failed, 2 if the verifier model is unavailable, else 0."""
    from companion.vision.verifier import VerifierUnavailable

    out = out or sys.stdout
    err = err or sys.stderr
    rc = 0
    results: list[dict[str, Any]] = []
    det = _default_detector()
    for p in paths:
        try:
            img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        except cv2.error:           # e.g. a header claiming more pixels than CV_IO_MAX_IMAGE_PIXELS
            img = None
        if img is None:
            msg = "cannot read image (missing, unreadable or not an image)"
            rc = max(rc, 1)
            if json:
                results.append({"path": str(p), "error": msg})
            else:
                print(f"{p}: error: {msg}", file=err)
            continue
        try:
            dets = det.detect(img, None, verify=verify)
        except VerifierUnavailable as e:
            print(f"error: {e}", file=err)
            return 2
        if json:
            results.append({"path": str(p), "width": int(img.shape[1]), "height": int(img.shape[0]),
                            "detections": [d.to_dict() for d in dets]})
        else:
            print(f"{p}: {len(dets)} detection(s)", file=out)
            for d in dets:
                print("  " + format_detection(d), file=out)
    if json:
        print(_json.dumps(results, indent=2), file=out)
    return rc

