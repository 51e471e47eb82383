"""Two-stage landing-platform detection with CNN verification (the paper's §4.2).

``detect(image, prior)`` on a BGR or grey ``np.ndarray`` returns a list of ``Detection``
(``companion.vision.detection``). ``MarkerDetector`` runs the stages and the CNN glue:

* **near** stage (the marker resolved; ``near_stage``): fast ellipse detection (``ellipse``: adaptive
  threshold -> contours -> ``cv2.fitEllipse`` -> concentric groups -> ring-ratio matching against
  ``MarkerSpec.ring_ratios`` and ring polarities), searched first in the region of interest the tracker's
  ``TrackPrior`` predicts (fast path) and in the full frame when that finds nothing. Candidates are then
  verified by the CNN (``verifier``): ``verified = prob >= threshold``; rejected candidates are dropped
  unless ``DetectorConfig.keep_rejected``. With ``verify=False`` every geometric candidate is returned
  with ``verified=False`` (to measure what the verifier buys). The full-frame search verifies the
  full-resolution candidates before it tries the half-resolution pass for big markers; when nothing
  verified, a second look (``MarkerDetector._second_look``) tries other threshold settings in a small
  window around each concentric structure found.
* **board** stage (far off with a size prior, when the ring search verified nothing; ``board_stage``):
  beyond ~25 m in an oblique view the rings are thinner than a pixel across the minor axis and merge, but
  the white board around them is still a clean parallelogram against the roof; its second moments are
  the rings' ellipse up to a known scale (a square's moments are isotropic), a grey profile along the
  major axis must show the rings, and the CNN verifies it like any other candidate.
* **far** stage (the marker too small, the vehicle still visible; ``far_stage``): compact blobs darker or
  brighter than the ground around them, of plausible vehicle size, as "far" detections (box centre, half
  box size as axes). It runs when the near stage found no (verified) marker.

Detections come best first: near before far, then by score. ``axes_px`` are SEMI-axes (for "near", the
outer ring's ellipse even when only inner rings were found; for "far", half the box size).

Input policy: ``detect`` never raises on bad image content. Empty, 1-D, tiny (< 16 px), non-numeric or
otherwise unusable arrays give ``[]``; float images are taken as [0, 1] when their maximum is <= 1 and as
[0, 255] otherwise, NaN/inf become 0; uint16 is shifted to 8 bits; 4-channel BGRA drops alpha.
A missing/corrupt verifier model raises ``VerifierUnavailable`` only when ``verify=True``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from companion.vision.board_stage import board_candidates
from companion.vision.detection import Detection, DetectorConfig, TrackPrior
from companion.vision.ellipse import RingCandidate, find_ring_candidates, ring_polarities
from companion.vision.far_stage import far_candidates, far_roi, far_side
from companion.vision.near_stage import contrast_margin, near_candidates, nms, pyramid_candidates
from companion.vision.verifier import Verifier, default_verifier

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

    @property
    def shared_verifier(self) -> Verifier | None:
        """The CNN if given or loaded already (a twin detector shares it), else None (not loaded)."""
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
        cands, where = (near_candidates(gray, cfg, prior, self._pol, groups, c_eff, pyramid=not lazy,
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
            board = board_candidates(gray, cfg, prior, c_eff, self._pol)
            if board:
                near += (self._verified(gray, board) if do_verify
                         else [_near_det(cd, cd.score, False, None) for cd in board])
                found = any(d.verified for d in near) if do_verify else bool(near)
        if lazy and where == "full" and not found:
            # the half-resolution pass (big markers) only when the full resolution verified nothing
            big = pyramid_candidates(gray, replace(cfg, c=c_eff), self._pol, masks[1] if masks else None)
            big = nms(cands + big)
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
            far = far_candidates(gray, cfg, far_roi(gray.shape, cfg, prior), far_side(cfg, prior))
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
            dets = self._verified(gray, nms(found)[:3])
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
def default_detector() -> MarkerDetector:
    """One detector per process with the default configuration (the CNN loaded on first use)."""
    return MarkerDetector()


def detect(image: Any, prior: TrackPrior | None = None, *, verify: bool = True,
           config: DetectorConfig | None = None) -> list[Detection]:
    """Detect the landing platform in one image (see the module docstring)."""
    det = default_detector() if config is None else MarkerDetector(config)
    return det.detect(image, prior, verify=verify)

