"""The AprilTag pad's detector: OpenCV's ``cv2.aruco`` (AprilTag 36h11, sub-pixel corners) on the frame,
the pad's pose from the tag corners, the same ``Detection`` the ring detector hands the pipeline.

``TagPadDetector.detect(image, prior)`` (the ring detector's interface; pure in (image, prior)):

* **tags**: ``ArucoDetector.detectMarkers`` in the prior's region of interest (upsampled 2x while the
  big tag is predicted small: aruco's contour stage loses 2-3 px cells), the full frame when that finds
  nothing (unless ``roi_only``), or the full frame without a prior. Only the pad's ids count. aruco
  drops a candidate quad that contains an identified marker, so the big tag is never returned together
  with the small tag nested in it: when the small one was found and its host should be in view, the
  small tag is painted over as the black cell it stands for and the region searched again.
* **pose**: the pad-to-image homography from every found tag's four corners (their pad coordinates are
  the design's, ``companion.common.marker``), least squares; a tag whose corners it does not explain
  (an id that is not ours, really) is dropped and the homography refitted from the biggest tag.
* **detection**: centre = the image of the pad centre (exact under perspective: no conic is handed
  on); axes and angle = the image ellipse of a circle of the pad's reference diameter
  (``AprilTagPadSpec.outer_diameter_m``, the big tag's side) around it, from the homography's local scale
  at the centre (as the ring detector scales its inner rings), so the geometry's size ranging, the
  tracker and the pipeline's size rules work unchanged; ``rings`` = tags used, ``tag_ids``, and the
  corner correspondences in ``pad_points`` (``pad_pose``: solvePnP for the full pose).
* **far**: no tag found: the ring detector's far stage (the vehicle as a blob), as configured.

A decoded tag is its own verification (36h11: Hamming distance 11 between code words): ``verified``
is True, ``prob`` None; ``verify`` is accepted and ignored. Input policy as the ring detector's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from companion.common.marker import TAG_GRID, AprilTagPadSpec, TagSpec
from companion.vision.detection import Detection, DetectorConfig, TrackPrior
from companion.vision.detector import to_gray
from companion.vision.far_stage import far_candidates, far_roi, far_side
from companion.vision.geometry import CameraIntrinsics

ARUCO_DICTIONARIES = {"36h11": cv2.aruco.DICT_APRILTAG_36h11}


@dataclass(frozen=True)
class TagDetectorConfig:
    """roi_extent: the ROI's half-size is the prior's search radius plus this x the pad's extent from its
    centre (the farthest tag corner) at the predicted scale; upsample_below_px: the ROI is upsampled 2x
    while the predicted big-tag side is below this (px); max_reproj_px / max_reproj_frac: a tag whose
    corners the joint homography misses by more than the larger of these (px, fraction of its side) is
    inconsistent; aruco: cv2.aruco.DetectorParameters overrides (name -> value); size_window: with a size
    prior, the detection's reference semi-axis must be within these multiples of the predicted one."""

    roi_extent: float = 1.2
    upsample_below_px: float = 48.0
    max_reproj_px: float = 2.0
    max_reproj_frac: float = 0.08
    # error correction 1.0 (up to 5 of 36 bits, 36h11's full capacity; OpenCV's default 0.6 corrects 3):
    # more small and blurred tags decode; with only the pad's ids accepted, no decoy passed in 1200 views
    aruco: tuple[tuple[str, float], ...] = (
        ("cornerRefinementMethod", float(cv2.aruco.CORNER_REFINE_SUBPIX)),
        ("cornerRefinementWinSize", 5.0),
        ("errorCorrectionRate", 1.0),
    )
    size_window: tuple[float, float] = (0.5, 2.0)
    far: DetectorConfig = field(default_factory=DetectorConfig)


class TagPadDetector:
    """Holds the pad design and an ``ArucoDetector``; ``detect`` is a pure function of (image, prior)."""

    def __init__(self, pad: AprilTagPadSpec, config: TagDetectorConfig | None = None) -> None:
        self.pad = pad
        self.config = config or TagDetectorConfig()
        params = cv2.aruco.DetectorParameters()
        for name, value in self.config.aruco:
            current = getattr(params, name)
            setattr(params, name, type(current)(value))
        self._aruco = cv2.aruco.ArucoDetector(
            cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARIES[pad.dictionary]), params)
        self._ids = frozenset(pad.tag_ids)
        # the pad's extent from its centre over the reference radius: the ROI must hold every tag
        r_ref = pad.outer_diameter_m / 2.0
        self._extent = max(float(np.abs(t.corners_m()).max()) * math.sqrt(2.0) for t in pad.tags) / r_ref
        # nested tag id -> its host (the bigger tag whose black cell it fills)
        self._host: dict[int, TagSpec] = {}
        for small in pad.tags:
            for big in pad.tags:
                if big.size_m > small.size_m and _inside(small, big):
                    self._host.setdefault(small.id, big)

    def detect(self, image: Any, prior: TrackPrior | None = None, *, verify: bool | None = None
               ) -> list[Detection]:
        gray = to_gray(image)
        if gray is None:
            return []
        out: list[Detection] = []
        if prior is None or prior.near:
            tags = self._find_tags(gray, prior)
            det = self._pad_detection(tags) if tags else None
            if det is not None and self._plausible(det, prior):
                out.append(det)
        far = self.config.far
        if far.far and not out:
            out = far_candidates(gray, far, far_roi(gray.shape, far, prior), far_side(far, prior))
        return out

    def _plausible(self, det: Detection, prior: TrackPrior | None) -> bool:
        """The pad's size agrees with the prior's prediction (a tag of ours far from where it should
        be, e.g. a printout on the ground, is not the pad on the roof)."""
        if prior is None or prior.outer_axes_px is None:
            return True
        pred = max(prior.outer_axes_px)
        lo, hi = self.config.size_window
        return not (math.isfinite(pred) and pred > 0.0) or lo * pred <= det.axes_px[0] <= hi * pred

    # ------------------------------------------------------------------------------------ tags
    def _find_tags(self, gray: np.ndarray, prior: TrackPrior | None) -> dict[int, np.ndarray]:
        """Tag id -> its (4, 2) corners (px, full frame), in the ROI first, then the frame."""
        roi = self._roi(gray.shape, prior)
        if roi is not None:
            x0, y0, x1, y1, scale = roi
            tags = self._search(gray[y0:y1, x0:x1], scale, (x0, y0))
            if tags or (prior is not None and prior.roi_only):
                return tags
        return self._search(gray, 1.0, (0, 0))

    def _roi(self, shape: tuple[int, ...], prior: TrackPrior | None
             ) -> tuple[int, int, int, int, float] | None:
        if prior is None or prior.outer_axes_px is None or not all(math.isfinite(v) for v in prior.center_px):
            return None
        semi = max(prior.outer_axes_px)
        if not (math.isfinite(semi) and semi > 0.0):
            return None
        h, w = shape[:2]
        half = prior.search_radius_px + self.config.roi_extent * self._extent * semi + 4.0
        u, v = prior.center_px
        x0, y0 = max(0, int(u - half)), max(0, int(v - half))
        x1, y1 = min(w, int(u + half) + 1), min(h, int(v + half) + 1)
        if x1 - x0 < 16 or y1 - y0 < 16:
            return None
        side = 2.0 * semi * self.pad.tags[0].size_m / self.pad.outer_diameter_m
        return x0, y0, x1, y1, 2.0 if side < self.config.upsample_below_px else 1.0

    def _search(self, img: np.ndarray, scale: float, offset: tuple[int, int]) -> dict[int, np.ndarray]:
        work = img if scale == 1.0 else cv2.resize(img, None, fx=scale, fy=scale,
                                                   interpolation=cv2.INTER_LINEAR)
        tags = self._aruco_tags(work)
        # a nested tag found without its host: aruco dropped the host's quad (it contains an identified
        # marker); paint the nested tag as the host's black cell and look again
        missing = [i for i in tags if i in self._host and self._host[i].id not in tags]
        if missing:
            painted = np.array(work, copy=True)
            for i in missing:
                c = tags[i]
                ctr = c.mean(axis=0)
                grow = (TAG_GRID + 1.4) / TAG_GRID       # over the tag's white margin, short of the cell edge
                quad = np.round((ctr + (c - ctr) * grow) * 16.0).astype(np.int32)
                cv2.fillConvexPoly(painted, quad, 0, cv2.LINE_AA, 4)
            for i, c in self._aruco_tags(painted).items():
                tags.setdefault(i, c)
        ox, oy = offset
        return {i: c / scale + np.array([ox, oy], np.float64) for i, c in tags.items()}

    def _aruco_tags(self, img: np.ndarray) -> dict[int, np.ndarray]:
        try:
            corners, ids, _ = self._aruco.detectMarkers(np.ascontiguousarray(img))
        except cv2.error:
            return {}
        out: dict[int, np.ndarray] = {}
        if ids is None:
            return out
        for c, i in zip(corners, (int(x) for x in ids.ravel())):
            if i not in self._ids:
                continue
            pts = np.asarray(c, np.float64).reshape(4, 2)
            if not np.all(np.isfinite(pts)):
                continue
            # the same id twice (a second pad in view): keep the bigger
            if i not in out or _side(pts) > _side(out[i]):
                out[i] = pts
        return out

    # ------------------------------------------------------------------------------------ pose
    def _pad_detection(self, tags: dict[int, np.ndarray]) -> Detection | None:
        specs = {i: s for i in tags if (s := self.pad.tag(i)) is not None}
        hom = _homography(specs, tags)
        if hom is not None and len(specs) > 1 and not self._consistent(hom, specs, tags):
            biggest = max(specs.values(), key=lambda s: s.size_m)
            specs = {biggest.id: biggest}
            hom = _homography(specs, tags)
        if hom is None:
            return None
        ctr = hom @ np.array([0.0, 0.0, 1.0])
        if not (abs(ctr[2]) > 1e-12):
            return None
        cu, cv_ = float(ctr[0] / ctr[2]), float(ctr[1] / ctr[2])
        ell = _local_ellipse(hom, self.pad.outer_diameter_m / 2.0)
        if ell is None:
            return None
        a, b, ang = ell
        ids = tuple(sorted(specs, key=lambda i: -specs[i].size_m))
        pts = tuple((float(x), float(y), float(u), float(v))
                    for i in ids for (x, y), (u, v) in zip(specs[i].corners_m(), tags[i]))
        return Detection("near", (cu, cv_), (a, b), ang, 1.0, True, None, len(ids), None, ids, pts)

    def _consistent(self, hom: np.ndarray, specs: dict[int, TagSpec], tags: dict[int, np.ndarray]) -> bool:
        c = self.config
        for i, s in specs.items():
            err = float(np.abs(_apply(hom, s.corners_m()) - tags[i]).max())
            if err > max(c.max_reproj_px, c.max_reproj_frac * _side(tags[i])):
                return False
        return True


def _inside(small: TagSpec, big: TagSpec) -> bool:
    h = big.size_m / 2.0
    return (abs(small.centre_m[0] - big.centre_m[0]) < h and abs(small.centre_m[1] - big.centre_m[1]) < h)


def _side(c: np.ndarray) -> float:
    return float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))


def _apply(hom: np.ndarray, xy: np.ndarray) -> np.ndarray:
    p = np.c_[xy, np.ones(len(xy))] @ hom.T
    return np.asarray(p[:, :2] / p[:, 2:3])


def _homography(specs: dict[int, TagSpec], tags: dict[int, np.ndarray]) -> np.ndarray | None:
    """Pad metres -> image px from the tags' corners (least squares over all of them)."""
    if not specs:
        return None
    src = np.vstack([specs[i].corners_m() for i in specs])
    dst = np.vstack([tags[i] for i in specs])
    try:
        hom, _ = cv2.findHomography(src, dst, 0)
    except cv2.error:
        return None
    if hom is None or not np.all(np.isfinite(hom)):
        return None
    return np.asarray(hom, np.float64)


def _local_ellipse(hom: np.ndarray, r_m: float) -> tuple[float, float, float] | None:
    """(semi-major px, semi-minor px, major-axis angle deg in [0, 180)): the image of a circle of radius
    ``r_m`` around the pad centre as the homography's local scale there gives it (its Jacobian at the
    centre: the limit of a small circle's image, scaled up). Like the ring detector's axes, found on the
    inner rings and scaled by the ring ratio: size ranging (f D / 2a) then holds down to the touchdown,
    where the image of the whole 1.12 m circle would be hugely perspective-stretched (or no ellipse)."""
    w = hom[2, 2]
    if not (abs(w) > 1e-12):
        return None
    jac = np.array([[hom[0, 0] * w - hom[0, 2] * hom[2, 0], hom[0, 1] * w - hom[0, 2] * hom[2, 1]],
                    [hom[1, 0] * w - hom[1, 2] * hom[2, 0], hom[1, 1] * w - hom[1, 2] * hom[2, 1]]]) / (w * w)
    if not np.all(np.isfinite(jac)):
        return None
    u, sv, _ = np.linalg.svd(jac)
    if not (sv[1] > 0.0):
        return None
    ang = math.degrees(math.atan2(u[1, 0], u[0, 0])) % 180.0
    return float(r_m * sv[0]), float(r_m * sv[1]), ang


def pad_pose(det: Detection, intrinsics: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray] | None:
    """The pad's pose in the camera frame (OpenCV: x right, y down, z optical) from a tag detection's
    corners: (rotation matrix pad -> camera, pad centre position m), by ``cv2.solvePnP`` (IPPE, the
    planar solver) with the pinhole ``intrinsics`` (no distortion); None without tag corners."""
    if len(det.pad_points) < 4:
        return None
    p = np.asarray(det.pad_points, np.float64)
    obj = np.ascontiguousarray(np.c_[p[:, :2], np.zeros(len(p))])
    img = np.ascontiguousarray(p[:, 2:])
    k = np.array([[intrinsics.fx_px, 0.0, intrinsics.cx_px], [0.0, intrinsics.fy_px, intrinsics.cy_px],
                  [0.0, 0.0, 1.0]])
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, k, None, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return None
    if not ok:
        return None
    rot, _ = cv2.Rodrigues(rvec)
    return np.asarray(rot, np.float64), np.asarray(tvec, np.float64).ravel()
