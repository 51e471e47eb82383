"""The detector's board stage: a marker too far off for its rings, found by its white board.

The board (a square of side ``board_size_m`` around the rings) seen from far off is a parallelogram
(the view of a 1.4 m board is affine to a fraction of a percent beyond ~10 m), whose second moments are
the affine image of a square's, which are isotropic: they are the rings' ellipse up to a known scale
(outer semi-axes = sqrt(3) r_outer / (board side / 2) x the board's standard deviations along its
principal axes). Its edge against the roof is a strong step on every side even where the rings are
thinner than a pixel (the minor axis of an oblique view at 25-40 m), so the ellipse comes out to ~0.3 px
in the centre and a few % in size, which the CNN then verifies as it does any ring fit.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from companion.vision.detection import DetectorConfig, TrackPrior
from companion.vision.ellipse import Ellipse, RingCandidate
from companion.vision.near_stage import work_scaled

_K3 = np.ones((3, 3), np.uint8)
_K5 = np.ones((5, 5), np.uint8)

# The bright region comes out this much beyond the board's edge on every side (px; the renderer's
# anti-aliased board outline and the blur, on its views at 12-40 m, 0-78 deg off nadir, with the
# threshold at the midpoint between the board's white and the roof around it):
BOARD_EDGE_BIAS_PX = 1.05


def board_candidates(gray: np.ndarray, cfg: DetectorConfig, prior: TrackPrior | None, c_eff: float,
                     pol: tuple[bool, ...]) -> list[RingCandidate]:
    """Marker candidates from the white board in the prior's ROI (``near_candidates``' window), for a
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
    roi, sx, sy = work_scaled(roi, a_full, cfg)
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


def _order_stat(x: np.ndarray, q: float) -> float:
    """The ``q`` quantile of ``x`` (non-empty) as its nearest order statistic (np.percentile's cost would
    dominate the board fit)."""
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

