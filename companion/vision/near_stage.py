"""The detector's near stage: the marker resolved, its rings found by ellipse fitting (``ellipse``).

``near_candidates`` searches the region of interest the tracker's ``TrackPrior`` predicts first (at a
reduced resolution when the marker is known to be big) and the full frame when that finds nothing. The
full-frame search looks only where the frame has strong edges (``activity_mask``: the printed rings'
black/white edges; the ground texture's thousands of low-contrast specks are never traced or fitted),
and a half-resolution pass (``pyramid_candidates``) finds big markers whose thick rings defeat a small
threshold window. ``nms`` keeps the best of overlapping candidates; ``rescaled`` maps a candidate found
in a work image back to full-resolution pixels.
"""

from __future__ import annotations

import math
from dataclasses import replace

import cv2
import numpy as np

from companion.vision.detection import DetectorConfig, TrackPrior
from companion.vision.ellipse import Ellipse, RingCandidate, find_ring_candidates

_K3 = np.ones((3, 3), np.uint8)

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
    percentile (adapts to the frame's texture and exposure: the marker's edges are >= 2.8x it on every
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


def near_candidates(gray: np.ndarray, cfg: DetectorConfig, prior: TrackPrior | None,
                    pol: tuple[bool, ...], groups: list[tuple[float, float, float]] | None = None,
                    c_eff: float | None = None, pyramid: bool = True,
                    masks: list[np.ndarray] | None = None) -> tuple[list[RingCandidate], str]:
    """Candidates from the prior's ROI when it has any, else from the full frame; (cands, where) with
    where "roi", "scaled" (a known big marker, the frame at reduced resolution) or "full".
    ``groups`` receives the concentric groups that matched no ring set (``find_ring_candidates``);
    ``pyramid=False``: the full-frame search skips its half-resolution pass (``pyramid_candidates``,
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
                roi, sx, sy = work_scaled(roi, a_pred, cfg)
                a_w = a_pred / sx
                block = int(np.clip(0.5 * a_w, 11, 61)) | 1
                lo, hi = max(cfg.min_outer_axis_px * 0.3, 0.1 * a_w), 2.0 * a_w
                # every ring of the marker surrounds its centre: contours away from the search disc are
                # texture, not worth a fit
                near_w = ((u - x0 + 0.5) / sx - 0.5, (v - y0 + 0.5) / sy - 0.5, (r + 2.0) / sx)
                cands = find_ring_candidates(roi, ratios, pol, block=block, c=cfg.c, min_axis=lo, max_axis=hi,
                                             min_matched=cfg.min_rings, near=near_w)
                cands = [rescaled(cd, sx, sy, x0, y0) for cd in cands]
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
            cands = [rescaled(cd, sx, sy, 0, 0) for cd in cands]
            return nms([cd for cd in cands if 0.5 * a_pred <= cd.outer.a <= 2.0 * a_pred]), "scaled"
    m_full, m_half = activity_mask(gray, cfg) if cfg.gate else (None, None)
    if masks is not None and m_full is not None and m_half is not None:
        masks += [m_full, m_half]
    cands = find_ring_candidates(gray, ratios, pol, block=cfg.block, c=cfg.c,
                                 min_axis=cfg.min_outer_axis_px * 0.3, min_matched=cfg.min_rings,
                                 groups_out=groups, mask=m_full)
    cands = [cd for cd in cands if cd.outer.a >= cfg.min_outer_axis_px]
    if pyramid:
        cands += pyramid_candidates(gray, cfg, pol, m_half)
    return nms(cands), "full"


def work_scaled(roi: np.ndarray, a_px: float, cfg: DetectorConfig) -> tuple[np.ndarray, float, float]:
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
    factor first (OpenCV's fast box average, several times cheaper than a non-integer INTER_AREA of a
    frame-sized ROI), then the remaining factor (< 2) on the small image; the few rows and columns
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


def pyramid_candidates(gray: np.ndarray, cfg: DetectorConfig, pol: tuple[bool, ...],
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
    return [rescaled(cd, 2.0, 2.0, 0, 0) for cd in big if cd.outer.a * 2.0 >= cfg.pyramid_above_px]


def rescaled(cd: RingCandidate, sx: float, sy: float, x0: float, y0: float) -> RingCandidate:
    """A candidate found in an image resized by 1/(sx, sy) (pixel-centre convention) from offset
    (x0, y0), in full-resolution coordinates. The members keep their work-image geometry."""
    s = 0.5 * (sx + sy)

    def sc(o: Ellipse) -> Ellipse:
        return Ellipse((o.cx + 0.5) * sx - 0.5 + x0, (o.cy + 0.5) * sy - 0.5 + y0, o.a * s, o.b * s,
                       o.angle_deg, o.residual, o.n_points, o.dark_inside)
    return RingCandidate(sc(cd.outer), cd.members, cd.rings_matched, cd.ratio_error, cd.score,
                         sc(cd.anchor) if cd.anchor is not None else None)


def nms(cands: list[RingCandidate]) -> list[RingCandidate]:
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

