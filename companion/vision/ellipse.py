"""Fast ellipse detection for the concentric-ring marker (the near stage's geometric part).

Pipeline, all on one uint8 grayscale image (or a region of interest):

1. ``binarize``: dark-against-local-mean adaptive threshold (a box filter, O(1) per pixel), so lighting
   gradients and exposure do not matter; every ring boundary becomes a region boundary.
2. ``contour_ellipses``: ``cv2.findContours`` (all contours, holes included) -> ``cv2.fitEllipse`` on
   every contour with enough points and a plausible size -> keep fits whose points lie on the ellipse
   (normalised radial residual). A contour that is two concentric boundaries joined together (the outer
   black ring is a "C" because of the orientation notch) is split by normalised radius and refitted.
3. ``group_concentric``: ellipses with (nearly) the same centre, axis ratio and orientation are one
   group; duplicates (the same boundary found twice) are merged.
4. ``match_rings``: a group's semi-major axes are matched to the marker's ring ratios under one unknown
   scale; the best scale explains the most boundaries. The result is a ``RingCandidate`` carrying the
   predicted OUTER ellipse (even when the outer boundary itself was not found) and a geometric score.

Pure functions of arrays; no state. Angles in degrees, image coordinates (u right, v down), axes are
SEMI-axes in pixels.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

# A hole's contour (light inside) runs on the dark pixels AROUND it, and the adaptive threshold's dark
# side grows into the blurred edge, so a hole's fitted semi-axes come out this much too long (px); the
# dark-inside boundaries come out unbiased (measured on the SITL renderer's marker views at 3-30 m, sharp
# and blurred: holes +0.80..0.88 px, dark -0.14..+0.08 px).
HOLE_AXIS_BIAS_PX = 0.85


@dataclass(frozen=True, slots=True)
class Ellipse:
    cx: float
    cy: float
    a: float            # semi-major axis, px
    b: float            # semi-minor axis, px
    angle_deg: float    # direction of the major axis, degrees in [0, 180)
    residual: float     # rms of (normalised radius - 1) over the contour points
    n_points: int
    dark_inside: bool = True   # an outer boundary of a dark region (False: a hole, light inside)

    @property
    def ratio(self) -> float:
        return self.b / self.a if self.a > 0 else 0.0


@dataclass(frozen=True, slots=True)
class RingCandidate:
    outer: Ellipse              # the predicted outer-ring ellipse
    members: tuple[Ellipse, ...]
    rings_matched: int          # how many marker boundaries were found
    ratio_error: float          # mean relative error of the matched boundaries
    score: float                # geometric score in [0, 1]
    anchor: Ellipse | None = None   # the largest matched boundary as fitted (its conic, for the centre)


def binarize(gray: np.ndarray, block: int, c: float) -> np.ndarray:
    """255 where the pixel is darker than its local mean by more than ``c`` grey levels."""
    block = max(3, int(block) | 1)
    return cv2.adaptiveThreshold(gray, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, block, c)


_Params = tuple[float, float, float, float, float]      # cx, cy, a >= b, angle_deg in [0, 180)


def _fit_params(pts: np.ndarray) -> _Params | None:
    """``cv2.fitEllipse`` of Nx2 float points as (cx, cy, a, b, angle_deg), a the major semi-axis;
    None when degenerate."""
    if len(pts) < 6:
        return None
    try:
        (cx, cy), (w, h), ang = cv2.fitEllipse(pts.astype(np.float32))
    except cv2.error:
        return None
    if not (math.isfinite(cx) and math.isfinite(cy) and math.isfinite(w) and math.isfinite(h)):
        return None
    if w < 1e-3 or h < 1e-3:
        return None
    a, b = w / 2.0, h / 2.0
    if b > a:                       # OpenCV: width along `ang`; make `a` the major axis
        a, b = b, a
        ang += 90.0
    ang = ang % 180.0
    return float(cx), float(cy), float(a), float(b), float(ang)


def _fit(pts: np.ndarray, dark_inside: bool = True) -> Ellipse | None:
    """Fit an ellipse to Nx2 float points; None when degenerate."""
    p = _fit_params(pts)
    if p is None:
        return None
    rho = _norm_radius(pts, *p)
    res = float(np.sqrt(np.mean((rho - 1.0) ** 2)))
    return Ellipse(p[0], p[1], p[2], p[3], p[4], res, len(pts), dark_inside)


def _batch_residuals(pts: Sequence[np.ndarray], params: Sequence[_Params]
                     ) -> tuple[list[float], list[np.ndarray]]:
    """``_fit``'s residual and normalised radii of many (points, fitted ellipse) pairs in one vectorised
    pass (the per-fit numpy overhead was most of the contour stage's cost)."""
    if not pts:
        return [], []
    lens = np.fromiter((len(q) for q in pts), np.int64, len(pts))
    par = np.asarray(params, np.float64)
    t = np.radians(par[:, 4])
    rep = np.repeat(np.arange(len(pts)), lens)
    allp = np.concatenate(pts, axis=0)
    ct, st = np.cos(t)[rep], np.sin(t)[rep]
    dx = allp[:, 0] - par[rep, 0]
    dy = allp[:, 1] - par[rep, 1]
    x = (dx * ct + dy * st) / par[rep, 2]
    y = (-dx * st + dy * ct) / par[rep, 3]
    rho = np.sqrt(x * x + y * y)
    ends = np.cumsum(lens)
    starts = ends - lens
    res = np.sqrt(np.add.reduceat((rho - 1.0) ** 2, starts) / lens)
    return res.tolist(), [rho[a:b] for a, b in zip(starts.tolist(), ends.tolist())]


def _norm_radius(pts: np.ndarray, cx: float, cy: float, a: float, b: float, ang: float) -> np.ndarray:
    t = math.radians(ang)
    ct, st = math.cos(t), math.sin(t)
    dx = pts[:, 0] - cx
    dy = pts[:, 1] - cy
    x = (dx * ct + dy * st) / a
    y = (-dx * st + dy * ct) / b
    return np.sqrt(x * x + y * y)


def _ok(e: Ellipse, max_res: float, min_ratio: float) -> bool:
    # pixel quantisation alone gives ~0.5 px / a of residual: allow for it on small ellipses
    return e.residual <= max_res + 0.6 / max(e.b, 1.0) and e.ratio >= min_ratio


def _polarity(binary: np.ndarray, pts: np.ndarray, e: Ellipse, ox: float, oy: float) -> bool:
    """Whether the dark side of the boundary ``pts`` faces the ellipse centre (vote of a few samples
    1.5 px inwards of the arc)."""
    h, w = binary.shape
    idx = _vote_index(len(pts))
    p = pts[idx]
    d = np.array([e.cx, e.cy]) - p
    nrm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-6)
    q = p + 1.5 * d / nrm[:, None]
    q -= (ox, oy)
    uv = np.round(q).astype(int)               # (u, v) per sample, clipped to the image below
    np.clip(uv, 0, (w - 1, h - 1), out=uv)
    return bool(np.count_nonzero(binary[uv[:, 1], uv[:, 0]]) * 2 > len(idx))


@lru_cache(maxsize=512)
def _vote_index(n: int) -> np.ndarray:
    return np.linspace(0, n - 1, 7).astype(int)


def _corners(pts: np.ndarray, k: int = 3, turn_deg: float = 50.0) -> np.ndarray:
    """Indices of sharp turns of a closed pixel contour (tangents k points before/after)."""
    fwd = np.roll(pts, -k, axis=0) - pts
    bwd = pts - np.roll(pts, k, axis=0)
    a1 = np.arctan2(bwd[:, 1], bwd[:, 0])
    a2 = np.arctan2(fwd[:, 1], fwd[:, 0])
    turn = np.abs((a2 - a1 + np.pi) % (2 * np.pi) - np.pi)
    sharp = turn > math.radians(turn_deg)
    if not sharp.any():
        return np.zeros(0, int)
    # one index per run of sharp points (its middle)
    d = np.diff(sharp.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1)
    return ((starts + ends - 1) // 2).astype(int)


def _corners_batch(contours: Sequence[np.ndarray], k: int = 3, turn_deg: float = 50.0
                   ) -> list[np.ndarray]:
    """``_corners`` of many closed contours at once (one vectorised pass)."""
    lens = np.array([len(c) for c in contours])
    starts = np.concatenate(([0], np.cumsum(lens)[:-1]))
    pts = np.concatenate(contours, axis=0)
    n_rep = np.repeat(lens, lens)
    s_rep = np.repeat(starts, lens)
    local = np.arange(len(pts)) - s_rep
    fwd = pts[s_rep + (local + k) % n_rep] - pts
    bwd = pts - pts[s_rep + (local - k) % n_rep]
    a1 = np.arctan2(bwd[:, 1], bwd[:, 0])
    a2 = np.arctan2(fwd[:, 1], fwd[:, 0])
    turn = np.abs((a2 - a1 + np.pi) % (2 * np.pi) - np.pi)
    sharp = turn > math.radians(turn_deg)
    # run starts/ends: a sharp point whose predecessor/successor (within its contour) is not sharp
    prev = np.empty_like(sharp)
    prev[0] = False
    prev[1:] = sharp[:-1]
    prev[local == 0] = False
    nxt = np.empty_like(sharp)
    nxt[-1] = False
    nxt[:-1] = sharp[1:]
    nxt[local == n_rep - 1] = False
    b = np.flatnonzero(sharp & ~prev)
    e = np.flatnonzero(sharp & ~nxt)
    mids = (b + e) // 2                          # runs never cross contours (prev/next reset there)
    owner = np.searchsorted(starts, mids, side="right") - 1
    loc = mids - starts[owner]
    ends = np.cumsum(np.bincount(owner, minlength=len(contours))).tolist()
    return [loc[a:z] for a, z in zip([0, *ends[:-1]], ends)]


def contour_ellipses(binary: np.ndarray, *, min_points: int = 8, min_axis: float = 2.0,
                     max_axis: float = 1e9, max_residual: float = 0.06, min_ratio: float = 0.25,
                     offset: tuple[float, float] = (0.0, 0.0), max_contours: int = 4000,
                     arcs: bool = True, min_arc_points: int = 12, min_arc_coverage: float = 0.18,
                     near: tuple[float, float, float] | None = None) -> list[Ellipse]:
    """Well-fitting ellipses of the contours (outer boundaries and holes) of a binary image.

    A closed contour that is not an ellipse is cut into smooth arcs at its sharp corners (a ring cut
    by an occluder, the notched outer ring joined to its inner edge) and each arc long enough is
    fitted on its own; an arc's polarity is read from the binary image on its inner side.

    ``near`` (u, v, r), in ``binary``'s own pixels: only contours whose bounding box comes within r of
    (u, v) are fitted (a tracked marker's rings surround its predicted centre; the ground texture's many
    small contours elsewhere in the ROI cost a fit each)."""
    # two-level hierarchy: top level = outer boundaries of dark regions, second level = their holes
    contours, hier = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hier is None:
        return []
    parents = hier[0, :, 3]
    out: list[Ellipse] = []
    ox, oy = offset
    min_extent = 2.0 * min_axis
    count = 0
    arc_work: list[np.ndarray] = []

    def accept(e: Ellipse | None) -> bool:
        if e is None or not _ok(e, max_residual, min_ratio) or not (min_axis <= e.b and e.a <= max_axis):
            return False
        out.append(e)
        return True

    # pass 1: the cheap per-contour tests, and the fit of every closed-looking contour (its residual is
    # computed for all of them at once below); the decisions then follow contour order
    lens = [len(cnt) for cnt in contours]
    work: list[tuple[int, np.ndarray, bool, bool, int, int, int]] = []   # (idx, pts, dark, closed, n, w, h)
    fit_pts: list[np.ndarray] = []
    fit_par: list[_Params] = []
    for idx in [i for i, n in enumerate(lens) if n >= min_points]:
        cnt = contours[idx]
        n = lens[idx]
        bx, by, w, h = cv2.boundingRect(cnt)
        if max(w, h) < min_extent:
            continue
        if near is not None:
            du = max(bx - near[0], 0.0, near[0] - (bx + w))
            dv = max(by - near[1], 0.0, near[1] - (by + h))
            if du * du + dv * dv > near[2] * near[2]:
                continue
        count += 1
        if count > max_contours:
            break
        closed_like = 1.2 * (w + h) <= n <= 4.0 * (w + h) + 20 and min(w, h) <= 2.1 * max_axis
        pts = cnt.reshape(-1, 2).astype(np.float64)
        closed = closed_like and cv2.contourArea(cnt) >= 0.4 * w * h
        if closed:
            pts_o = pts + (ox, oy)
            par = _fit_params(pts_o)
            if par is None:
                continue
            fit_pts.append(pts_o)
            fit_par.append(par)
        work.append((idx, pts, bool(parents[idx] < 0), closed, n, w, h))
    res_all, rho_all = _batch_residuals(fit_pts, fit_par)
    k = 0
    for _idx, pts, dark, closed, n, w, h in work:
        if closed:
            pts_o, par, res, rho = fit_pts[k], fit_par[k], res_all[k], rho_all[k]
            k += 1
            e = Ellipse(par[0], par[1], par[2], par[3], par[4], res, n, dark)
            if accept(e):
                continue
            # two concentric boundaries joined by a gap (the notched outer ring): split by radius
            if n >= 24 and e.residual < 0.3:
                # the outer part of a "C" region boundary has the region inside, the inner part not
                got = False
                for sel, pol in ((rho >= 1.0, dark), (rho < 1.0, not dark)):
                    if sel.sum() >= 12:
                        got |= accept(_fit(pts_o[sel], pol))
                if got:
                    continue
        if not arcs or n < min_arc_points + 4 or max(w, h) < 8 or n > 3.0 * (w + h) + 20:
            continue
        arc_work.append(pts)
    if not arc_work:
        return out
    seg_pts: list[np.ndarray] = []
    seg_par: list[_Params] = []
    for pts, cut in zip(arc_work, _corners_batch(arc_work)):
        n = len(pts)
        if len(cut) < 1:
            continue
        bounds = list(cut) + [cut[0] + n]
        for i0, i1 in zip(bounds[:-1], bounds[1:]):
            if i1 - i0 < min_arc_points:
                continue
            seg = np.take(pts, np.arange(i0 + 1, i1), axis=0, mode="wrap") + (ox, oy)
            par = _fit_params(seg)
            if par is None or par[2] > max_axis or par[3] < min_axis:
                continue
            if len(seg) < min_arc_coverage * math.pi * (par[2] + par[3]):
                continue
            span = float(np.max(np.ptp(seg, axis=0)))
            if par[2] > 1.2 * span:             # a flat arc extrapolated to a huge ellipse
                continue
            seg_pts.append(seg)
            seg_par.append(par)
    for seg, par, res in zip(seg_pts, seg_par, _batch_residuals(seg_pts, seg_par)[0]):
        e = Ellipse(par[0], par[1], par[2], par[3], par[4], res, len(seg))
        if not _ok(e, max_residual, min_ratio):
            continue
        out.append(Ellipse(e.cx, e.cy, e.a, e.b, e.angle_deg, e.residual, e.n_points,
                           _polarity(binary, seg, e, ox, oy)))
    return out


def group_concentric(ellipses: Sequence[Ellipse], *, center_tol_frac: float = 0.08,
                     center_tol_px: float = 1.5, ratio_tol: float = 0.12,
                     angle_tol_deg: float = 15.0, dup_tol: float = 0.035) -> list[list[Ellipse]]:
    """Groups of concentric, similar-shaped ellipses, each sorted by decreasing size, duplicates merged.

    Perspective shifts the image centres of concentric circles slightly apart (towards the vanishing
    line), hence a tolerance proportional to the size. Orientation is compared only on clearly
    eccentric ellipses (a near-circle's angle is noise)."""
    order = sorted(ellipses, key=lambda e: -e.a)
    groups: list[list[Ellipse]] = []
    cell = 32.0
    grid: dict[tuple[int, int], list[int]] = {}
    for e in order:
        placed = False
        gx, gy = int(e.cx // cell), int(e.cy // cell)
        near = [gi for dx in (-1, 0, 1) for dy in (-1, 0, 1) for gi in grid.get((gx + dx, gy + dy), ())]
        for gi in sorted(near):
            g = groups[gi]
            anchor = g[0]
            tol = center_tol_px + center_tol_frac * anchor.a
            if (e.cx - anchor.cx) ** 2 + (e.cy - anchor.cy) ** 2 > tol * tol:
                continue
            if abs(e.ratio - anchor.ratio) > ratio_tol + 1.0 / max(e.b, 1.0):
                continue
            if anchor.ratio < 0.85 and e.ratio < 0.9:
                d = abs(e.angle_deg - anchor.angle_deg) % 180.0
                if min(d, 180.0 - d) > angle_tol_deg:
                    continue
            if any(e.dark_inside == m.dark_inside and abs(e.a - m.a) <= dup_tol * m.a + 0.5 for m in g):
                placed = True               # the same boundary seen twice: keep the first (larger-set)
                break
            g.append(e)
            placed = True
            break
        if not placed:
            grid.setdefault((gx, gy), []).append(len(groups))
            groups.append([e])
    return groups


def ring_polarities(n_rings: int, outer_color: str = "black") -> tuple[bool, ...]:
    """Whether each ring boundary (outermost first) has dark inside: rings alternate from the outer colour."""
    first_dark = outer_color == "black"
    return tuple((k % 2 == 0) == first_dark for k in range(n_rings))


def match_rings(group: Sequence[Ellipse], ring_ratios: Sequence[float],
                polarities: Sequence[bool] | None = None, *, tol: float = 0.05, tol_px: float = 1.2,
                min_matched: int = 2, hole_bias_px: float | None = None) -> RingCandidate | None:
    """Explain a concentric group as the marker's rings under one scale (the outer semi-major axis).

    Every (member, ring) pair of equal polarity proposes a scale; the scale explaining the most members
    (each ring used once, polarity respected) with the smallest error wins. Unexplained members INSIDE
    the predicted outer ring contradict the model and lower the score; those outside (the board edge,
    the threshold's halo, the roof) do not."""
    if hole_bias_px is None:
        hole_bias_px = HOLE_AXIS_BIAS_PX
    if len(group) < min_matched:
        return None
    ratios = np.asarray(ring_ratios, np.float64)
    pol = tuple(polarities) if polarities is not None else ring_polarities(len(ratios))
    axes = np.array([e.a for e in group], np.float64)
    # the search in plain floats (the groups are a few members: numpy's per-call overhead dominated);
    # the same IEEE arithmetic, ties to the first ring as argmin
    ax_l = [float(e.a) for e in group]
    dk_l = [e.dark_inside for e in group]
    rt_l = [float(r) for r in ratios]
    kr = range(len(rt_l))
    nk = len(rt_l)
    # the marker's ratios come outermost first (strictly decreasing): the nearest predicted ring of an
    # axis is then one of the two around it, found by a scan instead of all the deviations (the same
    # choice, ties to the first ring, at a fraction of the cost)
    decreasing = all(rt_l[q] > rt_l[q + 1] for q in range(nk - 1))
    best: tuple[int, float, float, list[tuple[int, int]]] | None = None
    for i in range(len(group)):
        for k in kr:
            if dk_l[i] != pol[k]:
                continue
            s = ax_l[i] / rt_l[k]
            pred = [s * r for r in rt_l]
            used: set[int] = set()
            pairs: list[tuple[int, int]] = []
            err = 0.0
            for j, aj in enumerate(ax_l):
                if decreasing and s > 0.0:
                    q = 0
                    while q < nk and pred[q] > aj:
                        q += 1
                    if q == 0:
                        kk, dv = 0, abs(aj - pred[0])
                    elif q == nk:
                        kk, dv = nk - 1, abs(aj - pred[nk - 1])
                    else:
                        d0, d1 = abs(aj - pred[q - 1]), abs(aj - pred[q])
                        kk, dv = (q - 1, d0) if d0 <= d1 else (q, d1)
                else:
                    dev = [abs(aj - p) for p in pred]
                    kk = min(kr, key=dev.__getitem__)
                    dv = dev[kk]
                lim = tol * pred[kk] + tol_px
                if dv <= lim and kk not in used and dk_l[j] == pol[kk]:
                    used.add(kk)
                    pairs.append((j, kk))
                    err += dv / lim
            if len(pairs) < min_matched:
                continue
            matched = {jj for jj, _ in pairs}
            inside_bad = sum(1 for j, aj in enumerate(ax_l) if j not in matched and aj < 0.97 * s)
            cand = (len(pairs) - inside_bad, -err / len(pairs), s, pairs)
            if best is None or (cand[0], cand[1]) > (best[0], best[1]):
                best = cand
    if best is None:
        return None
    net, neg_err, _, pairs = best
    nm = len(pairs)
    # refine the scale by least squares over the matched pairs, hole boundaries corrected for their
    # contour bias (see HOLE_AXIS_BIAS_PX): uncorrected, the outer axis comes out too long and every
    # size-ranged fix too close
    corr = [hole_bias_px if not group[j].dark_inside else 0.0 for j, _ in pairs]
    num = sum((axes[j] - cj) * ratios[k] for (j, k), cj in zip(pairs, corr))
    den = sum(ratios[k] ** 2 for _, k in pairs)
    s = float(num / den)
    members = tuple(group[j] for j, _ in pairs)
    w = np.array([m.a for m in members])
    cx, cy = _projected_centre(members, w)
    ratio = float(np.average([(m.b - cj) / max(m.a - cj, 1e-6) for m, cj in zip(members, corr)], weights=w))
    big = max(members, key=lambda m: m.a)
    outer = Ellipse(cx, cy, s, s * ratio, big.angle_deg,
                    float(np.mean([m.residual for m in members])), sum(m.n_points for m in members))
    inside_bad = nm - net
    err = -neg_err
    score = (nm / len(ratios)) * (1.0 - 0.5 * err) * (0.7 ** inside_bad)
    return RingCandidate(outer, members, nm, err, float(min(1.0, max(0.0, score))), big)


def _projected_centre(members: Sequence[Ellipse], weights: np.ndarray) -> tuple[float, float]:
    """Image of the rings' common CENTRE (px). Perspective moves the centre of a circle's image ellipse
    away from the image of the circle's centre by about k * r^2 (towards the vanishing line; 3-4 px for
    the outer ring at 3-8 m oblique), so with rings of clearly different sizes the member centres are
    extrapolated linearly in a^2 to a = 0; otherwise their weighted mean (the ellipse centre)."""
    cxs = np.array([m.cx for m in members])
    cys = np.array([m.cy for m in members])
    a2 = np.array([m.a for m in members]) ** 2
    if len(members) >= 2 and a2.min() <= 0.36 * a2.max() and a2.max() >= 100.0:
        # least squares c_k = c0 + d a_k^2 (unweighted: the small rings carry the extrapolation)
        A = np.column_stack([np.ones_like(a2), a2])
        sol, *_ = np.linalg.lstsq(A, np.column_stack([cxs, cys]), rcond=None)
        return float(sol[0, 0]), float(sol[0, 1])
    return float(np.average(cxs, weights=weights)), float(np.average(cys, weights=weights))


def find_ring_candidates(gray: np.ndarray, ring_ratios: Sequence[float],
                         polarities: Sequence[bool] | None = None, *, block: int = 25,
                         c: float = 6.0, min_axis: float = 2.0, max_axis: float = 1e9,
                         min_matched: int = 2, offset: tuple[float, float] = (0.0, 0.0),
                         near: tuple[float, float, float] | None = None,
                         groups_out: list[tuple[float, float, float]] | None = None,
                         mask: np.ndarray | None = None) -> list[RingCandidate]:
    """All marker-like concentric groups in ``gray`` (uint8), best geometric score first; ``near``: see
    ``contour_ellipses``. ``groups_out``: receives (cx, cy, largest semi-major axis) of every concentric
    group of two or more boundaries that did NOT match the rings (where a second look may find them).
    ``mask`` (uint8, ``gray``'s shape, 0 or 255): only pixels where it is set can be dark (the
    detector's activity gate: flat texture elsewhere gives no contour to trace or fit)."""
    binary = binarize(gray, block, c)
    if mask is not None:
        cv2.bitwise_and(binary, mask, dst=binary)
    ells = contour_ellipses(binary, min_axis=min_axis, max_axis=max_axis, offset=offset, near=near)
    out = []
    for g in group_concentric(ells):
        cand = match_rings(g, ring_ratios, polarities, min_matched=min_matched)
        if cand is not None:
            out.append(cand)
        elif groups_out is not None and len(g) >= 2:
            groups_out.append((g[0].cx, g[0].cy, g[0].a))
    out.sort(key=lambda c_: -c_.score)
    return out
